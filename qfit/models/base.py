"""The Model API: what a user implements to put an ODE model into qfit.

A model is a class with four tuples of names and two methods::

    class Decay(Model):
        states = ("c",)
        params = ("k",)
        controls = ()
        outputs = ("z_c",)
        units = {"c": "mol/l", "k": "1/s", "z_c": "mol/l"}   # optional

        def rhs(self, t, x, p, u):          # x: (n_states, N), p: (n_params, N)
            (c,), (k,) = x, p               # u: (n_controls, N), t: (N,)
            return [-k * c]                 # n_states rows; scalars broadcast

        def output(self, t, x, p, u):
            return [x[0]]

Arrays are component-first so that a model reads like its equations; N is a
batch of independent trajectories (all shooting intervals and sensitivity
directions of one Gauss-Newton iteration travel through one call).

``units`` (optional) maps names of states, parameters, controls and outputs
to their units; a name it leaves out has the unit ``"-"``.  A name shared by
a state and an output (an output that is the state itself) has one unit.
``qfit init`` writes these units into the project it makes; everything after
that (results, plots) takes the units from the project file.

Models with implicit switches (seed 4.3) also declare ``switches`` (names),
implement ``switch(t, x, p, u)`` returning the switching functions
sigma (n_switches, N), and take an extra argument ``sign`` (n_switches, N) of
+1/-1 in ``rhs`` and ``output``: the integrator owns the current mode, the
model never re-derives it from the state.  ``jump(index, t, x, p, u, sign)``
may return new states after switch ``index`` fired (default: no jump); there
``sign`` is already the mode *after* the switch.

A model may declare which outputs observe a state directly or through a gain
and offset, ``observes = {"z_w1": "w1"}`` (output name -> state name): the
output is then taken as ``z = a x_i + b`` with ``a != 0``, and
``qfit --start data`` starts that state's shooting nodes from the output's
measurements (:mod:`qfit.fit.start`, which also detects such outputs when a
model does not declare them).  The names are checked when the model is
loaded (:func:`qfit.models.registry.check_observes`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class Model:
    """Base class of all qfit models.  Subclasses override the name tuples,
    :meth:`rhs` and :meth:`output`, and for switched models :meth:`switch`
    (and optionally :meth:`jump`)."""

    states: tuple[str, ...] = ()
    params: tuple[str, ...] = ()
    controls: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    switches: tuple[str, ...] = ()
    #: optional, name of a state, parameter, control or output -> its unit;
    #: names left out have the unit "-" (see :meth:`unit`)
    units: dict[str, str] = {}
    #: optional, output name -> the state it observes (z = a x + b, a != 0);
    #: outputs not named here are detected by evaluating output()
    observes: dict[str, str] = {}

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_params(self) -> int:
        return len(self.params)

    @property
    def n_controls(self) -> int:
        return len(self.controls)

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def n_switches(self) -> int:
        return len(self.switches)

    @property
    def name(self) -> str:
        return type(self).__name__

    def unit(self, name: str) -> str:
        """The declared unit of a state, parameter, control or output; "-"
        when the model declares none."""
        return self.units.get(name) or "-"

    # -- what the user implements -------------------------------------------
    def rhs(self, t, x, p, u, sign=None):  # pragma: no cover - abstract
        raise NotImplementedError(f"model {self.name} does not implement rhs()")

    def output(self, t, x, p, u, sign=None):  # pragma: no cover - abstract
        raise NotImplementedError(f"model {self.name} does not implement output()")

    def switch(self, t, x, p, u):
        """Switching functions sigma_i(t, x, p, u), shape (n_switches, N)."""
        return np.zeros((0, np.shape(t)[0]))

    def jump(self, index, t, x, p, u, sign):
        """States right after switch ``index`` fired (default: continuous)."""
        return x

    def jacobian(self, t, x, p, u, sign=None):  # pragma: no cover - optional
        """Optional: d rhs / d x, shape (n_states, n_states, N), element
        [i, j, k] = d rhs_i / d x_j of trajectory k (the implicit integrator
        forms it by finite differences when a model does not define it)."""
        raise NotImplementedError(f"model {self.name} does not implement jacobian()")

    # -- what qfit calls: normalised to float arrays of fixed shape ----------
    def eval_rhs(self, t, x, p, u, sign=None) -> np.ndarray:
        if self.switches:
            value = self.rhs(t, x, p, u, sign)
        else:
            value = self.rhs(t, x, p, u)
        return self._rows(value, self.n_states, t, "rhs")

    def eval_output(self, t, x, p, u, sign=None) -> np.ndarray:
        if self.switches:
            value = self.output(t, x, p, u, sign)
        else:
            value = self.output(t, x, p, u)
        return self._rows(value, self.n_outputs, t, "output")

    def eval_switch(self, t, x, p, u) -> np.ndarray:
        value = self.switch(t, x, p, u)
        return self._rows(value, self.n_switches, t, "switch")

    def eval_jacobian(self, t, x, p, u, sign=None) -> np.ndarray:
        """jacobian() as a float array of shape (n_states, n_states, N);
        ModelError on another shape."""
        from qfit.errors import ModelError

        value = self.jacobian(t, x, p, u, sign) if self.switches else self.jacobian(t, x, p, u)
        nx, n = self.n_states, np.shape(t)[0]
        try:
            jac = np.asarray(value, dtype=float)
        except (ValueError, TypeError):
            jac = None
        if jac is None or jac.shape != (nx, nx, n):
            got = "a ragged array" if jac is None else f"shape {jac.shape}"
            raise ModelError(f"model {self.name}: jacobian() returned {got}, expected "
                             f"({nx}, {nx}, {n}) (d rhs_i / d x_j, one {nx}x{nx} matrix per "
                             f"trajectory); {self.where('jacobian')}")
        return jac

    def eval_jump(self, index, t, x, p, u, sign) -> np.ndarray:
        value = self.jump(index, t, x, p, u, sign)
        return self._rows(value, self.n_states, t, "jump")

    def _rows(self, value, n_rows: int, t, what: str) -> np.ndarray:
        from qfit.errors import ModelError

        try:
            return as_rows(value, n_rows, np.shape(t)[0], self.name, what)
        except ModelError as exc:
            raise ModelError(f"{exc}{self._expected_rows(what)}; {self.where(what)}") from None

    def _expected_rows(self, what: str) -> str:
        names = {"rhs": self.states, "jump": self.states, "output": self.outputs}.get(what)
        return f" (one per {'output' if what == 'output' else 'state'}: {', '.join(names)})" \
            if names else ""

    def where(self, what: str) -> str:
        """Where the model's method ``what`` is defined: 'models/spring.py:12 in
        Spring.rhs' (for messages about what it returned)."""
        import inspect

        method = getattr(type(self), what, None)
        try:
            path = inspect.getsourcefile(method)
            line = inspect.getsourcelines(method)[1]
        except (TypeError, OSError):
            return f"in {type(self).__name__}.{what}"
        try:
            path = str(Path(path).resolve().relative_to(Path.cwd()))
        except ValueError:
            pass
        return f"{path}:{line} in {type(self).__qualname__}.{what}"


def as_rows(value, n_rows: int, n_batch: int, model_name: str, what: str) -> np.ndarray:
    """Turn a model's return value (sequence of rows or array; scalar rows
    broadcast) into a float array of shape (n_rows, n_batch)."""
    if isinstance(value, np.ndarray):
        if value.shape == (n_rows, n_batch):
            return value.astype(float, copy=False)
    elif type(value) is list and len(value) == n_rows:
        # fast path: rows that are all (n_batch,) arrays become one array in
        # one call; anything else (scalars, broadcasting rows) is filled
        # below.  (Ragged lists raise ValueError here.)
        try:
            out = np.array(value, dtype=float)
        except (ValueError, TypeError):
            out = None
        if out is not None and out.shape == (n_rows, n_batch):
            return out
    rows = list(value)
    if len(rows) != n_rows:
        from qfit.errors import ModelError

        raise ModelError(
            f"model {model_name}: {what}() returned {len(rows)} row{'s' if len(rows) != 1 else ''}"
            f", expected {n_rows}")
    out = np.empty((n_rows, n_batch))
    for i, row in enumerate(rows):
        try:
            out[i] = row
        except (ValueError, TypeError):
            from qfit.errors import ModelError

            raise ModelError(f"model {model_name}: row {i} of what {what}() returned has shape "
                             f"{np.shape(row)}, expected ({n_batch},) (one value per "
                             f"trajectory) or a number") from None
    return out
