r"""The Model API: what a user implements to put an ODE model into qfit.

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

Stiff models may implement ``jacobian(t, x, p, u)`` (with ``sign`` for
switched models) returning d rhs / d x of shape (n_states, n_states, N),
element [i, j, k] = d rhs_i / d x_j of trajectory k; the implicit
integrator (``integrate(method="rodas" | "auto")``) uses it instead of finite
differences, and checks its shape and values (:meth:`Model.eval_jacobian`).

A model may declare which outputs observe a state directly or through a gain
and offset, ``observes = {"z_w1": "w1"}`` (output name -> state name): the
output is then taken as ``z = a x_i + b`` with ``a != 0``, and
``qfit --start data`` starts that state's shooting nodes from the output's
measurements (:mod:`qfit.fit.start`, which also detects such outputs when a
model does not declare them).  The names are checked when the model is
loaded (:func:`qfit.models.registry.check_observes`).

Algebraic states (index-1 DAEs)
-------------------------------
A model may also declare algebraic states ``algebraic = ("z1", ...)`` that
follow from a constraint instead of an equation of motion,

.. math::  \dot x = f(t, x, z, p, u), \qquad 0 = g(t, x, z, p, u),

where the Jacobian g_z (n_algebraic x n_algebraic) must be regular (index
1).  Such a model implements ``constraint(t, x, z, p, u)`` returning g
(n_algebraic, N), and its ``rhs``, ``output`` and ``switch`` receive the
algebraic states as an extra argument right after the states:
``rhs(t, x, z, p, u)`` (n_states rows, the derivatives of the states only),
``output(t, x, z, p, u)``, ``switch(t, x, z, p, u)``, and
``jump(index, t, x, z, p, u, sign)`` returning new states x (z then
follows from the constraint); switched models take ``sign`` last in
``rhs`` and ``output`` as usual, while ``constraint`` never takes it: the
algebraic equations are the same in every mode, so that z is a function of
(t, x, p, u) wherever the switching functions are evaluated.  ``states``
stay the differential states: they are what a project's states block, the
shooting nodes and the initial values are about.  The algebraic states are
found by Newton's method on g at every start (:mod:`qfit.models.algebraic`,
:mod:`qfit.integrate.dae`), from ``algebraic_guess(t, x, p, u)`` (default
0), and are integrated with the linearly implicit method (``integrator =
rodas`` or ``auto``).

Called with the states alone, :meth:`Model.eval_rhs` and
:meth:`Model.eval_output` of such a model evaluate the state-space form,
f(t, x, z(x), p, u) with z(x) solved from g = 0 (NaN where Newton's method
fails), so that code that looks at a model through its states (the start
from the data, the eigenvalue analysis) sees the ODE in x the DAE defines.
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
    #: optional, names of algebraic states (see the module doc); a model with
    #: them implements constraint()
    algebraic: tuple[str, ...] = ()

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
    def n_algebraic(self) -> int:
        return len(self.algebraic)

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

    def constraint(self, t, x, z, p, u):  # pragma: no cover - abstract
        """The algebraic equations g(t, x, z, p, u) = 0, shape (n_algebraic, N)."""
        raise NotImplementedError(f"model {self.name} declares algebraic states but does not "
                                  f"implement constraint(t, x, z, p, u)")

    def algebraic_guess(self, t, x, p, u):
        """Where Newton's method starts for the algebraic states (n_algebraic, N)."""
        return np.zeros((self.n_algebraic, np.shape(t)[0]))

    def jacobian(self, t, x, p, u, sign=None):  # pragma: no cover - optional
        """Optional: d rhs / d x, shape (n_states, n_states, N), element
        [i, j, k] = d rhs_i / d x_j of trajectory k (the implicit integrator
        forms it by finite differences when a model does not define it)."""
        raise NotImplementedError(f"model {self.name} does not implement jacobian()")

    # -- what qfit calls: normalised to float arrays of fixed shape ----------
    def eval_rhs(self, t, x, p, u, sign=None) -> np.ndarray:
        if self.algebraic:
            return self._state_space("rhs", t, x, p, u, sign)
        if self.switches:
            value = self.rhs(t, x, p, u, sign)
        else:
            value = self.rhs(t, x, p, u)
        return self._rows(value, self.n_states, t, "rhs")

    def eval_output(self, t, x, p, u, sign=None) -> np.ndarray:
        if self.algebraic:
            return self._state_space("output", t, x, p, u, sign)
        if self.switches:
            value = self.output(t, x, p, u, sign)
        else:
            value = self.output(t, x, p, u)
        return self._rows(value, self.n_outputs, t, "output")

    def eval_switch(self, t, x, p, u) -> np.ndarray:
        if self.algebraic:
            return self._state_space("switch", t, x, p, u, None)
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

    def eval_algebraic(self, what: str, t, x, z, p, u, sign=None) -> np.ndarray:
        """``rhs``, ``constraint``, ``output`` or ``switch`` of a model with
        algebraic states at the states x and the algebraic states z."""
        if what in ("switch", "constraint"):
            value = getattr(self, what)(t, x, z, p, u)
        elif self.switches:
            value = getattr(self, what)(t, x, z, p, u, sign)
        else:
            value = getattr(self, what)(t, x, z, p, u)
        rows = {"rhs": self.n_states, "constraint": self.n_algebraic,
                "output": self.n_outputs, "switch": self.n_switches}[what]
        return self._rows(value, rows, t, what)

    def eval_mass_form(self, t, x, z, p, u, sign, out) -> np.ndarray:
        """(f, g) of a model with algebraic states into ``out`` (n_states +
        n_algebraic, N): the rhs of the mass-matrix form, in one pass without
        the row checks when the rows fit."""
        what = "rhs"   # read by the model-warning hook (qfit.integrate.model_warnings)
        f = self.rhs(t, x, z, p, u, sign) if self.switches else self.rhs(t, x, z, p, u)
        what = "constraint"
        g = self.constraint(t, x, z, p, u)
        nx = self.n_states
        try:
            if len(f) == nx and len(g) == self.n_algebraic:
                out[:nx] = f
                out[nx:] = g
                return out
        except (ValueError, TypeError):
            pass
        # a value of the wrong shape: the message of the row checks
        out[:nx] = self._rows(f, nx, t, "rhs")
        out[nx:] = self._rows(g, self.n_algebraic, t, what)
        return out

    def eval_algebraic_jump(self, index, t, x, z, p, u, sign) -> np.ndarray:
        """The states x after switch ``index`` of a model with algebraic states."""
        return self._rows(self.jump(index, t, x, z, p, u, sign), self.n_states, t, "jump")

    def _state_space(self, what, t, x, p, u, sign) -> np.ndarray:
        """``what`` at the states alone: z solved from the constraint (module doc)."""
        from qfit.models.algebraic import solve_algebraic

        z = solve_algebraic(self, t, x, p, u).z
        return self.eval_algebraic(what, t, x, z, p, u, sign)

    def _rows(self, value, n_rows: int, t, what: str) -> np.ndarray:
        from qfit.errors import ModelError

        try:
            return as_rows(value, n_rows, np.shape(t)[0], self.name, what)
        except ModelError as exc:
            raise ModelError(f"{exc}{self._expected_rows(what)}; {self.where(what)}") from None

    def _expected_rows(self, what: str) -> str:
        names = {"rhs": self.states, "jump": self.states, "output": self.outputs,
                 "constraint": self.algebraic}.get(what)
        kind = {"output": "output", "constraint": "algebraic state"}.get(what, "state")
        return f" (one per {kind}: {', '.join(names)})" if names else ""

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
