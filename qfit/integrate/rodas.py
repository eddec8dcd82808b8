"""One batched step of the linearly implicit Rosenbrock method RODAS5P.

The method (Steinebach, "Construction of Rosenbrock-Wanner method Rodas5P
and numerical benchmarks within the Julia Differential Equations package",
BIT Numer. Math. 63, 27 (2023); tableau in :mod:`qfit.integrate.tableau`)
is of order 5 with an embedded solution of order 4, 8 stages, L-stable,
stiffly accurate and of order 5 for index-1 DAEs.  It solves M y' = f(t, y)
with a diagonal mass matrix M (1 for a differential, 0 for an algebraic
row; M = I without ``mass_diagonal`` on the model) in the transformed form
of Hairer & Wanner (Solving ODEs II, IV.7 (7.25) and VI.4):

    W = M / (h gamma) - J,
    W u_i = f(t + alpha_i h, y + sum_j a_ij u_j) + sum_{j<i} (c_ij / h) M u_j
            + gamma_i h f_t,                                     i = 1..8
    y1 = y + sum_i m_i u_i,     est = u_8,

with J = f_y at (t, y) and f_t = df/dt there (forward differences: the
right derivative, so a step that starts at a kink of the controls sees the
new slope).  J comes from ``model.jacobian()`` or from batched forward
differences (one model call with nx perturbed columns and one
time-perturbed column per trajectory, :func:`jacobian_and_time_derivative`;
the step of state j is FD_STEP (|x_j| + floor_j) with floor = atol/rtol in
[1e-10, 1], so a small state such as Robertson's y2 ~ 1e-5 is perturbed
relative to its own size).  RODAS5P is not a W-method: its order needs J
itself, so J is formed at every new point (and kept for the retry after a
rejected step, at the same point).  One W per step and trajectory,
(n, nx, nx) stacked for all running trajectories, is inverted in one
batched call and serves all stages and all sensitivity directions.

*Sensitivities* by internal numerical differentiation: the same scheme for
the augmented system (x, D), x' = f, D' = F_D := f_x D + f_p e, whose
Jacobian is block lower triangular, [[J, 0], [dF_D/dx, J]].  The blocks on
the diagonal are W's, so the directions (columns of G_x, G_p) solve with
the same W^-1, after the nominal stage u_i:

    W uD_i = (f(t_i, Y_i + eps YD_i, p + eps e) - f(t_i, Y_i, p)) / eps
             + sum_{j<i} (c_ij / h) M uD_j + (dF_D/dx) u_i + gamma_i h dF_D/dt,
    YD_i = D + sum_j a_ij uD_j.

The last two terms (:class:`_JacobianAlongDirections`) are second
differences of f: a central difference of F_D along u_i (with larger
direction steps of their own) and a forward one in t, both at the step's
start.  A W-method (ROS34PW2, which this stepper also runs,
``coefficients``) keeps its order without them; RODAS5P's directions drop
to order 2 without them (measured in ``tests/test_rodas.py`` with fixed
steps: order 5 for x, the directions within 1e-6 with them).  They cost 2
model calls per stage with the nominal and nd direction columns.

*Dense output.*  RODAS5P's continuous extension of order 4 is a quartic in
theta, y(theta) = (1 - theta) y0 + theta y1 + theta (1 - theta) P(theta).
A piece is stored in the format of the RKF4(5) pieces (y_k, h s_k, y_k+1,
h s_k+1, eta_3/5) with eta_3/5 = y(3/5) and the slopes s of y(theta) at
the ends (:class:`RosenbrockStep`, from RosenbrockCoefficients.outputs);
the quartic of seed eq. 4.57/4.58 through these data *is* y(theta).  Not
f at the ends: at a stiff component f magnifies the local error by
h |lambda| (on Robertson's kinetics the interpolated values were 40-100
times less accurate than the step ends with f).  So Store, switch
location (Brent on the dense output) and output sensitivities work
unchanged, for algebraic states too.

Bad input: a W that is singular or not finite stops with a message naming
the model, trajectory, time and step size (the algebraic part of a DAE with
singular dg/dz is not of index 1); for an ODE (M = I) such a step is
rejected instead, since W is regular for all small enough h.  A user
``jacobian()`` of the wrong shape or with values that are not finite stops
with a message naming the model's method.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from qfit.errors import ModelError
from qfit.integrate.failure import point_context
from qfit.integrate.rkf45 import FD_STEP
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.tableau import RODAS5P

#: J (and f_t) serve this many accepted steps.  RODAS5P needs the exact
#: Jacobian, so J is formed at every new point; after a rejected step it is
#: kept for the retry from the same point.
JAC_REUSE = 1

#: the stepper's floats: RODAS5P in the transformed form (tableau.py)
COEFFICIENTS = RODAS5P.transformed()
GAMMA = COEFFICIENTS.gamma
#: the order of the embedded solution (the controller's exponent is 1/(ORDER_LOW + 1))
ORDER = RODAS5P.order
ORDER_LOW = RODAS5P.order_low

#: the second differences of the directions' stages (_JacobianAlongDirections):
#: a central difference along the stage, its step relative to the states'
#: scale 1 + |x|; the directions inside it with ALONG_EPS times the usual
#: difference steps; the time step (forward), relative to the step.  The
#: nested differences amplify rounding by 1 / (eps delta), and the model's
#: own cancellations (a stiff rhs sums terms far larger than f) raise it
#: further.  Measured against rkf45 at rtol 1e-12, sensitivities at rtol
#: 1e-7 .. 1e-10 on a stiff piecewise linear oscillator with switches
#: (lambda to 1e4) and on Robertson's kinetics: with the step's own eps and a
#: forward difference at 1e-5, errors of 1e-4 .. 2e-3 relative (a linear
#: model, where the term is 0, included); with these values 1e-9 .. 1.5e-7;
#: on the pendulum DAE 1.3e-6 off central differences of whole integrations.
ALONG_STEP = 3e-3
ALONG_EPS = 1000.0
TIME_ALONG_STEP = 1e-3

def mass_of(model):
    """The diagonal of the model's mass matrix (nx,), None for M = I."""
    mass = getattr(model, "mass_diagonal", None)
    if mass is None:
        return None
    mass = np.asarray(mass, dtype=float).reshape(-1)
    if mass.shape != (model.n_states,) or not np.all((mass == 0.0) | (mass == 1.0)):
        raise ModelError(f"model {model.name}: mass_diagonal must have one value 1.0 "
                         f"(differential) or 0.0 (algebraic) per state "
                         f"({', '.join(model.states)}), got {mass.tolist()}")
    return None if np.all(mass == 1.0) else mass


# -- Jacobian -----------------------------------------------------------------------
def time_step(t, scale):
    """The difference step in t (n,), exactly representable as a
    difference of times."""
    dt = FD_STEP * np.maximum(np.abs(t), scale)
    return (t + dt) - t


def _time_derivative(f, f1, f2, dt):
    """f_t from f at t, t + dt, t + 2 dt: the one-sided difference of
    second order (one-sided: a step that starts at a kink of the controls
    sees the slope after it).  A forward difference's error dt f_tt is not
    small enough for a method that needs f_t itself: on a stiff linear
    model forced by sin t (lambda = 1e5, t to 200, rtol 1e-10) RODAS5P took
    380000 steps with it, 7800 with this one."""
    return _finite_or_zero((4.0 * f1 - 3.0 * f - f2) / (2.0 * dt))


def jacobian_and_time_derivative(rhs, cols, t, x, f, sign, scale):
    """(J (nx, nx, n), f_t (nx, n)) at (t, x), f = f(t, x) known: from
    ``model.jacobian`` if it has one (and two columns in t), else by
    forward differences in one model call of (nx + 2) n columns (f_t:
    :func:`_time_derivative`)."""
    model = rhs.model
    nx, n = x.shape
    p = rhs.select(cols)[0]
    dt = time_step(t, scale)
    later = np.concatenate([t + dt, t + 2.0 * dt])
    u = rhs.controls(t)
    if has_jacobian(model):
        jac = _user_jacobian(rhs, cols, t, x, p, u, sign)
        rhs.n_calls += 1
        F = model.eval_rhs(later, np.tile(x, 2), np.tile(p, 2), rhs.controls(later),
                           None if sign is None else np.tile(sign, 2))
        return jac, _time_derivative(f, F[:, :n], F[:, n:], dt)
    dx = FD_STEP * (rhs.state_floor + np.abs(x))       # (nx, n)
    dx = (x + dx) - x
    wide = np.empty((nx, nx + 2, n))
    wide[:] = x[:, None, :]
    diag = np.arange(nx)
    wide[diag, diag, :] += dx
    tw = np.concatenate([np.tile(t, nx), later])
    uw = np.concatenate([np.tile(u, (1, nx)), rhs.controls(later)], axis=1)
    sw = None if sign is None else np.tile(sign, (1, nx + 2))
    rhs.n_calls += 1
    F = model.eval_rhs(tw, wide.reshape(nx, -1), np.tile(p, (1, nx + 2)), uw, sw)
    F = F.reshape(nx, nx + 2, n)
    ft = _time_derivative(f, F[:, nx, :], F[:, nx + 1, :], dt)
    F = F[:, :nx, :]
    F -= f[:, None, :]
    # J[i, j, k] = d f_i / d x_j of column k
    return _finite_or_zero(F / dx[None, :, :]), ft


def _finite_or_zero(a):
    """a with 0 where it is not finite: a difference that leaves the model's
    domain (the step itself may stay inside it) gives no information, and
    a finite J nearby serves the step's error control better than none."""
    if math.isfinite(np.add.reduce(a, axis=None)):
        return a
    return np.where(np.isfinite(a), a, 0.0)


def spectral_radii(rhs, cols, t, x, f, sign, scale):
    """max |eigenvalue| of J at (t, x) per column (n,), NaN where J is not
    finite (the test of integrate(method="auto"), qfit.integrate.failure)."""
    return radii_of(jacobian_and_time_derivative(rhs, cols, t, x, f, sign, scale)[0])


def radii_of(jac):
    """max |eigenvalue| (n,) of the matrices jac (nx, nx, n), NaN where not finite."""
    J = np.ascontiguousarray(jac.transpose(2, 0, 1))
    bad = ~np.isfinite(J).all(axis=(1, 2))
    if bad.any():
        J[bad] = 0.0
    rate = np.abs(np.linalg.eigvals(J)).max(axis=1) if J.shape[1] else np.zeros(J.shape[0])
    rate[bad] = np.nan
    return rate


def has_jacobian(model) -> bool:
    from qfit.models.base import Model
    return type(model).jacobian is not Model.jacobian


def _user_jacobian(rhs, cols, t, x, p, u, sign):
    """model.jacobian() (nx, nx, n); a wrong shape or a value that is not
    finite stops, naming the trajectory and time (the first column)."""
    model = rhs.model
    try:
        jac = model.eval_jacobian(t, x, p, u, sign)
    except ModelError as exc:
        _fail_jacobian(rhs, cols, t, x, p, u, 0, str(exc))
    bad = ~np.isfinite(jac).all(axis=(0, 1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        rows, columns = np.nonzero(~np.isfinite(jac[:, :, k]))
        entries = ", ".join(f"d {model.states[i]}'/d {model.states[j]}"
                            for i, j in zip(rows[:4], columns[:4]))
        _fail_jacobian(rhs, cols, t, x, p, u, k,
                       f"model {model.name}: jacobian() returned values that are not "
                       f"finite ({entries}); {model.where('jacobian')}")
    return jac


def _fail_jacobian(rhs, cols, t, x, p, u, k, what):
    fail(IntegrationStatus.BAD_JACOBIAN, int(cols[k]), float(t[k]),
         point_context(rhs.model, float(t[k]), x[:, k], p[:, k], u[:, k]), what=what)


# -- the iteration matrix -------------------------------------------------------------
def inverse_iteration_matrix(rhs, cols, t, h, x, jac, mass, gamma=GAMMA):
    """W^-1 (n, nx, nx) for W = M/(h gamma) - J (J ``jac`` (nx, nx, n)), and
    the mask (n,) of the columns where W is singular or not finite (None:
    none; their W^-1 is the identity, their step is rejected).  With
    algebraic rows such a W stops."""
    nx = x.shape[0]
    W = np.negative(jac.transpose(2, 0, 1), order="C")
    diag = np.arange(nx)
    scale = 1.0 / (h * gamma)                        # (n,)
    W[:, diag, diag] += scale[:, None] if mass is None else scale[:, None] * mass[None, :]
    try:
        inv = np.linalg.inv(W)
    except np.linalg.LinAlgError:
        sign, _ = np.linalg.slogdet(W)
        bad = (sign == 0) | ~np.isfinite(W).all(axis=(1, 2))
        W[bad] = np.eye(nx)
        inv = np.linalg.inv(W)
    else:
        if math.isfinite(np.add.reduce(inv, axis=None)):
            return inv, None
        bad = np.zeros(h.shape, dtype=bool)
    bad |= ~np.isfinite(inv).all(axis=(1, 2))
    inv[bad] = np.eye(nx)
    if mass is not None:
        k = int(np.flatnonzero(bad)[0])
        _fail_singular(rhs, cols, t, h, x, jac, mass, k)
    return inv, bad


def _fail_singular(rhs, cols, t, h, x, jac, mass, k):
    model = rhs.model
    algebraic = np.flatnonzero(mass == 0.0)
    names = ", ".join(model.states[i] for i in algebraic)
    if not np.isfinite(jac[:, :, k]).all():
        why = "the Jacobian of rhs() is not finite here"
    else:
        why = (f"the algebraic equations (the rows of {names}) have a singular Jacobian "
               f"with respect to the algebraic states {names}, so the DAE is not of index 1 "
               f"here")
    traj = int(cols[k])
    p = rhs.p[:, traj]
    u = rhs.controls(np.array([t[k]]))[:, 0]
    fail(IntegrationStatus.SINGULAR_MATRIX, traj, float(t[k]),
         point_context(model, float(t[k]), x[:, k], p, u), h=float(h[k]), why=why)


def _solve(inv, R):
    """W^-1 R for R (nx, k, n): one batched product (n, nx, nx) @ (n, nx, k)."""
    return np.matmul(inv, R.transpose(2, 0, 1)).transpose(1, 2, 0)


# -- the step -----------------------------------------------------------------------------
class StepStart(NamedTuple):
    """Where Rosenbrock steps start: trajectories ``cols``; t (n,); x and
    k1 = f(t, x) (nx, n); directions D and their slopes KD1 (nx, nd, n) or
    None; modes ``sign`` (nsw, n); J ``jac`` (nx, nx, n) and f_t ``ft``
    (nx, n).  A WorkingSet has the same fields."""

    cols: np.ndarray
    t: np.ndarray
    x: np.ndarray
    k1: np.ndarray
    D: np.ndarray | None
    KD1: np.ndarray | None
    sign: np.ndarray
    jac: np.ndarray
    ft: np.ndarray


def rodas_step(rhs, start, h, mass, perturbation=None, coefficients=COEFFICIENTS):
    """One Rosenbrock step (RODAS5P unless ``coefficients``, a
    RosenbrockCoefficients, say otherwise) of length h (n,) from ``start``
    (a StepStart), with the mass diagonal ``mass`` (None: M = I);
    ``perturbation`` as in :func:`qfit.integrate.rkf45.rk_step`.

    Returns a RosenbrockStep; est is NaN where a stage is not finite or W is
    singular (the step is rejected)."""
    cols, t, x, D = start.cols, start.t, start.x, start.D
    m, m_hat = coefficients.m, coefficients.m_hat
    nx, n = x.shape
    nd = 0 if D is None or not rhs.nd else D.shape[1]
    inv, singular = inverse_iteration_matrix(rhs, cols, t, h, x, start.jac, mass,
                                             coefficients.gamma)
    if nd and perturbation is None:
        perturbation = rhs.perturbation(cols, x, D)
    X = np.empty((nx, nd + 1, n))          # nominal, then the directions
    X[:, 0] = x
    if nd:
        X[:, 1:] = D
    U, last = _stages(rhs, start, h, X, inv, mass, perturbation, coefficients)
    rows = coefficients.outputs
    scratch = np.empty_like(X)
    if coefficients.y1_from_last:
        out = np.multiply(U[-1], m[-1])
        out += last
    else:
        out = _combination(rows[0], U, scratch)
        out += X
    err = _combination(rows[1], U[:, :, 0], scratch[:, 0])
    if singular is not None or not (math.isfinite(np.add.reduce(out, axis=None))
                                    and math.isfinite(np.add.reduce(err, axis=None))):
        bad = ~np.isfinite(err).all(axis=0) | ~np.isfinite(out).all(axis=(0, 1))
        if singular is not None:
            bad |= singular
        err[:, bad] = np.nan
    if coefficients.dense is None:
        return RosenbrockStep(out[:, 0], out[:, 1:] if nd else None, err)
    mid = _combination(rows[2], U, scratch)
    mid += X
    k_start = _combination(rows[3], U, scratch)
    k_start /= h
    k_end = _combination(rows[4], U, scratch)
    k_end /= h
    return RosenbrockStep(out[:, 0], out[:, 1:] if nd else None, err, mid[:, 0],
                          mid[:, 1:] if nd else None, k_start[:, 0], k_end[:, 0],
                          k_start[:, 1:] if nd else None, k_end[:, 1:] if nd else None)


def _combination(weights, U, scratch):
    """sum_i weights_i U[i], accumulated stage by stage in a fixed order, so
    that each column's result does not depend on the other columns (a
    matrix product's rounding does: working.py's promise); zero weights
    are skipped.  ``scratch``: an array of U[0]'s shape to work in."""
    total = None
    for w, u in zip(weights, U):
        if w == 0.0:
            continue
        if total is None:
            total = w * u
        else:
            np.multiply(u, w, out=scratch)
            total += scratch
    return np.zeros_like(scratch) if total is None else total


class RosenbrockStep(NamedTuple):
    """A step's x1, D1, error estimate est (nx, n), and its dense output in
    the form of the RKF4(5) pieces: x35 and D35 at tau = 3/5, and the
    slopes of the interpolant at the step's start and end (k_start, k_end,
    KD_start, KD_end).  They are the slopes of the method's own continuous
    extension, not f: at a stiff component, f at the step's ends magnifies
    the local error by h |lambda| (module doc).  None for a method without
    a continuous extension, and D terms without directions."""

    x: np.ndarray
    D: np.ndarray | None
    est: np.ndarray
    x35: np.ndarray | None = None
    D35: np.ndarray | None = None
    k_start: np.ndarray | None = None
    k_end: np.ndarray | None = None
    KD_start: np.ndarray | None = None
    KD_end: np.ndarray | None = None


def _stages(rhs, start, h, X, inv, mass, perturbation, coefficients):
    """The stage increments U (s, nx, nd + 1, n) of the nominal columns and
    the directions from X (nx, nd + 1, n), the states and directions of
    ``start``, with W^-1 ``inv`` (module doc), and the last stage's point.
    For a method that needs the exact Jacobian, the directions' stages also
    get the derivative of J along them times the nominal stage, and their
    f_t (module doc)."""
    gamma, a, c, m = coefficients.gamma, coefficients.a, coefficients.c, coefficients.m
    alpha, gamma_sum = coefficients.alpha, coefficients.gamma_sum
    cols, t, sign, ft = start.cols, start.t, start.sign, start.ft
    stages = m.size
    nx, k, n = X.shape
    nd = k - 1
    U = np.empty((stages, nx, k, n))
    scratch = np.empty((nx, k, n))
    R = np.empty((nx, k, n))
    inv_h = 1.0 / h
    model, p = rhs.model, rhs.select(cols)[0]
    ts = alpha[1:, None] * h
    ts += t
    us = rhs.controls(ts.reshape(-1)).reshape(-1, stages - 1, n)
    along = _JacobianAlongDirections(rhs, start, h, perturbation) \
        if nd and not coefficients.w_method else None
    for i in range(stages):
        if i == 0:
            R[:, 0] = start.k1
            if nd:
                R[:, 1:] = start.KD1
        else:
            if coefficients.chained[i]:
                Y = np.multiply(U[i - 1], a[i, i - 1])
                Y += last
            else:
                Y = _combination(a[i, :i], U, scratch)
                Y += X
            last = Y
            if nd:
                f, FD = rhs(cols, ts[i - 1], Y[:, 0], Y[:, 1:], sign, u=us[:, i - 1],
                            perturbation=perturbation)
                R[:, 1:] = FD
            else:
                rhs.n_calls += 1     # the nominal call of BatchRHS, without its wrapper
                f = model.eval_rhs(ts[i - 1], Y[:, 0], p, us[:, i - 1], sign)
            R[:, 0] = f
        if gamma_sum[i]:
            R[:, 0] += (gamma_sum[i] * h) * ft
        if i:
            CU = _combination(c[i, :i], U, scratch)
            CU *= inv_h
            if mass is not None:
                CU *= mass[:, None, None]
            R += CU
        if along is None:
            U[i] = _solve(inv, R)
            continue
        U[i, :, :1] = _solve(inv, R[:, :1])
        R[:, 1:] += along.times(U[i, :, 0])
        if gamma_sum[i]:
            along.add_time_derivative(R[:, 1:], gamma_sum[i] * h)
        U[i, :, 1:] = _solve(inv, R[:, 1:])
    return U, last


class _JacobianAlongDirections:
    """For a Rosenbrock method that needs the exact Jacobian, the terms of
    the directions' stages that a W-method may drop (module doc): with
    F_D(t, x) = f_x D + f_p e (the directions' slopes), the derivative of
    F_D along a nominal stage u at the step's start,

        (F'_D(t, x + delta u) - F'_D(t, x - delta u)) / (2 delta),

    F'_D the forward differences with ALONG_EPS times the step's direction
    steps (their own columns, so the stages' differences stay as they are),
    and F_D's time derivative (F_D(t + dt, x) - F_D(t, x)) / dt with the
    step's.  Both are second differences of f, so their steps are much
    larger than a first difference's: delta u is ALONG_STEP of the states'
    scale, dt is TIME_ALONG_STEP of the step (inside the step: it ends at
    the next kink of the controls).  2 model calls per stage and 1 per
    step, each with the nominal column and the nd directions."""

    def __init__(self, rhs, start, h, perturbation):
        self.rhs, self.start, self.h, self.perturbation = rhs, start, h, perturbation
        self.wide = rhs.perturbation(start.cols, start.x, start.D, factor=ALONG_EPS)
        self.scale = 1.0 + np.abs(start.x)
        self._ft = None            # dF_D/dt, once needed (None: not yet; 0: f_t = 0)

    def times(self, u):
        """dF_D/dx u (nx, nd, n) for a nominal stage u (nx, n)."""
        start = self.start
        size = np.max(np.abs(u) / self.scale, axis=0)
        delta = ALONG_STEP / np.maximum(size, ALONG_STEP)
        _, up = self.rhs(start.cols, start.t, start.x + delta * u, start.D, start.sign,
                         perturbation=self.wide)
        _, down = self.rhs(start.cols, start.t, start.x - delta * u, start.D, start.sign,
                           perturbation=self.wide)
        up -= down
        up /= 2.0 * delta
        return up

    def add_time_derivative(self, R, factor):
        """R += factor * dF_D/dt (R (nx, nd, n), factor (n,)); nothing for
        a model whose rhs does not change with t here (f_t = 0)."""
        if self._ft is None:
            start = self.start
            if not np.any(start.ft):
                self._ft = 0
            else:
                dt = TIME_ALONG_STEP * self.h
                dt = (start.t + dt) - start.t
                _, FD = self.rhs(start.cols, start.t + dt, start.x, start.D, start.sign,
                                 perturbation=self.perturbation)
                FD -= start.KD1
                FD /= dt
                self._ft = _finite_or_zero(FD)
        if not isinstance(self._ft, int):
            R += factor * self._ft


# -- for the integration loop ---------------------------------------------------------------
def refresh_jacobians(rhs, ws, idx=None):
    """J and f_t of the working-set columns ``idx`` (None: all) whose J is
    not usable (``ws.jac_fresh``, :func:`age_jacobians`)."""
    sel = np.arange(ws.n) if idx is None else idx
    stale = sel[~ws.jac_fresh[sel]]
    if not stale.size:
        return
    jac, ft = jacobian_and_time_derivative(
        rhs, ws.cols[stale], ws.t[stale], ws.x[:, stale], ws.k1[:, stale],
        None if ws.sign.shape[0] == 0 else ws.sign[:, stale], ws.scale[stale])
    if stale.size == ws.n:
        ws.jac, ws.ft = jac, ft
    else:
        ws.jac[:, :, stale] = jac
        ws.ft[:, stale] = ft
    ws.jac_fresh[stale] = True
    ws.jac_age[stale] = 0


def age_jacobians(ws, step, crossing):
    """After an iteration: J of an accepted step is one step older; it is
    renewed after JAC_REUSE steps, after a switch (``crossing``, a mask or
    None: the rhs changed), and after a rejected step if it is not at the
    current point (a better W may let the step pass)."""
    if step.rejected is None:
        ws.jac_age += 1
    else:
        ws.jac_age += step.accepted
        rej = step.rejected
        ws.jac_fresh[rej] &= ws.jac_age[rej] == 0
    ws.jac_fresh &= ws.jac_age < JAC_REUSE
    if crossing is not None:
        ws.jac_fresh &= ~crossing


def step_columns(rhs, ws, idx, h, mass, perturbation=None, refresh=True):
    """rodas_step of the working-set columns ``idx`` (None: all) from their
    points, steps of length h (of those columns); with
    ``refresh`` J is renewed first where it is not usable (else the J of
    the columns is used as it is)."""
    if refresh:
        refresh_jacobians(rhs, ws, idx)
    if idx is None:
        return rodas_step(rhs, ws, h, mass, perturbation)
    nd = ws.nd
    start = StepStart(ws.cols[idx], ws.t[idx], ws.x[:, idx], ws.k1[:, idx],
                      ws.D[:, :, idx] if nd else None, ws.KD1[:, :, idx] if nd else None,
                      ws.sign[:, idx], ws.jac[:, :, idx], ws.ft[:, idx])
    return rodas_step(rhs, start, h, mass,
                      None if perturbation is None else rhs.keep_columns(perturbation, idx))
