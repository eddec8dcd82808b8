r"""Constrained Gauss–Newton over direct multiple shooting (thesis 3.3, 6.2).

Problem
-------
.. math::

    \min_{s_0..s_m,\,q} \tfrac12\|r(s,q)\|_2^2 \quad\text{s.t.}\quad
    c_k(s,q) = x(t_{k+1}; s_k, q) - s_{k+1} = 0,\qquad
    \ell \le y := (s_0[\text{free}], q) \le u .

All of the solver works in scaled unknowns :math:`\tilde v = v/\text{scale}`.

Descent: the linearized subproblem (3.23)
-----------------------------------------
At the iterate :math:`x^j` the step :math:`\Delta` solves

.. math::

    \min_\Delta \|r + J\Delta\|^2 + \lambda\|\Delta\tilde y\|^2 \quad\text{s.t.}\quad
    c + C\Delta = 0,\quad \ell \le y + \Delta y \le u ,

:math:`J = \partial r/\partial(s,q)`, :math:`C = \partial c/\partial(s,q)`.
:mod:`qfit.fit.condensing` eliminates the interior nodes and the linearized
matching conditions exactly, leaving :math:`\min \|z + R\Delta\tilde y\|^2 +
\lambda\|\Delta\tilde y\|^2` over the box :math:`(\ell-y)/d_y \le \Delta\tilde y
\le (u-y)/d_y` with only :math:`n_y = n_{s_0,\text{free}} + n_q` columns.  That
box-constrained linear least-squares problem is solved *exactly* (up to
rounding) by a primal active-set method (:func:`bounded_least_squares`,
Lawson–Hanson/BVLS: solve on the free variables, walk to the first blocking
bound, release the bound with the most negative multiplier, stop when all
multipliers have the right sign).  Interior nodes then follow from
:math:`\Delta s_{k+1} = c_k + G_k\Delta s_k + P_k\Delta q`, so the full step
satisfies the linearized matching conditions.

Levenberg–Marquardt (3.30): ``levenberg`` :math:`=\lambda>0` adds
:math:`\lambda I` to the condensed Gauss–Newton Hessian in *scaled* variables,
i.e. :math:`(A^\top A + \lambda I)\Delta\tilde y = -A^\top b` when no bound is
active — an ellipsoidal trust region whose axes are the scales (the diagonal
:math:`D` of 3.3.3 is :math:`\text{diag}(1/\text{scale}^2)` in unscaled
variables).  :math:`\lambda` is kept fixed: the fixed point is still a KKT
point, the term only damps steps in poorly determined directions.  It acts on
:math:`y` only: interior nodes are not free directions of the condensed
problem.

Search: line search on an exact L1 merit function
--------------------------------------------------
.. math::

    \varphi_\mu(x) = \tfrac12\|r(x)\|^2 + \mu\,\|D_s^{-1}c(x)\|_1 .

Along the step, :math:`D\varphi_\mu = r^\top J\Delta - \mu\|\tilde c\|_1`
(the linearized constraints give :math:`C\Delta = -c`).  The penalty is
updated by the standard rule (Nocedal & Wright (18.36), with the Gauss–Newton
Hessian :math:`J^\top J`): if
:math:`\mu < \mu_\text{req} = (r^\top J\Delta + \tfrac12\|J\Delta\|^2) /
((1-\rho)\|\tilde c\|_1)` then :math:`\mu \leftarrow 1.5\,\mu_\text{req}`
(:math:`\rho = \tfrac12`), which guarantees
:math:`D\varphi_\mu \le -\rho\mu\|\tilde c\|_1 - \tfrac12\|J\Delta\|^2 \le 0`;
:math:`\mu` never decreases.  Backtracking from :math:`\alpha = 1` accepts the
first :math:`\alpha` with strict decrease and the Armijo condition
:math:`\varphi(x+\alpha\Delta) \le \varphi(x) + 10^{-4}\alpha D\varphi`.
Near the solution of a nonzero-residual problem the predicted decrease falls
below the rounding level of :math:`\varphi`; then the *full* step is still
accepted if :math:`\varphi` did not grow by more than :math:`10^{-12}|\varphi|`
and the step contracts: the KKT measure at the trial point is at most 0.9
times the current one (natural monotonicity, Bock).  Without that test the
iteration either stalls on rounding or, where the Gauss–Newton contraction
rate exceeds 1 (large residuals), drifts on accepted noise.  Watchdog (Nocedal & Wright, Sec. 15.6): the first time in a solve that the
full step fails this test (and its point could be integrated), it is
accepted anyway, on probation: from the new point only the full step is
tried, and it must decrease the merit of the *watched* point (the one before
the relaxed step) by the Armijo amount of that point's step, at the current
penalty weight.  If it does, the iteration goes on from there; if not, the
iteration returns to the watched point and backtracks along its step.  From
a coarse start the first Gauss–Newton steps typically raise the matching
defects a lot and are then cut to a tenth by the merit test, although the
next full step would have gone most of the way; the small peer benchmark
(A → B → C kinetics) takes 6 iterations with the watchdog and 9 without.
On 25 deliberately hard starts (an oscillator fitted from a frequency off
by up to a factor 2, with 1 to 10 shooting intervals) the iteration count is
the same in 11, one more in 10 and 30 more in one (the limit of 60 instead
of 30); it is 2 fewer in one, and 23 and 44 fewer in two where plain
backtracking ran into a poor region or the limit.  One relaxed
step is allowed per solve: with no limit, those starts cost more iterations.  Rejected
:math:`\alpha` shrink by safeguarded quadratic interpolation into
:math:`[0.1\alpha, 0.5\alpha]`; a trial point where ``evaluate``/``linearize``
raises :class:`~qfit.errors.IntegrationError` is a failed trial and shrinks
:math:`\alpha` by 0.3.  Below :math:`\alpha = 10^{-10}` the search fails
(status LINE_SEARCH_FAILED, or INTEGRATION_FAILED if every trial raised).
The full step is tried with ``linearize`` directly when the previous
iteration took the full step (accepted full steps, the common case near the
solution, then cost one callback); after a damped step, when the full step
is likely to be rejected again, it is tried with the cheaper ``evaluate``.
The interpolated step that follows a rejected full step is usually accepted
and is tried with ``linearize``; later trials use ``evaluate`` and
``linearize`` runs once a point is accepted.  (On the small peer benchmark
this takes 11 linearizations and 4 evaluations instead of 14 and 4.)  Bounds hold at
every trial point because the box is convex.

Termination: KKT measure
------------------------
As in MUSCOD-II, whose KKT tolerance the seed's ``-a`` sets, the KKT measure
is the predicted change of the objective along the full Gauss–Newton step
(without the Levenberg term) plus the infeasibility:

.. math::

    \kappa = |r^\top J\Delta| + \|D_s^{-1} c\|_\infty .

The first term is the directional derivative of :math:`\tfrac12\|r\|^2`;
because :math:`\Delta` minimizes :math:`\|r + J\Delta\|^2` over a box that
contains 0, :math:`|r^\top J\Delta| \ge \tfrac12\|J\Delta\|^2`, and
:math:`\|J\Delta\|^2 = \Delta^\top C^{-1}\Delta` measures the step in units
of the a-priori standard deviations of the estimate.  So :math:`\kappa \le
10^{-6}` means the matching conditions hold to 1e-6 (scaled) and the next
step would move the estimate by less than about 1e-3 standard deviations: the
estimate is converged statistically, whatever the size of the residuals.  (A
norm of the step in the user's scales instead stalls on large-residual
problems at the noise level of the integrator, 1e-6..1e-5 at tolerance 1e-8,
without any statistical meaning.)  :math:`\kappa` vanishes exactly at KKT
points: it is zero only if :math:`c = 0` and the linearized objective cannot
decrease in the box.  Converged when :math:`\kappa \le` ``kkt_tol``; the
returned point is the one where that step was computed (the tiny step is not
applied, so the returned linearization belongs to the returned point).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from qfit.errors import IntegrationError
from qfit.fit.condensing import (CondensedProblem, ShootingEvaluation,
                                 ShootingLinearization, condense,
                                 linearized_residual_change)
from qfit.fit.status import FitStatus

__all__ = ["ShootingEvaluation", "ShootingLinearization", "IterationInfo",
           "SolveResult", "bounded_least_squares", "solve"]

_ARMIJO = 1e-4
_PENALTY_RHO = 0.5
_ALPHA_MIN = 1e-10
_ROUNDING_SLACK = 1e-12
_CONTRACTION = 0.9
#: the watchdog of the line search (module doc); off: plain backtracking
_WATCHDOG = True
#: relaxed full steps per solve: one gets the fast start, more cost
#: iterations on hard problems (stress tests in the module doc)
_MAX_RELAXED = 1


def _next_alpha(excess, derivative, alpha):
    """Safeguarded minimizer of the quadratic through φ(0), φ'(0) and φ(α)
    (``excess`` = φ(α) − φ(0) − α φ'(0)), kept in [0.1 α, 0.5 α]."""
    if np.isfinite(excess) and excess > 0.0 and derivative < 0.0:
        alpha_quad = -derivative * alpha * alpha / (2.0 * excess)
    else:
        alpha_quad = 0.1 * alpha
    return float(np.clip(alpha_quad, 0.1 * alpha, 0.5 * alpha))


@dataclass(eq=False, repr=False)
class _Watch:
    """The point before a relaxed full step (watchdog, module doc) and what
    the merit test against it needs at any later penalty weight."""

    s: np.ndarray
    q: np.ndarray
    lin: object
    sub: object
    objective: float
    c1: float
    slope: float
    full_objective: float
    full_c1: float

    def merit(self, mu: float) -> float:
        return self.objective + mu * self.c1

    def derivative(self, mu: float) -> float:
        return min(self.slope - mu * self.c1, 0.0)


@dataclass
class IterationInfo:
    """What ``on_iteration`` receives at every iterate (0 = initial point).

    ``step_norm`` is the scaled max-norm of the step computed at this iterate,
    ``step_length`` the line-search factor α of the step that led here
    (0 at iteration 0), ``kkt`` the KKT measure, ``n_active`` the number of
    bounds active in this iterate's subproblem.
    """

    iteration: int
    objective: float
    infeasibility: float
    step_norm: float
    step_length: float
    n_active: int
    kkt: float
    merit_weight: float
    failed_trials: int


@dataclass(eq=False)
class SolveResult:
    """Outcome of :func:`solve`.

    ``active_bounds`` is a mask over y = (s_0[s0_free], q); ``active_side`` is
    -1 (at lower), +1 (at upper) or 0.  ``linearization`` and ``condensed``
    belong to the returned point; ``kkt_history[j]`` is the KKT measure at
    iterate j (after a watchdog return that includes the abandoned iterate).
    """

    s: np.ndarray
    q: np.ndarray
    status: FitStatus
    converged: bool
    iterations: int
    objective: float
    infeasibility: float
    linearization: ShootingLinearization
    condensed: CondensedProblem
    active_bounds: np.ndarray
    active_side: np.ndarray
    kkt_history: np.ndarray
    integration_failures: int = 0
    s0_free: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    relaxed_steps: int = 0          # full steps accepted on probation (watchdog)
    watchdog_returns: int = 0       # of those, undone by returning to the watched point

    @property
    def y(self) -> np.ndarray:
        """The bounded unknowns (s_0[s0_free], q)."""
        return np.concatenate([self.s[0, self.s0_free], self.q])


def bounded_least_squares(R: np.ndarray, z: np.ndarray, lo: np.ndarray,
                          hi: np.ndarray, levenberg: float = 0.0,
                          rcond: float = 1e-12, max_iter: int | None = None):
    r"""min ‖z + R x‖² + λ‖x‖² subject to lo ≤ x ≤ hi (primal active set).

    Returns ``(x, side)`` with ``side[i]`` = -1/+1 when x_i is held at its
    lower/upper bound by a multiplier of the right sign, else 0.  Free
    subproblems use a minimum-norm least-squares solve, so rank-deficient R
    gives the step of least norm instead of failing.  Requires lo ≤ hi.
    """
    R = np.asarray(R, dtype=float)
    z = np.asarray(z, dtype=float)
    n = R.shape[1]
    if n == 0:  # nothing free to estimate
        return np.zeros(0), np.zeros(0, dtype=int)
    if levenberg > 0.0:
        M = np.vstack([R, np.sqrt(levenberg) * np.eye(n)])
        v = np.concatenate([z, np.zeros(n)])
    else:
        M, v = R, z
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    x = np.clip(np.zeros(n), lo, hi)
    side = np.zeros(n, dtype=int)
    side[x == lo] = -1
    side[(x == hi) & (side == 0)] = 1
    fixed = lo == hi  # never released: they cannot move
    norm_m = np.linalg.norm(M)
    feas_tol = 1e-13 * (1.0 + np.abs(np.where(np.isfinite(lo), lo, 0.0))
                        + np.abs(np.where(np.isfinite(hi), hi, 0.0)))
    max_iter = 5 * n + 20 if max_iter is None else max_iter

    for _ in range(max_iter):
        free = side == 0
        candidate = x.copy()
        if free.any():
            rhs = -(v + M[:, ~free] @ x[~free])
            candidate[free] = np.linalg.lstsq(M[:, free], rhs, rcond=rcond)[0]
        below = free & (candidate < lo - feas_tol)
        above = free & (candidate > hi + feas_tol)
        if not (below.any() or above.any()):
            x = np.clip(candidate, lo, hi)
            grad = M.T @ (M @ x + v)
            # KKT: at lower the gradient must be >= 0, at upper <= 0.
            wrong_sign = np.where(side == -1, -grad, np.where(side == 1, grad, 0.0))
            wrong_sign[fixed] = 0.0
            tol = 1e-12 * norm_m * (norm_m * np.linalg.norm(x) + np.linalg.norm(v)) + 1e-300
            j = int(np.argmax(wrong_sign))
            if wrong_sign[j] <= tol:
                return x, side
            side[j] = 0
            continue
        # Walk from x towards the candidate up to the first blocking bound.
        d = candidate - x
        ratio = np.full(n, np.inf)
        ratio[below] = (lo[below] - x[below]) / d[below]
        ratio[above] = (hi[above] - x[above]) / d[above]
        alpha = float(np.clip(ratio.min(), 0.0, 1.0))
        x = np.where(free, x + alpha * d, x)
        blocking = (below | above) & (ratio <= alpha + 1e-14)
        side[blocking & below] = -1
        side[blocking & above] = 1
        x[side == -1] = lo[side == -1]
        x[side == 1] = hi[side == 1]
    return np.clip(x, lo, hi), side


@dataclass(eq=False, repr=False)
class _Subproblem:
    condensed: CondensedProblem
    dy: np.ndarray          # scaled step of y (with the Levenberg term)
    side: np.ndarray        # active bounds of that step
    kkt: float              # KKT measure: |r'J dx_GN| + scaled max defect
    step_norm: float        # full scaled step actually taken (max-norm)


def _full_step_norm(cond: CondensedProblem, dy_scaled: np.ndarray) -> float:
    ds_scaled = cond.node_offset + cond.node_sensitivity @ dy_scaled
    return float(max(np.max(np.abs(ds_scaled), initial=0.0),
                     np.max(np.abs(dy_scaled), initial=0.0)))


def _kkt_measure(lin: ShootingLinearization, cond: CondensedProblem,
                 dy_scaled: np.ndarray, scale_s: np.ndarray) -> float:
    """|r'J dx| of the full GN step plus the scaled max-norm of the defects."""
    ds, dq = cond.expand(dy_scaled)
    slope = float(lin.residual_vector() @ linearized_residual_change(lin, ds, dq))
    d = np.asarray(lin.defect, dtype=float)
    infeasibility = float(np.max(np.abs(d / scale_s[None, :]))) if d.size else 0.0
    return abs(slope) + infeasibility


def _scaled_l1(defect: np.ndarray, scale_s: np.ndarray) -> float:
    d = np.asarray(defect, dtype=float)
    return float(np.sum(np.abs(d / scale_s[None, :]))) if d.size else 0.0


def solve(evaluate: Callable[[np.ndarray, np.ndarray], ShootingEvaluation],
          linearize: Callable[[np.ndarray, np.ndarray], ShootingLinearization],
          s_init: np.ndarray, q_init: np.ndarray, s0_free: np.ndarray,
          lower: np.ndarray, upper: np.ndarray,
          scale_s: np.ndarray, scale_q: np.ndarray,
          kkt_tol: float = 1e-6, max_iter: int = 100, levenberg: float = 0.0,
          on_iteration: Callable[[IterationInfo], None] | None = None
          ) -> SolveResult:
    """Constrained Gauss–Newton with L1-merit line search (see module doc).

    ``s_init`` (m+1, nx) node states, ``q_init`` (nq,), ``s0_free`` (nx,) mask
    of the unknown initial-state components, ``lower``/``upper`` bounds of
    y = (s_0[s0_free], q) (±inf allowed; a start outside is projected onto
    the box), ``scale_s`` (nx,) and ``scale_q`` (nq,) positive scales.  An
    IntegrationError at the initial point propagates; at trial points it
    shortens the step.
    """
    s = np.array(s_init, dtype=float, copy=True)
    q = np.array(q_init, dtype=float, copy=True).ravel()
    s0_free = np.asarray(s0_free, dtype=bool)
    scale_s = np.asarray(scale_s, dtype=float)
    scale_q = np.asarray(scale_q, dtype=float)
    free_index = np.flatnonzero(s0_free)
    n0 = free_index.size
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if s.ndim != 2 or s.shape[1] != scale_s.size or s0_free.size != scale_s.size:
        raise ValueError(f"s_init {s.shape}, s0_free {s0_free.shape} and scale_s "
                         f"{scale_s.shape} disagree on the number of states")
    if q.size != scale_q.size:
        raise ValueError(f"{q.size} global unknowns but {scale_q.size} scales")
    if lower.shape != (n0 + q.size,) or upper.shape != (n0 + q.size,):
        raise ValueError(f"bounds must have {n0 + q.size} entries "
                         "(free initial states, then global unknowns)")
    if np.any(lower > upper):
        raise ValueError("lower bound above upper bound")
    if np.any(scale_s <= 0) or np.any(scale_q <= 0):
        raise ValueError("scales must be positive")
    scale_y = np.concatenate([scale_s[free_index], scale_q])

    y = np.clip(np.concatenate([s[0, free_index], q]), lower, upper)
    s[0, free_index], q = y[:n0], y[n0:].copy()

    def point(alpha, ds, dy_scaled, side):
        y_new = np.clip(y + alpha * dy_scaled * scale_y, lower, upper)
        if alpha == 1.0:  # land exactly on the bounds the subproblem activated
            y_new[side == -1] = lower[side == -1]
            y_new[side == 1] = upper[side == 1]
        s_new = s + alpha * ds
        s_new[0] = s[0]
        s_new[0, free_index] = y_new[:n0]
        return s_new, y_new[n0:].copy()

    def subproblem(lin_here, y_here):
        cond_here = condense(lin_here, s0_free, scale_s, scale_q)
        lo = (lower - y_here) / scale_y
        hi = (upper - y_here) / scale_y
        dy_here, side_here = bounded_least_squares(cond_here.R, cond_here.z,
                                                   lo, hi, levenberg)
        if levenberg > 0.0:
            dy_gn = bounded_least_squares(cond_here.R, cond_here.z, lo, hi, 0.0)[0]
        else:
            dy_gn = dy_here
        return _Subproblem(cond_here, dy_here, side_here,
                           _kkt_measure(lin_here, cond_here, dy_gn, scale_s),
                           _full_step_norm(cond_here, dy_here))

    lin = linearize(s, q)
    sub = subproblem(lin, y)
    mu = 0.0
    alpha_prev = 0.0
    failures_prev = 0
    integration_failures = 0
    kkt_history: list[float] = []
    status = FitStatus.MAX_ITER
    iteration = 0
    watch = None      # _Watch: the point before a relaxed full step, while on probation
    relaxed_steps = watchdog_returns = 0

    def direction(lin_here, sub_here):
        """The step of a subproblem, its slope and infeasibility; raises the
        penalty weight as needed (module doc)."""
        nonlocal mu
        ds_here, dq_here = sub_here.condensed.expand(sub_here.dy)
        jd = linearized_residual_change(lin_here, ds_here, dq_here)
        slope_here = float(lin_here.residual_vector() @ jd)
        c1_here = _scaled_l1(lin_here.defect, scale_s)
        if c1_here > 0.0:
            mu_required = (slope_here + 0.5 * float(jd @ jd)) / ((1.0 - _PENALTY_RHO) * c1_here)
            if mu < mu_required:
                mu = 1.5 * mu_required
        return ds_here, slope_here, c1_here

    def search(ds, dy, side, merit0, derivative, kkt, alpha, relax=False, probation=None):
        """Backtracking from ``alpha`` along (ds, dy) from the current point.
        Returns (accepted, alpha, failures, trials, full_trial): accepted is
        (s, q, linearization, next subproblem or None, relaxed) or None;
        full_trial is (objective, scaled infeasibility) of a finite α = 1 trial.
        ``relax``: a full step that fails the test is accepted on probation;
        ``probation``: the α = 1 trial must also decrease the merit enough
        against the watched point (only it is tried)."""
        failures = trials = 0
        full_trial = None
        while alpha >= _ALPHA_MIN:
            trials += 1
            s_try, q_try = point(alpha, ds, dy, side)
            try:
                # linearize at once where acceptance is likely: the full step
                # after a full step, and the interpolated step after a
                # rejected full one (accepted at once on the peer problems)
                optimistic = (alpha == 1.0 and alpha_prev in (0.0, 1.0)) or trials == 2
                trial = (linearize if optimistic else evaluate)(s_try, q_try)
                c1_try = _scaled_l1(trial.defect, scale_s)
                merit = trial.objective() + mu * c1_try
                finite = bool(np.isfinite(merit))
                if finite and alpha == 1.0:
                    full_trial = (trial.objective(), c1_try)
                # Strict decrease too: steps whose gain is lost in rounding
                # would otherwise be accepted forever without progress.
                ok = finite and merit < merit0 and (
                    merit <= merit0 + _ARMIJO * alpha * derivative)
                # on probation every acceptance also needs the watched point's decrease
                beats_watch = probation is None or (
                    finite and merit <= probation.merit(mu) + _ARMIJO * probation.derivative(mu))
                next_sub = None
                if finite and not ok and alpha == 1.0 and (
                        merit <= merit0 + _ROUNDING_SLACK * abs(merit0)):
                    # The decrease is lost in rounding: accept the full step
                    # only if it contracts (natural monotonicity).
                    if not isinstance(trial, ShootingLinearization):
                        trial = linearize(s_try, q_try)
                    next_sub = subproblem(trial, np.concatenate(
                        [s_try[0, free_index], q_try]))
                    ok = next_sub.kkt <= _CONTRACTION * kkt
                ok = ok and beats_watch
                relaxed = not ok and relax and finite and alpha == 1.0
                if (ok or relaxed) and not isinstance(trial, ShootingLinearization):
                    trial = linearize(s_try, q_try)
            except IntegrationError:
                failures += 1
                alpha *= 0.3
                continue
            if ok or relaxed:
                return (s_try, q_try, trial, next_sub, relaxed), alpha, failures, trials, full_trial
            if probation is not None:
                return None, alpha, failures, trials, full_trial
            alpha = _next_alpha(merit - merit0 - derivative * alpha if finite else np.inf,
                                derivative, alpha)
        return None, alpha, failures, trials, full_trial

    while True:
        cond, dy, side, kkt = sub.condensed, sub.dy, sub.side, sub.kkt
        kkt_history.append(kkt)
        objective = lin.objective()
        if on_iteration is not None:
            on_iteration(IterationInfo(
                iteration=iteration, objective=objective,
                infeasibility=lin.infeasibility(), step_norm=sub.step_norm,
                step_length=alpha_prev, n_active=int(np.count_nonzero(side)),
                kkt=kkt, merit_weight=mu, failed_trials=failures_prev))
        if kkt <= kkt_tol:
            status = FitStatus.CONVERGED
            break
        if iteration >= max_iter:
            status = FitStatus.MAX_ITER
            break

        ds, slope, c1 = direction(lin, sub)
        derivative = min(slope - mu * c1, 0.0)
        merit0 = objective + mu * c1
        probation, watch = watch, None
        accepted, alpha, failures, trials, full_trial = search(
            ds, dy, side, merit0, derivative, kkt, 1.0,
            # not in the last iteration: the relaxed point would be returned untested
            relax=(_WATCHDOG and probation is None and relaxed_steps < _MAX_RELAXED
                   and iteration + 1 < max_iter),
            probation=probation)
        if accepted is None and probation is not None:
            # the relaxed step did not pay off: back to the watched point and
            # the line search from there, after its known full step
            watchdog_returns += 1
            s, q, lin, sub = probation.s, probation.q, probation.lin, probation.sub
            y = np.concatenate([s[0, free_index], q])
            cond, dy, side, kkt = sub.condensed, sub.dy, sub.side, sub.kkt
            ds, slope, c1 = direction(lin, sub)
            derivative = min(slope - mu * c1, 0.0)
            merit0 = lin.objective() + mu * c1
            full_merit = probation.full_objective + mu * probation.full_c1
            alpha = _next_alpha(full_merit - merit0 - derivative, derivative, 1.0)
            failures_before, trials_before = failures, trials
            accepted, alpha, failures, trials, _ = search(ds, dy, side, merit0, derivative,
                                                         kkt, alpha)
            failures += failures_before
            trials += trials_before
        integration_failures += failures
        if accepted is None:
            status = (FitStatus.INTEGRATION_FAILED if failures == trials
                      else FitStatus.LINE_SEARCH_FAILED)
            break
        s_new, q_new, lin_new, next_sub, relaxed = accepted
        if relaxed:
            relaxed_steps += 1
            watch = _Watch(s, q, lin, sub, objective=lin.objective(), c1=c1, slope=slope,
                           full_objective=full_trial[0], full_c1=full_trial[1])
        s, q, lin = s_new, q_new, lin_new
        y = np.concatenate([s[0, free_index], q])
        sub = next_sub if next_sub is not None else subproblem(lin, y)
        alpha_prev = alpha
        failures_prev = failures
        iteration += 1

    return SolveResult(
        s=s, q=q, status=status, converged=status.converged,
        iterations=iteration, objective=lin.objective(),
        infeasibility=lin.infeasibility(), linearization=lin, condensed=cond,
        active_bounds=side != 0, active_side=side,
        kkt_history=np.asarray(kkt_history),
        integration_failures=integration_failures, s0_free=s0_free.copy(),
        relaxed_steps=relaxed_steps, watchdog_returns=watchdog_returns)
