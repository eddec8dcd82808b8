r"""Models with algebraic states: semi-explicit index-1 DAEs, batched.

A model with ``algebraic`` names (:mod:`qfit.models.base`) defines

.. math::  \dot x = f(t, x, z, p, u), \qquad 0 = g(t, x, z, p, u),
           \qquad g_z \text{ regular}

(index 1; the seed's model interface has the algebraic equations as gfcn,
Listing A.3).  It is integrated in the mass-matrix form that Rosenbrock
methods solve (Hairer & Wanner, Solving ODEs II, Sec. VI.3),

.. math::  M \dot y = F(t, y), \qquad y = \begin{pmatrix} x \\ z \end{pmatrix},
           \quad M = \operatorname{diag}(1, \dots, 1, 0, \dots, 0),
           \quad F = \begin{pmatrix} f \\ g \end{pmatrix},

by :class:`AlgebraicSystem` (``mass_diagonal``) and the linearly implicit
method (``method="rodas"``; ``auto`` means rodas here, the explicit rkf45
cannot solve g = 0).

*Consistent initial values.*  Every trajectory starts from differential
states x0 only (or x0 with a start for z): z0 solves g(t0, x0, z0, p, u) =
0 by the batched damped Newton method of :mod:`qfit.models.algebraic`
(:func:`~qfit.models.algebraic.solve_algebraic`),

.. math::  z^{k+1} = z^k - \lambda_k\, g_z(z^k)^{-1} g(z^k),

from ``Model.algebraic_guess`` (or the given start); a column that does not
converge, meets a singular g_z or values that are not finite stops the
integration with a message naming the model, the
time and the trajectory (a shooting interval in a fit).  In multiple
shooting this makes every node's algebraic part consistent before its
interval is integrated; the nodes stay the differential states.

*Sensitivities.*  The integrator propagates the directions of the whole
y0 = (x0, z0) and of p (internal numerical differentiation).  Since z0 is
the function z0(x0, p) defined by g = 0, the implicit function theorem

.. math::  \frac{\partial z_0}{\partial x_0} = -g_z^{-1} g_x, \qquad
           \frac{\partial z_0}{\partial p} = -g_z^{-1} g_p

at the start gives the total derivatives of anything w computed along the
trajectory (end states, outputs) by the chain rule,

.. math::  \frac{dw}{dx_0} = w_{x_0} + w_{z_0}\frac{\partial z_0}{\partial x_0},\qquad
           \frac{dw}{dp} = w_p + w_{z_0}\frac{\partial z_0}{\partial p}

(:class:`AlgebraicSolution`).  The time derivative of an output,
:math:`\dot y = y_t + y_x \dot x + y_z \dot z` with
:math:`\dot z = -g_z^{-1}(g_t + g_x \dot x)`, is a central difference
along :math:`(1, \dot x, \dot z)`.

*Switches.*  ``switch`` sees (x, z) with z made consistent with x by the
same Newton method (from the integrator's value; between the steps that
is an interpolant, which would shift the located switch time), so the
switching functions, their time derivatives along (x', z') and their
derivatives along the sensitivity directions are those of the state-space
form.  After a switch fires the states jump by the model's ``jump`` (if
any) and z is made consistent again from its left value, as the
integrator's jump map; the switch handling takes z' from
:meth:`AlgebraicSystem.velocity` (the rhs rows of z are g, not z').  The
constraint is the same in every mode (it takes no ``sign``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qfit.errors import ModelError
from qfit.integrate.rkf45 import FD_STEP
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import TIME_FD
from qfit.models.algebraic import (constraint_jacobian, constraint_of, regular_solve,
                                   solve_algebraic, tiled)
from qfit.models.base import Model


# -- consistent starts -------------------------------------------------------------------

def consistent_start(model, t, x, p, u, z_start=None) -> np.ndarray:
    """z (nz, N) consistent with x at t; raises the TrajectoryError of the first
    column where Newton's method fails (names the model, time and trajectory)."""
    solved = solve_algebraic(model, t, x, p, u, z_start)
    k = solved.first_failure()
    if k is not None:
        _fail_start(model, solved, k, t, x, p, u)
    return solved.z


def check_declaration(model) -> None:
    """A ModelError unless the algebraic names are new and distinct and the
    model implements constraint()."""
    names = list(model.algebraic)
    clash = [n for n in names if n in model.states]
    twice = sorted({n for n in names if names.count(n) > 1})
    if clash or twice or not all(isinstance(n, str) and n for n in names):
        what = (f"{', '.join(clash)} {'is' if len(clash) == 1 else 'are'} also a state"
                if clash else f"{', '.join(twice)} given more than once" if twice
                else "names must be non-empty strings")
        raise ModelError(f"model {model.name}: algebraic = {tuple(names)!r}: {what}")
    if type(model).constraint is Model.constraint:
        raise ModelError(f"model {model.name} declares algebraic states ({', '.join(names)}) "
                         f"but does not implement constraint(t, x, z, p, u)")


def check_start(model, t, x, p, u) -> None:
    """Raise the error of :func:`consistent_start` at a model's initial values,
    naming them "the start (the initial values)"."""
    from qfit.integrate.status import TrajectoryError

    check_declaration(model)
    try:
        consistent_start(model, t, x, p, u)
    except TrajectoryError as exc:
        raise exc.named("the start (the initial values)") from None


def _fail_start(model, solved, k, t, x, p, u):
    from qfit.integrate.failure import point_context

    t_k = float(np.reshape(t, -1)[k])
    names = ", ".join(model.algebraic)
    last = ", ".join(f"{n} = {float(v):.6g}" for n, v in zip(model.algebraic, solved.last[:, k]))
    why = (f"{solved.reasons.get(k, 'did not converge')} (|g| = {solved.g_norm[k]:.3g} at the "
           f"last iterate, {last})")
    context = point_context(model, t_k, x[:, k], p[:, k], None if u is None else u[:, k])
    fail(IntegrationStatus.ALGEBRAIC_START, k, t_k, context, names=names, model=model.name,
         why=why)


def start_sensitivities(model, t, x, z, p, u, sens_params):
    """(dz0/dx0 (nz, nx, N), dz0/dp (nz, n_sens, N)) by the implicit function
    theorem, g_x, g_p and g_z by forward differences in one model call."""
    nx, nz, n = x.shape[0], z.shape[0], t.shape[0]
    sens_params = np.asarray(sens_params, dtype=np.int64)
    npd = sens_params.size
    m = nx + npd + nz                                   # directions: x, p, then z
    xs, ps, zs = (np.repeat(a[:, None, :], m, axis=1) for a in (x, p, z))
    dx = FD_STEP * np.maximum(1.0, np.abs(x))
    dp = FD_STEP * np.maximum(1.0, np.abs(p[sens_params]))
    dz = FD_STEP * np.maximum(1.0, np.abs(z))
    xs[np.arange(nx), np.arange(nx)] += dx
    ps[sens_params, nx + np.arange(npd)] += dp
    zs[np.arange(nz), nx + npd + np.arange(nz)] += dz
    g = constraint_of(model, t, x, z, p, u)
    gg = constraint_of(model, np.tile(t, m), xs.reshape(nx, m * n), zs.reshape(nz, m * n),
                       ps.reshape(p.shape[0], m * n), tiled(u, m))
    delta = np.concatenate([dx, dp, dz])                                 # (m, n)
    D = (gg.reshape(nz, m, n) - g[:, None, :]) / delta[None]             # (nz, m, n)
    Jz = np.moveaxis(D[:, nx + npd:], 2, 0)                              # (n, nz, nz)
    rhs = np.moveaxis(D[:, :nx + npd], 2, 0)                             # (n, nz, nx+npd)
    Z = np.moveaxis(-regular_solve(Jz, rhs)[0], 0, 2)                   # (nz, nx+npd, n)
    return Z[:, :nx], Z[:, nx:]


# -- the mass-matrix form ---------------------------------------------------------------

class AlgebraicSystem(Model):
    """The model ``model`` with algebraic states as the mass-matrix system
    M y' = F(t, y) of the module doc: states x then z, rhs (f, g), outputs
    and switches of (x, z); a jump maps x by the model's jump and makes z
    consistent again."""

    def __init__(self, model):
        self.model = model
        self.nx = model.n_states
        self.states = tuple(model.states) + tuple(model.algebraic)
        self.params, self.controls = tuple(model.params), tuple(model.controls)
        self.outputs, self.switches = tuple(model.outputs), tuple(model.switches)
        self.units = dict(getattr(model, "units", {}) or {})
        self.mass_diagonal = np.concatenate([np.ones(self.nx), np.zeros(model.n_algebraic)])

    @property
    def name(self) -> str:
        return self.model.name

    def where(self, what: str) -> str:
        return self.model.where(what)

    def split(self, y):
        return y[:self.nx], y[self.nx:]

    def eval_rhs(self, t, y, p, u, sign=None) -> np.ndarray:
        x, z = self.split(y)
        return self.model.eval_mass_form(t, x, z, p, u, sign, np.empty(y.shape))

    def eval_output(self, t, y, p, u, sign=None) -> np.ndarray:
        x, z = self.split(y)
        return self.model.eval_algebraic("output", t, x, z, p, u, sign)

    def eval_switch(self, t, y, p, u) -> np.ndarray:
        """sigma at (x, z) with z made consistent with x (the dense output's z
        between the steps is only an interpolant; at points of the
        trajectory the projection changes nothing)."""
        x, z = self.split(y)
        consistent = solve_algebraic(self.model, t, x, p, u, z_start=z).z
        z = np.where(np.isfinite(consistent), consistent, z)
        return self.model.eval_algebraic("switch", t, x, z, p, u)

    def jump(self, index, t, y, p, u, sign):
        x, z = self.split(y)
        model = self.model
        if type(model).jump is not Model.jump:
            x = model.eval_algebraic_jump(index, t, x, z, p, u, sign)
        z_new = solve_algebraic(model, t, x, p, u, z_start=z).z
        return np.concatenate([x, z_new])

    def eval_jump(self, index, t, y, p, u, sign) -> np.ndarray:
        return self.jump(index, t, y, p, u, sign)

    def velocity(self, t, y, p, u, sign=None) -> np.ndarray:
        """(x', z') along the solution: z' = -g_z^{-1} (g_t + g_x x') (module doc)."""
        x, z = self.split(y)
        model = self.model
        f = model.eval_algebraic("rhs", t, x, z, p, u, sign)
        g = constraint_of(model, t, x, z, p, u)
        dt = TIME_FD * np.maximum(1.0, np.abs(t))
        tt = np.concatenate([t + dt, t - dt])
        gg = constraint_of(model, tt, np.concatenate([x + dt * f, x - dt * f], axis=1),
                           tiled(z, 2), tiled(p, 2), tiled(u, 2))
        n = t.shape[0]
        g_dot = (gg[:, :n] - gg[:, n:]) / (2 * dt)
        J = constraint_jacobian(model, t, x, z, p, u, g)
        z_dot = -regular_solve(J, g_dot.T[:, :, None])[0][:, :, 0].T
        return np.concatenate([f, z_dot])


def integrate_algebraic(integrate, model, t0, t1, x0, p, *, method, control=None,
                        sign0=None, sensitivities=False, sens_params=None, **options):
    """:func:`qfit.integrate.integrate` (passed as ``integrate``) of a model with
    algebraic states: x0 (nx, N) or, with starts for z, (nx + nz, N); the
    start made consistent, the mass-matrix system integrated by the linearly
    implicit method (module doc).  Returns an :class:`AlgebraicSolution`."""
    check_declaration(model)
    if method == "rkf45":
        raise ModelError(
            f"model {model.name} has algebraic states ({', '.join(model.algebraic)}): the "
            f"explicit rkf45 cannot solve its constraint(); integrate it with the linearly "
            f"implicit method (integrator = rodas or auto in the project, or --integrator "
            f"rodas)")
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    n, nx, nz = t0.shape[0], model.n_states, model.n_algebraic
    y0 = np.asarray(x0, dtype=float)
    if y0.ndim != 2 or y0.shape[0] not in (nx, nx + nz) or y0.shape[1] != n:
        raise ValueError(f"x0 must have shape ({nx}, {n}) or ({nx + nz}, {n}) (states, then "
                         f"starts for the algebraic states), got {y0.shape}")
    x, z_start = y0[:nx], (y0[nx:] if y0.shape[0] > nx else None)
    p = np.asarray(p, dtype=float).reshape(model.n_params, n)
    u = None if control is None else np.asarray(control(t0), dtype=float).reshape(-1, n)
    z = consistent_start(model, t0, x, p, u, z_start)
    sign = _start_modes(model, t0, x, z, p, u, sign0)
    system = AlgebraicSystem(model)
    inner = integrate(system, t0, t1, np.concatenate([x, z]), p, control=control, sign0=sign,
                      sensitivities=sensitivities, sens_params=sens_params, method="rodas",
                      **options)
    zx = zp = None
    if sensitivities:
        zx, zp = start_sensitivities(model, t0, x, z, p, u, inner.sens_params)
    return AlgebraicSolution(system, inner, zx, zp)


def _start_modes(model, t0, x, z, p, u, sign0):
    """The modes at t0 (nsw, N): ``sign0``, or the side of each switching
    function at the consistent start (zero: +1); None without switches."""
    if sign0 is not None or not model.n_switches:
        return None if sign0 is None else np.asarray(sign0, dtype=float)
    return np.where(model.eval_algebraic("switch", t0, x, z, p, u) >= 0, 1.0, -1.0)


# -- the solution seen through the differential states ------------------------------------

def _chain(w_y, nx, zx, zp, w_p, traj=None):
    """Total derivatives (dw/dx0, dw/dp) of w from its derivatives along the
    directions of y0 = (x0, z0) (rows, nx + nz, n) and of p (rows, n_sens, n)
    (module doc); ``traj`` picks the start of each column's trajectory."""
    if traj is not None:
        zx, zp = zx[:, :, traj], zp[:, :, traj]
    w_z = w_y[:, nx:]
    return (w_y[:, :nx] + np.einsum("azn,zbn->abn", w_z, zx),
            w_p + np.einsum("azn,zqn->aqn", w_z, zp))


@dataclass(eq=False)
class _Points:
    """Consistent points of a solution at (t, traj): x, z (z projected onto
    g = 0), p, u, modes, and with sensitivities the total directions of x
    and z, Dx (nx, nd, M) and Dz (nz, nd, M) (columns of G_x, then of G_p)."""

    t: np.ndarray
    traj: np.ndarray
    x: np.ndarray
    z: np.ndarray
    p: np.ndarray
    u: np.ndarray
    sign: np.ndarray
    Dx: np.ndarray | None = None
    Dz: np.ndarray | None = None


class AlgebraicSolution:
    """A :class:`qfit.integrate.dense.Solution` of a model with algebraic
    states, read through its differential states: x_end, Gx_end = dx/dx0
    and Gp_end = dx/dp (nx rows) are total derivatives (module doc), z_end
    the algebraic states at t1.  Between the steps the dense output gives x
    and its directions; z there is x's consistent value, g(t, x, z) = 0 by
    Newton's method from the interpolated z, and its directions follow
    from the implicit function theorem at t, Dz = -g_z^{-1} (g_x Dx + g_p e).
    :meth:`states`, :meth:`algebraic` and :meth:`outputs` as the
    Solution's; everything else (events, modes, step counts) is the
    integration's."""

    def __init__(self, system: AlgebraicSystem, inner, zx, zp):
        self.system, self._inner = system, inner
        self.model = system.model
        self.nx = nx = system.nx
        self._zx, self._zp = zx, zp
        self.x0, self.z0 = inner.x0[:nx], inner.x0[nx:]
        self.x_end, self.z_end = inner.x_end[:nx], inner.x_end[nx:]
        self.Gx_end = self.Gp_end = None
        if inner.sensitivities:
            self.Gx_end, self.Gp_end = _chain(inner.Gx_end[:nx], nx, zx, zp, inner.Gp_end[:nx])

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._inner, name)

    def states(self, t, traj, sensitivities=None):
        """x (nx, M) at (t, traj); with sensitivities (x, Gx, Gp), total derivatives."""
        sens = self._inner.sensitivities if sensitivities is None else sensitivities
        if not sens:
            return self._inner.states(t, traj, sensitivities=False)[:self.nx]
        t, traj = _times(t, traj)
        y, gx, gp = self._inner.states(t, traj, sensitivities=True)
        gx, gp = _chain(gx[:self.nx], self.nx, self._zx, self._zp, gp[:self.nx], traj)
        return y[:self.nx], gx, gp

    def algebraic(self, t, traj):
        """z (nz, M) at (t, traj), consistent with the states there."""
        t, traj = _times(t, traj)
        return self._points(t, traj, False).z

    def _points(self, t, traj, sensitivities) -> _Points:
        inner, nx = self._inner, self.nx
        if sensitivities:
            y, gx, gp = inner.states(t, traj, sensitivities=True)
        else:
            y = inner.states(t, traj, sensitivities=False)
        x = y[:nx]
        p, u = inner.p[:, traj], inner._rhs.controls(t)
        sign = inner._sign[:, inner._locate(t, traj)].astype(float, copy=False)
        z = solve_algebraic(self.model, t, x, p, u, z_start=y[nx:]).z
        points = _Points(t, traj, x, z, p, u, sign)
        if sensitivities:
            Gx, Gp = _chain(gx[:nx], nx, self._zx, self._zp, gp[:nx], traj)
            Zx, Zp = start_sensitivities(self.model, t, x, z, p, u, inner.sens_params)
            points.Dx = np.concatenate([Gx, Gp], axis=1)
            points.Dz = np.einsum("zan,adn->zdn", Zx, points.Dx)
            points.Dz[:, nx:] += Zp
        return points

    def outputs(self, t, traj, sensitivities=False, time_derivative=False, chunk=200_000):
        """As :meth:`qfit.integrate.dense.Solution.outputs`: y, and the total
        derivatives Hx = dy/dx0, Hp = dy/dp, and dy/dt (by columns in chunks
        of about ``chunk`` model columns)."""
        from qfit.integrate.model_warnings import watch_model_warnings

        if sensitivities and not self._inner.sensitivities:
            raise ValueError("output sensitivities need integrate(..., sensitivities=True)")
        t, traj = _times(t, traj)
        nd = self._inner.Gx_end.shape[0] + len(self._inner.sens_params) if sensitivities else 0
        step = max(1, chunk // (1 + nd + self.model.n_algebraic))
        parts = []
        with watch_model_warnings():
            for a in range(0, max(t.size, 1), step):
                sl = slice(a, min(a + step, t.size))
                parts.append(self._outputs_chunk(t[sl], traj[sl], sensitivities,
                                                 time_derivative))
        res = [np.concatenate(pieces, axis=-1) for pieces in zip(*parts)]
        return res[0] if len(res) == 1 else tuple(res)

    def _outputs_chunk(self, t, traj, sensitivities, time_derivative):
        points = self._points(t, traj, sensitivities)
        model = self.model
        y = model.eval_algebraic("output", t, points.x, points.z, points.p, points.u, points.sign)
        res = [y]
        if sensitivities:
            res += self._output_directions(points, y)
        if time_derivative:
            res.append(self._output_rate(points))
        return res

    def _output_directions(self, points, y):
        """(dy/dx0, dy/dp): directional differences of the output along (Dx, Dz, e)."""
        nx, sens = self.nx, self._inner.sens_params
        x, z, p, Dx, Dz = points.x, points.z, points.p, points.Dx, points.Dz
        nd, M = Dx.shape[1], x.shape[1]
        size = np.maximum(np.max(np.abs(Dx) / (1.0 + np.abs(x))[:, None], axis=0, initial=0.0),
                          np.max(np.abs(Dz) / (1.0 + np.abs(z))[:, None], axis=0, initial=0.0))
        size[nx:] = np.maximum(size[nx:], 1.0 / (1.0 + np.abs(p[sens])))
        eps = FD_STEP / np.where(size > 0, size, 1.0)                          # (nd, M)
        xd = x[:, None] + eps[None] * Dx
        zd = z[:, None] + eps[None] * Dz
        pd = np.repeat(p[:, None], nd, axis=1)
        pd[sens, nx + np.arange(len(sens))] += eps[nx:]
        flat = lambda a: a.reshape(a.shape[0], nd * M)  # noqa: E731 - direction-major columns
        yd = self.model.eval_algebraic("output", np.tile(points.t, nd), flat(xd), flat(zd),
                                       flat(pd), tiled(points.u, nd),
                                       tiled(points.sign, nd)).reshape(-1, nd, M)
        H = (yd - y[:, None]) / eps[None]
        return [H[:, :nx], H[:, nx:]]

    def _output_rate(self, points):
        """dy/dt: a central difference along (1, x', z') (module doc)."""
        inner, system = self._inner, self.system
        t, traj = points.t, points.traj
        y = np.concatenate([points.x, points.z])
        v = system.velocity(t, y, points.p, points.u, points.sign)
        dt = TIME_FD * np.maximum(inner.t1[traj] - inner.t0[traj], 1e-3 * np.abs(t))
        dt = np.where(dt > 0, dt, TIME_FD)
        tt = np.concatenate([t + dt, t - dt])
        yy = system.eval_output(tt, np.concatenate([y + dt * v, y - dt * v], axis=1),
                                tiled(points.p, 2), inner._rhs.controls(tt),
                                tiled(points.sign, 2))
        M = t.size
        return (yy[:, :M] - yy[:, M:]) / (2 * dt)


def _times(t, traj):
    t = np.asarray(t, dtype=float).reshape(-1)
    return t, np.broadcast_to(np.asarray(traj, dtype=np.int64), t.shape)
