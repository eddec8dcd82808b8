"""One batched step of the linearly implicit Rosenbrock-W method ROS34PW2.

The method (Rang & Angermann, "New Rosenbrock W-methods of order 3 for
partial differential algebraic equations of index 1", BIT 45 (2005) 761-787;
tableau in :mod:`qfit.integrate.tableau`) solves M y' = f(t, y) with a
diagonal mass matrix M (1 for a differential, 0 for an algebraic row; M = I
without ``mass_diagonal`` on the model) in the transformed form of Hairer &
Wanner (Solving ODEs II, IV.7 (7.25) and VI.4):

    W = M / (h gamma) - J,
    W u_i = f(t + alpha_i h, y + sum_j a_ij u_j) + sum_{j<i} (c_ij / h) M u_j
            + gamma_i h f_t,                                     i = 1..4
    y1 = y + sum_i m_i u_i,     est = sum_i (m_i - m_hat_i) u_i,

with J ~ f_y at (t, y) and f_t = df/dt there (forward differences: the
right derivative, so a step that starts at a kink of the controls sees the
new slope).  One W per step and trajectory, (n, nx, nx) stacked for all
running trajectories, is inverted in one batched call and serves all four
stages and all sensitivity directions.

*Why a W-method.*  ROS34PW2 keeps its order 3 for *any* matrix in place of
f_y (the W-order conditions, checked in the tableau).  That allows

 * J from ``model.jacobian()`` or from batched forward differences (one
   model call with nx perturbed columns and one time-perturbed column per
   trajectory, :func:`jacobian_and_time_derivative`), kept for JAC_REUSE
   accepted steps and after a rejected step at its point; it is renewed
   after a switch and after a rejection with a lagged J
   (:func:`age_jacobians`);
 * sensitivities by internal numerical differentiation, the same scheme for
   the augmented system (x, D) with the nominal W for every direction: the
   directions D (columns of G_x, G_p) solve

       W uD_i = (f(t_i, Y_i + eps YD_i, p + eps e) - f(t_i, Y_i, p)) / eps
                + sum_{j<i} (c_ij / h) M uD_j,      YD_i = D + sum_j a_ij uD_j,

   one solve with nd + 1 right-hand sides per trajectory and stage.  This is
   the W-method applied to x' = f, D' = f_x D + f_p e with the block-diagonal
   matrix diag(J, .., J) in place of the augmented Jacobian, which also has
   f_xx D below the diagonal (and with 0 for the directions' time
   derivative).  For a W-method that leaves the order of G_x and G_p at 3;
   for a Rosenbrock method whose order needs the exact Jacobian (RODAS4,
   RODAS5P) the directions would need the derivative of J along D (a second
   derivative of f per direction and stage), or their order drops
   (measured in ``tests/test_rodas.py`` with fixed steps and the
   exact-Jacobian method RODAS3 of Sandu et al. 1997 in this very stepper:
   its state error falls with slope 3, the error of G_x and G_p with slope
   1; ROS34PW2's with slope 3 for all three).  ROS34PW2 is also L-stable,
   stiffly accurate (R(inf) = 0) and satisfies the index-1 DAE condition
   of order 3.  The price of order 3 is paid on the way: on Robertson's
   kinetics at rtol 1e-6 .. 1e-8 it takes about 3 to 5 times the steps of
   scipy's Radau (order 5), and a fast transient at a tight tolerance is
   resolved in fewer steps by RKF4(5), which is what ``method="auto"``
   exploits.

*Dense output.*  A Rosenbrock piece is stored in the format of the RKF4(5)
pieces (y_k, h f_k, y_k+1, h f_k+1, eta_3/5) with eta_3/5 the value at
tau = 3/5 of the cubic Hermite interpolant of the two end points and slopes
(:func:`hermite_mid`); the quartic of seed eq. 4.57/4.58 through these data
*is* that cubic (it reproduces cubics), so Store, switch location (Brent on
the dense output) and output sensitivities work unchanged, with an
interpolation error O(h^4), the order of the method's local error.  The
directions are interpolated the same way with their slopes f_x D + f_p e.
The "slopes" of an algebraic state are values of its equation g, so its
pieces are linear (:func:`qfit.integrate.dense.linear_rows`).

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
from qfit.integrate.tableau import ROS34PW2

#: J (and f_t) serve this many accepted steps (a W-method keeps its order
#: with a lagged J; module doc).  Measured: 3 saves a tenth of the time on a
#: linear problem, but on Robertson's kinetics it costs 12-19 % more step
#: attempts for the same model calls, so J is formed at every new point.
JAC_REUSE = 1

#: the stepper's floats: ROS34PW2 in the transformed form (tableau.py)
COEFFICIENTS = ROS34PW2.transformed()
GAMMA = COEFFICIENTS[0]
#: the order of the embedded solution (the controller's exponent is 1/(ORDER_LOW + 1))
ORDER = ROS34PW2.order
ORDER_LOW = ROS34PW2.order_low

# cubic Hermite basis at tau = 3/5: values (h00, h10, h01, h11) for
# (y0, h f0, y1, h f1)
_TAU = 0.6
_HERMITE_MID = (2 * _TAU ** 3 - 3 * _TAU ** 2 + 1, _TAU ** 3 - 2 * _TAU ** 2 + _TAU,
                -2 * _TAU ** 3 + 3 * _TAU ** 2, _TAU ** 3 - _TAU ** 2)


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


def hermite_mid(x0, hk0, x1, hk1):
    """The cubic Hermite interpolant at tau = 3/5 from the end values and
    slopes times h (any shape, elementwise): eta_3/5 of a Rosenbrock piece."""
    c0, c1, c2, c3 = _HERMITE_MID
    out = c0 * x0
    out += c1 * hk0
    out += c2 * x1
    out += c3 * hk1
    return out


# -- Jacobian -----------------------------------------------------------------------
def time_step(t, scale):
    """The forward-difference step in t (n,), exactly representable as a
    difference of times."""
    dt = FD_STEP * np.maximum(np.abs(t), scale)
    return (t + dt) - t


def jacobian_and_time_derivative(rhs, cols, t, x, f, sign, scale):
    """(J (nx, nx, n), f_t (nx, n)) at (t, x), f = f(t, x) known: from
    ``model.jacobian`` if it has one (and a forward difference in t), else
    by forward differences in one model call of (nx + 1) n columns."""
    model = rhs.model
    nx, n = x.shape
    p = rhs.select(cols)[0]
    dt = time_step(t, scale)
    u = rhs.controls(t)
    if has_jacobian(model):
        jac = _user_jacobian(rhs, cols, t, x, p, u, sign)
        rhs.n_calls += 1
        f_dt = model.eval_rhs(t + dt, x, p, rhs.controls(t + dt), sign)
        return jac, (f_dt - f) / dt
    dx = FD_STEP * (1.0 + np.abs(x))                   # (nx, n)
    dx = (x + dx) - x
    wide = np.empty((nx, nx + 1, n))
    wide[:] = x[:, None, :]
    diag = np.arange(nx)
    wide[diag, diag, :] += dx
    tw = np.tile(t, nx + 1)
    tw[nx * n:] += dt
    uw = np.concatenate([np.tile(u, (1, nx)), rhs.controls(t + dt)], axis=1)
    sw = None if sign is None else np.tile(sign, (1, nx + 1))
    rhs.n_calls += 1
    F = model.eval_rhs(tw, wide.reshape(nx, -1), np.tile(p, (1, nx + 1)), uw, sw)
    F = F.reshape(nx, nx + 1, n)
    F -= f[:, None, :]
    ft = F[:, nx, :] / dt
    # J[i, j, k] = d f_i / d x_j of column k
    return F[:, :nx, :] / dx[None, :, :], ft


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
    """Where ROS34PW2 steps start: trajectories ``cols``; t (n,); x and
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
    """One ROS34PW2 step of length h (n,) from ``start`` (a StepStart),
    with the mass diagonal ``mass`` (None: M = I); ``perturbation`` as in
    :func:`qfit.integrate.rkf45.rk_step`.

    Returns (x1, D1, est, None, None) like rk_step (eta_3/5 is made once
    f at the step end is known, :func:`hermite_mid`); est is NaN where a
    stage is not finite or W is singular (the step is rejected).
    ``coefficients``: RosenbrockTableau.transformed() of the method."""
    cols, t, x, D = start.cols, start.t, start.x, start.D
    gamma, a, c, m, m_hat, alpha, gamma_sum = coefficients
    nx, n = x.shape
    nd = 0 if D is None or not rhs.nd else D.shape[1]
    inv, singular = inverse_iteration_matrix(rhs, cols, t, h, x, start.jac, mass, gamma)
    if nd and perturbation is None:
        perturbation = rhs.perturbation(cols, x, D)
    X = np.empty((nx, nd + 1, n))          # nominal, then the directions
    X[:, 0] = x
    if nd:
        X[:, 1:] = D
    U = _stages(rhs, start, h, X, inv, mass, perturbation, coefficients)
    out = X
    err = np.zeros((nx, n))
    for i in range(m.size):
        out += m[i] * U[i]
        if m[i] != m_hat[i]:
            err += (m[i] - m_hat[i]) * U[i, :, 0]
    if singular is not None or not (math.isfinite(np.add.reduce(out, axis=None))
                                    and math.isfinite(np.add.reduce(err, axis=None))):
        bad = ~np.isfinite(err).all(axis=0) | ~np.isfinite(out).all(axis=(0, 1))
        if singular is not None:
            bad |= singular
        err[:, bad] = np.nan
    return out[:, 0], (out[:, 1:] if nd else None), err, None, None


def _stages(rhs, start, h, X, inv, mass, perturbation, coefficients):
    """The stage increments U (s, nx, nd + 1, n) of the nominal columns and
    the directions from X (nx, nd + 1, n), the states and directions of
    ``start``, with W^-1 ``inv`` (module doc)."""
    gamma, a, c, m, m_hat, alpha, gamma_sum = coefficients
    cols, t, sign, ft = start.cols, start.t, start.sign, start.ft
    stages = m.size
    nx, k, n = X.shape
    nd = k - 1
    U = np.empty((stages, nx, k, n))
    R = np.empty((nx, k, n))
    inv_h = 1.0 / h
    model, p = rhs.model, rhs.select(cols)[0]
    ts = alpha[1:, None] * h
    ts += t
    us = rhs.controls(ts.reshape(-1)).reshape(-1, stages - 1, n)
    for i in range(stages):
        if i == 0:
            R[:, 0] = start.k1
            if nd:
                R[:, 1:] = start.KD1
        else:
            Y = X.copy()
            for j in range(i):
                if a[i, j]:
                    Y += a[i, j] * U[j]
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
        for j in range(i):
            if c[i, j]:
                MU = U[j] if mass is None else mass[:, None, None] * U[j]
                R += (c[i, j] * inv_h) * MU
        U[i] = _solve(inv, R)
    return U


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
