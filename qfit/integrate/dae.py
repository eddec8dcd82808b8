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
0 by a batched damped Newton method (:func:`solve_algebraic`),

.. math::  z^{k+1} = z^k - \lambda_k\, g_z(z^k)^{-1} g(z^k),

g_z by forward differences, :math:`\lambda_k` halved from 1 until
:math:`\|g\|_2` decreases by the Armijo factor (at most
:data:`NEWTON_HALVINGS` times), until the full step is below
:data:`NEWTON_TOL` (1 + |z|) in every component.  It starts from
``Model.algebraic_guess``; a column that does not converge in
:data:`NEWTON_ITERATIONS` iterations, meets a singular g_z or values that
are not finite stops the integration with a message naming the model, the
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

*Switches.*  ``switch`` sees (x, z); after a switch fires the states jump
by the model's ``jump`` (if any) and z is made consistent again from its
left value, in the same Newton method, as the integrator's jump map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qfit.errors import ModelError
from qfit.integrate.rkf45 import FD_STEP
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import TIME_FD
from qfit.models.base import Model

#: Newton's method on g: the full step is below NEWTON_TOL (1 + |z|) in every
#: component; at most NEWTON_ITERATIONS iterations, the step halved at most
#: NEWTON_HALVINGS times per iteration
NEWTON_TOL = 1e-12
NEWTON_ITERATIONS = 50
NEWTON_HALVINGS = 10
#: the sufficient decrease of ||g|| a damped step must give (Armijo)
ARMIJO = 1e-4


# -- Newton's method on the constraint ------------------------------------------------

@dataclass(frozen=True, eq=False)
class AlgebraicSolve:
    """The outcome of :func:`solve_algebraic` for N columns: z (nz, N) (NaN
    where it failed), ``converged`` (N,), the residual norm |g|_2 (N,) at the
    last iterate and why each failed column failed (index -> reason)."""

    z: np.ndarray
    converged: np.ndarray
    g_norm: np.ndarray
    last: np.ndarray
    reasons: dict

    def first_failure(self) -> int | None:
        bad = np.flatnonzero(~self.converged)
        return int(bad[0]) if bad.size else None


def _guess(model, t, x, p, u, z_start):
    if z_start is not None:
        return np.array(z_start, dtype=float).reshape(model.n_algebraic, t.shape[0])
    from qfit.models.base import as_rows

    return as_rows(model.algebraic_guess(t, x, p, u), model.n_algebraic, t.shape[0],
                   model.name, "algebraic_guess")


def _constraint(model, t, x, z, p, u, sign):
    return model.eval_algebraic("constraint", t, x, z, p, u, sign)


def _columns(a, reps):
    """a (rows, n) repeated ``reps`` times along the columns (block-major)."""
    return np.tile(a, (1, reps)) if a is not None else None


def constraint_jacobian(model, t, x, z, p, u, sign, g):
    """g_z (n, nz, nz) by forward differences, one model call over nz n columns."""
    nz, n = z.shape
    delta = FD_STEP * np.maximum(1.0, np.abs(z))                      # (nz, n)
    zz = np.repeat(z[:, None, :], nz, axis=1)                          # (nz, nz(dir), n)
    zz[np.arange(nz), np.arange(nz), :] += delta
    gg = _constraint(model, np.tile(t, nz), _columns(x, nz), zz.reshape(nz, nz * n),
                     _columns(p, nz), _columns(u, nz), _columns(sign, nz))
    J = (gg.reshape(nz, nz, n) - g[:, None, :]) / delta[None, :, :]     # (row, dir, n)
    return np.moveaxis(J, 2, 0)


def _newton_steps(J, g):
    """-J^{-1} g per column (n, nz, nz), (nz, n); NaN columns where J is singular."""
    n, nz = J.shape[0], J.shape[1]
    ok = np.isfinite(J).all(axis=(1, 2))
    if ok.any():
        # a singular matrix fails the whole stack: solve only the regular ones
        sv = np.linalg.svd(np.where(ok[:, None, None], J, 0.0), compute_uv=False)
        ok &= sv[:, -1] > 1e-13 * np.maximum(sv[:, 0], 1e-300)
    step = np.full((nz, n), np.nan)
    if ok.any():
        step[:, ok] = -np.linalg.solve(J[ok], g[:, ok].T[:, :, None])[:, :, 0].T
    return step, ok


def solve_algebraic(model, t, x, p, u, sign=None, z_start=None) -> AlgebraicSolve:
    """z with g(t, x, z, p, u) = 0 for every column (module doc), from
    ``z_start`` (nz, N) or the model's algebraic_guess.  Never raises for a
    column that fails: its z is NaN and its reason recorded."""
    t = np.asarray(t, dtype=float).reshape(-1)
    z = _guess(model, t, x, p, u, z_start)
    n = t.shape[0]
    with np.errstate(all="ignore"):
        g = _constraint(model, t, x, z, p, u, sign)
    state = _NewtonState(z, g, n)
    active = np.flatnonzero(np.isfinite(g).all(axis=0) & np.isfinite(z).all(axis=0))
    state.fail(np.setdiff1d(np.arange(n), active), "gave a constraint() value that is not "
               "finite at the start")
    for _ in range(NEWTON_ITERATIONS):
        if not active.size:
            break
        active = state.iterate(model, active, t, x, p, u, sign)
    state.fail(active, f"did not converge in {NEWTON_ITERATIONS} iterations")
    return state.outcome()


class _NewtonState:
    """The iterates of :func:`solve_algebraic` (all columns) and the columns' fates."""

    def __init__(self, z, g, n):
        self.z, self.g = z.copy(), g.copy()
        self.last = z.copy()
        self.converged = np.zeros(n, dtype=bool)
        self.reasons = {}

    def fail(self, cols, reason):
        for k in np.asarray(cols, dtype=np.int64):
            self.reasons.setdefault(int(k), reason)

    def iterate(self, model, cols, t, x, p, u, sign):
        """One damped Newton step of the columns ``cols``; returns those still running."""
        sel = (t[cols], x[:, cols], p[:, cols], None if u is None else u[:, cols],
               None if sign is None else sign[:, cols])
        z, g = self.z[:, cols], self.g[:, cols]
        with np.errstate(all="ignore"):
            J = constraint_jacobian(model, sel[0], sel[1], z, sel[2], sel[3], sel[4], g)
        step, regular = _newton_steps(J, g)
        self.fail(cols[~regular], "met a singular Jacobian dg/dz (the model is not of "
                  "index 1 there, or the start lies where the constraint has no regular root)")
        done = regular & (np.abs(step) <= NEWTON_TOL * (1.0 + np.abs(z))).all(axis=0)
        z_new, g_new = self._damped(model, sel, z, g, np.where(regular, step, 0.0), done)
        finite = np.isfinite(g_new).all(axis=0) & np.isfinite(z_new).all(axis=0)
        self.fail(cols[regular & ~finite], "reached values where constraint() is not finite")
        keep = regular & finite
        self.z[:, cols[keep]], self.g[:, cols[keep]] = z_new[:, keep], g_new[:, keep]
        self.last[:, cols] = np.where(keep, z_new, z)
        self.converged[cols[keep & done]] = True
        return cols[keep & ~done]

    @staticmethod
    def _damped(model, sel, z, g, step, done):
        """z + lambda step, g there: lambda halved until ||g|| decreases enough."""
        t, x, p, u, sign = sel
        norm = np.linalg.norm(g, axis=0)
        lam = np.ones(z.shape[1])
        z_new, g_new = z + step, None
        with np.errstate(all="ignore"):
            g_new = _constraint(model, t, x, z_new, p, u, sign)
            for _ in range(NEWTON_HALVINGS):
                worse = ~done & ~(np.linalg.norm(g_new, axis=0) <= (1 - ARMIJO * lam) * norm)
                if not worse.any():
                    break
                lam[worse] *= 0.5
                idx = np.flatnonzero(worse)
                z_new[:, idx] = z[:, idx] + lam[idx] * step[:, idx]
                g_new[:, idx] = _constraint(model, t[idx], x[:, idx], z_new[:, idx], p[:, idx],
                                            None if u is None else u[:, idx],
                                            None if sign is None else sign[:, idx])
        return z_new, g_new

    def outcome(self) -> AlgebraicSolve:
        z = self.z.copy()
        z[:, ~self.converged] = np.nan
        return AlgebraicSolve(z=z, converged=self.converged.copy(),
                              g_norm=np.linalg.norm(self.g, axis=0), last=self.last,
                              reasons=self.reasons)


def consistent_start(model, t, x, p, u, sign=None, z_start=None) -> np.ndarray:
    """z (nz, N) consistent with x at t; raises the TrajectoryError of the first
    column where Newton's method fails (names the model, time and trajectory)."""
    solved = solve_algebraic(model, t, x, p, u, sign, z_start)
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


def check_start(model, t, x, p, u, sign=None) -> None:
    """Raise the error of :func:`consistent_start` at a model's initial values,
    naming them "the start (the initial values)"."""
    from qfit.integrate.status import TrajectoryError

    check_declaration(model)
    try:
        consistent_start(model, t, x, p, u, sign)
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


def start_sensitivities(model, t, x, z, p, u, sign, sens_params):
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
    g = _constraint(model, t, x, z, p, u, sign)
    gg = _constraint(model, np.tile(t, m), xs.reshape(nx, m * n), zs.reshape(nz, m * n),
                     ps.reshape(p.shape[0], m * n), _columns(u, m), _columns(sign, m))
    delta = np.concatenate([dx, dp, dz])                                 # (m, n)
    D = (gg.reshape(nz, m, n) - g[:, None, :]) / delta[None]             # (nz, m, n)
    Jz = np.moveaxis(D[:, nx + npd:], 2, 0)                              # (n, nz, nz)
    rhs = np.moveaxis(D[:, :nx + npd], 2, 0)                             # (n, nz, nx+npd)
    Z = -np.linalg.solve(Jz, rhs)                                        # (n, nz, nx+npd)
    Z = np.moveaxis(Z, 0, 2)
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
        out = np.empty(y.shape)
        out[:self.nx] = self.model.eval_algebraic("rhs", t, x, z, p, u, sign)
        out[self.nx:] = self.model.eval_algebraic("constraint", t, x, z, p, u, sign)
        return out

    def eval_output(self, t, y, p, u, sign=None) -> np.ndarray:
        x, z = self.split(y)
        return self.model.eval_algebraic("output", t, x, z, p, u, sign)

    def eval_switch(self, t, y, p, u) -> np.ndarray:
        x, z = self.split(y)
        return self.model.eval_algebraic("switch", t, x, z, p, u)

    def jump(self, index, t, y, p, u, sign):
        x, z = self.split(y)
        model = self.model
        if type(model).jump is not Model.jump:
            x = model.eval_algebraic_jump(index, t, x, z, p, u, sign)
        z_new = solve_algebraic(model, t, x, p, u, sign, z_start=z).z
        return np.concatenate([x, z_new])

    def eval_jump(self, index, t, y, p, u, sign) -> np.ndarray:
        return self.jump(index, t, y, p, u, sign)

    def velocity(self, t, y, p, u, sign=None) -> np.ndarray:
        """(x', z') along the solution: z' = -g_z^{-1} (g_t + g_x x') (module doc)."""
        x, z = self.split(y)
        model = self.model
        f = model.eval_algebraic("rhs", t, x, z, p, u, sign)
        g = _constraint(model, t, x, z, p, u, sign)
        dt = TIME_FD * np.maximum(1.0, np.abs(t))
        tt = np.concatenate([t + dt, t - dt])
        gg = _constraint(model, tt, np.concatenate([x + dt * f, x - dt * f], axis=1),
                         _columns(z, 2), _columns(p, 2), _columns(u, 2), _columns(sign, 2))
        n = t.shape[0]
        g_dot = (gg[:, :n] - gg[:, n:]) / (2 * dt)
        J = constraint_jacobian(model, t, x, z, p, u, sign, g)
        z_dot = -np.linalg.solve(J, g_dot.T[:, :, None])[:, :, 0].T
        return np.concatenate([f, z_dot])


def integrate_algebraic(model, t0, t1, x0, p, *, method, control=None, sign0=None,
                        sensitivities=False, sens_params=None, **options):
    """:func:`qfit.integrate.integrate` of a model with algebraic states:
    x0 (nx, N) or, with starts for z, (nx + nz, N); the start made
    consistent, the mass-matrix system integrated by the linearly implicit
    method (module doc).  Returns an :class:`AlgebraicSolution`."""
    from qfit.integrate.solve import integrate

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
    sign = _start_modes(model, t0, x, p, u, sign0, z_start)
    z = consistent_start(model, t0, x, p, u, sign, z_start)
    system = AlgebraicSystem(model)
    inner = integrate(system, t0, t1, np.concatenate([x, z]), p, control=control, sign0=sign,
                      sensitivities=sensitivities, sens_params=sens_params, method="rodas",
                      **options)
    zx = zp = None
    if sensitivities:
        zx, zp = start_sensitivities(model, t0, x, z, p, u, sign, inner.sens_params)
    return AlgebraicSolution(system, inner, zx, zp)


def _start_modes(model, t0, x, p, u, sign0, z_start):
    """The modes at t0 (nsw, N): ``sign0``, or the side of each switching
    function at the consistent start (z found in the modes of the guess)."""
    if sign0 is not None or not model.n_switches:
        return None if sign0 is None else np.asarray(sign0, dtype=float)
    z = _guess(model, t0, x, p, u, z_start)
    for _ in range(2):
        sign = np.where(model.eval_algebraic("switch", t0, x, z, p, u) >= 0, 1.0, -1.0)
        z = consistent_start(model, t0, x, p, u, sign, z)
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


class AlgebraicSolution:
    """A :class:`qfit.integrate.dense.Solution` of a model with algebraic
    states, read through its differential states: x_end, Gx_end = dx/dx0
    and Gp_end = dx/dp (nx rows) are total derivatives (module doc), z_end
    the algebraic states at t1; :meth:`states`, :meth:`algebraic` and
    :meth:`outputs` as the Solution's.  Everything else (events, modes,
    step counts) is the integration's."""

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
        y, gx, gp = self._inner.states(t, traj, sensitivities=True)
        traj = np.broadcast_to(np.asarray(traj, dtype=np.int64), np.shape(y[0]))
        gx, gp = _chain(gx[:self.nx], self.nx, self._zx, self._zp, gp[:self.nx], traj)
        return y[:self.nx], gx, gp

    def algebraic(self, t, traj):
        """z (nz, M) at (t, traj), from the dense output."""
        return self._inner.states(t, traj, sensitivities=False)[self.nx:]

    def outputs(self, t, traj, sensitivities=False, time_derivative=False, **options):
        """As :meth:`qfit.integrate.dense.Solution.outputs`: y, and the total
        derivatives Hx = dy/dx0, Hp = dy/dp, and dy/dt."""
        inner = self._inner
        t = np.asarray(t, dtype=float).reshape(-1)
        traj = np.broadcast_to(np.asarray(traj, dtype=np.int64), t.shape)
        got = inner.outputs(t, traj, sensitivities=sensitivities, **options)
        res = [got] if not sensitivities else list(got)
        if sensitivities:
            res[1], res[2] = _chain(res[1], self.nx, self._zx, self._zp, res[2], traj)
        if time_derivative:
            res.append(self._output_rate(t, traj))
        return res[0] if len(res) == 1 else tuple(res)

    def _output_rate(self, t, traj):
        """dy/dt: a central difference along (1, x', z') (module doc)."""
        inner, system = self._inner, self.system
        y = inner.states(t, traj, sensitivities=False)
        sign = inner._sign[:, inner._locate(t, traj)].astype(float, copy=False)
        p = inner.p[:, traj]
        u = inner._rhs.controls(t)
        v = system.velocity(t, y, p, u, sign)
        dt = TIME_FD * np.maximum(inner.t1[traj] - inner.t0[traj], 1e-3 * np.abs(t))
        dt = np.where(dt > 0, dt, TIME_FD)
        tt = np.concatenate([t + dt, t - dt])
        yy = system.eval_output(tt, np.concatenate([y + dt * v, y - dt * v], axis=1),
                                _columns(p, 2), inner._rhs.controls(tt), _columns(sign, 2))
        M = t.size
        return (yy[:, :M] - yy[:, M:]) / (2 * dt)
