"""Constrained Gauss–Newton over multiple shooting, on toy problems with
exact flows (linear ODEs x' = A(p) x solved by the matrix exponential)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import lsq_linear

from qfit.errors import IntegrationError
from qfit.fit.condensing import (ShootingEvaluation, ShootingLinearization,
                                 condense)
from qfit.fit.descent import GaussNewtonDescent, bounded_least_squares
from qfit.fit.gauss_newton import Box, SolveOptions, solve


def solve_in_box(evaluate, linearize, s_init, q_init, s0_free, lower, upper, scale_s, scale_q,
                 on_iteration=None, **options):
    """solve() with the box spelt out, as these tests state their problems."""
    return solve(evaluate, linearize, s_init, q_init,
                 Box(s0_free, lower, upper, scale_s, scale_q), SolveOptions(**options),
                 on_iteration=on_iteration)
from qfit.fit.stats import statistics_of
from qfit.fit.status import FitStatus
from qfit.fit.termination import Termination


class LinearOdeProblem:
    """x' = A(p) x, outputs C x (+ offsets), data at times inside intervals.

    q = (p, offsets).  Residuals (model - data)/sigma; a measurement at t
    belongs to the interval [t_k, t_{k+1}) containing it (the last interval
    is closed).  Sensitivities w.r.t. p from one exponential of the
    variational system d/dt (x, ∂x/∂p_j) = [[A, 0], [∂A/∂p_j, A]] (x, ∂x/∂p_j).
    """

    def __init__(self, A_of, dA_of, C, node_times, times, data, sigma,
                 n_offsets=0):
        self.A_of, self.dA_of = A_of, dA_of
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        self.nodes = np.asarray(node_times, dtype=float)
        self.times = np.asarray(times, dtype=float)
        self.data = np.asarray(data, dtype=float).reshape(self.times.size, -1)
        self.sigma = sigma
        self.n_offsets = n_offsets
        m = self.nodes.size - 1
        k = np.searchsorted(self.nodes, self.times, side="right") - 1
        self.interval = np.clip(k, 0, m - 1)
        self.calls = 0

    @staticmethod
    def _flow_and_derivatives(A, dA, tau):
        """expm(A τ) and its derivatives along each ∂A/∂p_j."""
        nx, n_par = A.shape[0], len(dA)
        big = np.zeros((nx * (1 + n_par),) * 2)
        for j in range(n_par + 1):
            big[j * nx:(j + 1) * nx, j * nx:(j + 1) * nx] = A
        for j, E in enumerate(dA):
            big[(j + 1) * nx:(j + 2) * nx, :nx] = E
        flow = expm(big * tau)
        return flow[:nx, :nx], [flow[(j + 1) * nx:(j + 2) * nx, :nx]
                                 for j in range(n_par)]

    def _compute(self, s, q, with_derivatives):
        self.calls += 1
        n_par = q.size - self.n_offsets
        p, offsets = q[:n_par], q[n_par:]
        A, dA = self.A_of(p), self.dA_of(p)
        m, nx, no = self.nodes.size - 1, A.shape[0], self.C.shape[0]
        residuals, dr_ds, dr_dq = [], [], []
        for k in range(m):
            rows, ds_rows, dq_rows = [], [], []
            for i in np.flatnonzero(self.interval == k):
                tau = self.times[i] - self.nodes[k]
                if with_derivatives:
                    flow, dflow = self._flow_and_derivatives(A, dA, tau)
                else:
                    flow = expm(A * tau)
                out = self.C @ flow @ s[k] + (offsets if self.n_offsets else 0.0)
                rows.append((out - self.data[i]) / self.sigma)
                if with_derivatives:
                    ds_rows.append(self.C @ flow / self.sigma)
                    cols = [self.C @ D @ s[k] / self.sigma for D in dflow]
                    dq = np.column_stack(cols) if cols else np.zeros((no, 0))
                    if self.n_offsets:
                        dq = np.hstack([dq, np.eye(no) / self.sigma])
                    dq_rows.append(dq)
            residuals.append(np.concatenate(rows) if rows else np.zeros(0))
            if with_derivatives:
                dr_ds.append(np.vstack(ds_rows) if ds_rows else np.zeros((0, nx)))
                dr_dq.append(np.vstack(dq_rows) if dq_rows else np.zeros((0, q.size)))
        steps = np.diff(self.nodes)
        G = np.array([expm(A * h) for h in steps])
        defect = np.array([G[k] @ s[k] - s[k + 1] for k in range(m)])
        if not with_derivatives:
            return ShootingEvaluation(residuals, np.zeros(0), defect)
        P = np.zeros((m, nx, q.size))
        for k, h in enumerate(steps):
            for j, D in enumerate(self._flow_and_derivatives(A, dA, h)[1]):
                P[k, :, j] = D @ s[k]
        return ShootingLinearization(residuals, np.zeros(0), defect, dr_ds, dr_dq,
                                     G, P, np.zeros((0, nx)), np.zeros((0, q.size)))

    def evaluate(self, s, q):
        return self._compute(s, q, False)

    def linearize(self, s, q):
        return self._compute(s, q, True)


def decay_problem(n_nodes=4, k_true=1.3, x0_true=2.0, sigma=0.1):
    times = np.linspace(0.0, 3.0, 30)
    data = x0_true * np.exp(-k_true * times)
    return LinearOdeProblem(lambda p: np.array([[-p[0]]]),
                            lambda p: [np.array([[-1.0]])],
                            [[1.0]], np.linspace(0.0, 3.0, n_nodes + 1),
                            times, data, sigma)


def oscillator_problem(n_intervals, omega=2.0, offset=0.3):
    """Lightly damped oscillator, position measured with an unknown offset."""
    def A_of(p):
        return np.array([[0.0, 1.0], [-p[0] ** 2, -0.1]])

    def dA_of(p):
        return [np.array([[0.0, 0.0], [-2.0 * p[0], 0.0]])]

    times = np.linspace(0.0, 10.0, 101)
    x0 = np.array([1.0, 0.0])
    data = np.array([expm(A_of([omega]) * t) @ x0 for t in times])[:, 0] + offset
    nodes = np.linspace(0.0, 10.0, n_intervals + 1)
    problem = LinearOdeProblem(A_of, dA_of, [[1.0, 0.0]], nodes, times, data,
                               0.1, n_offsets=1)
    # Node initialisation from the data, as a user would: positions
    # interpolated, velocities by finite differences.
    position = np.interp(nodes, times, data) - np.median(data)
    s_init = np.column_stack([position, np.gradient(position, nodes)])
    return problem, s_init


def decay_start(problem, x0=1.5):
    """Node states from the (exact) data: the usual multiple-shooting start."""
    s = np.interp(problem.nodes, problem.times, problem.data[:, 0])[:, None].copy()
    s[0, 0] = x0
    return s


def run_decay(problem, s_init, k_start, **options):
    kw = dict(lower=np.array([-np.inf, 0.0]), upper=np.array([np.inf, 10.0]),
              scale_s=np.ones(1), scale_q=np.ones(1), kkt_tol=1e-10)
    kw.update(options)
    return solve_in_box(problem.evaluate, problem.linearize, s_init,
                 np.array([k_start]), np.array([True]), **kw)


# --------------------------------------------------------------------------
# Convergence on exact data

def test_recovers_decay_parameters_from_exact_data():
    problem = decay_problem()
    result = run_decay(problem, decay_start(problem), k_start=0.5)
    assert result.status is FitStatus.CONVERGED and result.converged
    assert abs(result.q[0] - 1.3) < 1e-8
    assert abs(result.s[0, 0] - 2.0) < 1e-8
    assert result.infeasibility < 1e-10
    assert np.max(np.abs(result.linearization.defect)) < 1e-10
    assert len(result.kkt_history) == result.iterations + 1
    # The interior nodes lie on the true trajectory.
    np.testing.assert_allclose(result.s[:, 0], 2.0 * np.exp(-1.3 * problem.nodes),
                               atol=1e-9)


def test_noisy_data_converges_below_the_rounding_level_of_the_objective():
    problem = decay_problem()
    rng = np.random.default_rng(0)
    problem.data = problem.data + 0.1 * rng.normal(size=problem.data.shape)
    seen = []
    result = run_decay(problem, decay_start(problem), k_start=0.5,
                       kkt_tol=1e-14, on_iteration=seen.append)
    # Late steps change ½‖r‖² by less than its rounding error; they are
    # accepted because they contract (linear Gauss-Newton convergence).
    assert result.converged
    assert all(info.step_length == 1.0 for info in seen[-3:])
    assert result.objective > 1.0


def test_scaling_does_not_change_the_solution():
    problem = decay_problem()
    result = run_decay(problem, decay_start(problem), k_start=0.5,
                       scale_s=np.array([100.0]), scale_q=np.array([0.01]),
                       kkt_tol=1e-12)
    assert result.converged
    assert abs(result.q[0] - 1.3) < 1e-8
    assert abs(result.s[0, 0] - 2.0) < 1e-8


def test_multiple_shooting_converges_where_single_shooting_does_not():
    single, s_single = oscillator_problem(1)
    s_single[1] = expm(single.A_of([1.0]) * 10.0) @ s_single[0]
    one = solve_in_box(single.evaluate, single.linearize, s_single, np.array([1.0, 0.0]),
                np.array([True, True]), np.array([-10, -10, 0.1, -5]),
                np.array([10, 10, 10, 5]), np.ones(2), np.ones(2),
                kkt_tol=1e-10, max_iter=50)
    # Single shooting from the wrong frequency ends in a local minimum, where
    # the large residual makes full Gauss-Newton steps expand: the solver
    # must stop there rather than drift on steps accepted within rounding.
    assert abs(one.q[0] - 2.0) > 0.1
    assert one.status in (FitStatus.CONVERGED, FitStatus.LINE_SEARCH_FAILED)

    multi, s_multi = oscillator_problem(20)
    many = solve_in_box(multi.evaluate, multi.linearize, s_multi, np.array([1.0, 0.0]),
                 np.array([True, True]), np.array([-10, -10, 0.1, -5]),
                 np.array([10, 10, 10, 5]), np.ones(2), np.ones(2),
                 kkt_tol=1e-10, max_iter=50)
    assert many.converged
    np.testing.assert_allclose(many.q, [2.0, 0.3], atol=1e-8)
    np.testing.assert_allclose(many.s[0], [1.0, 0.0], atol=1e-8)
    assert many.infeasibility < 1e-10


def test_fixed_initial_state_component_keeps_its_value():
    problem, s_init = oscillator_problem(10)
    s_init[0] = [0.8, 0.0]  # velocity known (fixed) and exact, position free
    result = solve_in_box(problem.evaluate, problem.linearize, s_init,
                   np.array([1.7, 0.0]), np.array([True, False]),
                   np.array([-10, 0.1, -5]), np.array([10, 10, 5]),
                   np.ones(2), np.ones(2), kkt_tol=1e-10)
    assert result.converged
    assert result.s[0, 1] == 0.0
    np.testing.assert_allclose([result.s[0, 0], *result.q], [1.0, 2.0, 0.3], atol=1e-8)
    assert result.y.size == 3


def test_iteration_callback_sees_every_iterate():
    problem = decay_problem()
    seen = []
    result = run_decay(problem, decay_start(problem), k_start=0.5,
                       on_iteration=seen.append)
    assert [info.iteration for info in seen] == list(range(result.iterations + 1))
    assert seen[0].step_length == 0.0
    assert all(0.0 < info.step_length <= 1.0 for info in seen[1:])
    assert seen[-1].objective == pytest.approx(result.objective)
    # exact data: converged because the step is below rounding, not statistically
    assert seen[-1].step_norm < 1e-12 < seen[0].step_norm
    assert all(info.n_active == 0 for info in seen)
    assert seen[0].infeasibility > 0.0  # start data nodes are off the start k's flow


def test_max_iter_status():
    problem = decay_problem()
    result = run_decay(problem, decay_start(problem), k_start=0.2, max_iter=1)
    assert result.status is FitStatus.MAX_ITER
    assert not result.converged and result.iterations == 1
    assert "iteration limit" in result.status.message


# --------------------------------------------------------------------------
# Bounds

def test_parameter_pinned_at_bound_is_reported_at_bound():
    problem = decay_problem()
    result = run_decay(problem, decay_start(problem), k_start=0.5,
                       upper=np.array([np.inf, 1.0]))
    assert result.converged
    assert result.q[0] == 1.0
    np.testing.assert_array_equal(result.active_bounds, [False, True])
    np.testing.assert_array_equal(result.active_side, [0, 1])
    stats = statistics_of(result, ["x0", "k"])
    np.testing.assert_array_equal(stats.at_bound, [False, True])
    assert stats.std_dev[1] == 0.0
    assert np.all(stats.covariance[1] == 0.0) and np.all(stats.covariance[:, 1] == 0.0)
    assert np.isfinite(stats.std_dev[0]) and stats.std_dev[0] > 0.0
    assert not np.any(np.isnan(stats.covariance))
    assert not np.any(np.isnan(stats.correlation))


def test_start_outside_bounds_is_projected():
    problem = decay_problem()
    result = run_decay(problem, decay_start(problem), k_start=20.0)
    assert result.converged
    assert abs(result.q[0] - 1.3) < 1e-8


def test_bounded_least_squares_matches_scipy_bvls():
    rng = np.random.default_rng(7)
    for trial in range(20):
        n = 6
        A = rng.normal(size=(15, n))
        b = rng.normal(size=15)
        lo = -rng.uniform(0.0, 0.3, n)
        hi = rng.uniform(0.0, 0.3, n)
        lo[trial % n] = -np.inf
        x, side = bounded_least_squares(A, b, lo, hi)
        ref = lsq_linear(A, -b, bounds=(lo, hi), method="bvls", tol=1e-14)
        np.testing.assert_allclose(x, ref.x, atol=1e-10)
        assert np.all(x[side == -1] == lo[side == -1])
        assert np.all(x[side == 1] == hi[side == 1])
        # KKT: free components have zero gradient, bound ones the right sign.
        grad = A.T @ (A @ x + b)
        assert np.all(np.abs(grad[side == 0]) < 1e-10)
        assert np.all(grad[side == -1] >= -1e-10) and np.all(grad[side == 1] <= 1e-10)


# --------------------------------------------------------------------------
# Condensing against a dense solve of the full subproblem (3.23)

def random_linearization(rng, m=4, nx=3, nq=2, n_res=5, n_prior=2):
    return ShootingLinearization(
        residuals=[rng.normal(size=n_res) for _ in range(m)],
        prior=rng.normal(size=n_prior),
        defect=rng.normal(size=(m, nx)),
        dr_ds=[rng.normal(size=(n_res, nx)) for _ in range(m)],
        dr_dq=[rng.normal(size=(n_res, nq)) for _ in range(m)],
        G=rng.normal(size=(m, nx, nx)) * 0.7,
        P=rng.normal(size=(m, nx, nq)),
        prior_ds0=rng.normal(size=(n_prior, nx)),
        prior_dq=rng.normal(size=(n_prior, nq)))


def dense_subproblem(lin, s0_free):
    """J, r, C, c of (3.23) over the full unknown vector
    X = (s_0[free], s_1, ..., s_m, q)."""
    m, nx = lin.defect.shape
    nq = lin.P.shape[2]
    free = np.flatnonzero(s0_free)
    n0 = free.size
    nX = n0 + m * nx + nq

    def node_cols(k):
        return np.arange(n0 + (k - 1) * nx, n0 + k * nx)

    q_cols = np.arange(nX - nq, nX)

    def scatter_node(block, k):
        out = np.zeros((block.shape[0], nX))
        if k == 0:
            out[:, :n0] = block[:, free]
        else:
            out[:, node_cols(k)] = block
        return out

    J_rows, r = [], []
    for k in range(m):
        rows = scatter_node(lin.dr_ds[k], k)
        rows[:, q_cols] += lin.dr_dq[k]
        J_rows.append(rows)
        r.append(lin.residuals[k])
    prior = scatter_node(lin.prior_ds0, 0)
    prior[:, q_cols] += lin.prior_dq
    J_rows.append(prior)
    r.append(lin.prior)
    C_rows = []
    for k in range(m):
        rows = scatter_node(lin.G[k], k)
        rows[:, q_cols] += lin.P[k]
        rows[:, node_cols(k + 1)] -= np.eye(nx)
        C_rows.append(rows)
    return (np.vstack(J_rows), np.concatenate(r), np.vstack(C_rows),
            lin.defect.ravel(), free, q_cols)


def full_step(lin, s0_free, X):
    m, nx = lin.defect.shape
    n0 = int(np.count_nonzero(s0_free))
    ds = np.zeros((m + 1, nx))
    ds[0, s0_free] = X[:n0]
    ds[1:] = X[n0:n0 + m * nx].reshape(m, nx)
    return ds, X[n0 + m * nx:]


def dense_kkt_step(lin, s0_free, y_weight=None, fixed=None):
    """Solve min ½‖r+JΔ‖² (+ ½ΔᵀWΔ on y entries) s.t. CΔ = -c and
    Δ_i = value for i in ``fixed``, through the full KKT system."""
    J, r, C, c, free, q_cols = dense_subproblem(lin, s0_free)
    nX = J.shape[1]
    H = J.T @ J
    g = J.T @ r
    y_cols = np.concatenate([np.arange(free.size), q_cols])
    if y_weight is not None:
        H[y_cols, y_cols] += y_weight
    E_rows, e = [C], [-c]
    if fixed:
        for index, value in fixed.items():
            row = np.zeros((1, nX))
            row[0, y_cols[index]] = 1.0
            E_rows.append(row)
            e.append([value])
    E, e = np.vstack(E_rows), np.concatenate(e)
    K = np.block([[H, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    sol = np.linalg.solve(K, np.concatenate([-g, e]))
    return sol[:nX], sol[nX:], y_cols


def test_condensed_step_equals_dense_kkt_solution():
    rng = np.random.default_rng(3)
    lin = random_linearization(rng)
    s0_free = np.array([True, False, True])
    scale_s = np.array([0.5, 2.0, 3.0])
    scale_q = np.array([0.1, 4.0])
    cond = condense(lin, s0_free, scale_s, scale_q, fold_rows=3)
    dy, side = bounded_least_squares(cond.R, cond.z, np.full(4, -np.inf),
                                     np.full(4, np.inf))
    ds, dq = cond.expand(dy)
    X, _, _ = dense_kkt_step(lin, s0_free)
    ds_ref, dq_ref = full_step(lin, s0_free, X)
    np.testing.assert_allclose(ds, ds_ref, atol=1e-10)
    np.testing.assert_allclose(dq, dq_ref, atol=1e-10)
    assert cond.n_residuals == 4 * 5 + 2
    # The expanded step satisfies the linearized matching conditions.
    for k in range(4):
        np.testing.assert_allclose(
            lin.defect[k] + lin.G[k] @ ds[k] + lin.P[k] @ dq - ds[k + 1], 0.0,
            atol=1e-10)
    # ‖z + RΔ‖² + ρ² reproduces the linearized objective.
    J, r, *_ = dense_subproblem(lin, s0_free)
    predicted = np.sum((cond.z + cond.R @ dy) ** 2) + cond.rho2
    assert predicted == pytest.approx(np.sum((r + J @ X) ** 2), rel=1e-10)


def test_bounded_condensed_step_is_kkt_point_of_full_subproblem():
    rng = np.random.default_rng(11)
    lin = random_linearization(rng)
    s0_free = np.array([True, True, False])
    scale_s = np.ones(3)
    scale_q = np.ones(2)
    cond = condense(lin, s0_free, scale_s, scale_q)
    lo = np.full(4, -0.05)
    hi = np.full(4, 0.05)
    dy, side = bounded_least_squares(cond.R, cond.z, lo, hi)
    assert np.count_nonzero(side) >= 1  # the instance exercises the bounds
    fixed = {i: dy[i] for i in np.flatnonzero(side)}
    X, multipliers, y_cols = dense_kkt_step(lin, s0_free, fixed=fixed)
    ds_ref, dq_ref = full_step(lin, s0_free, X)
    ds, dq = cond.expand(dy)
    np.testing.assert_allclose(ds, ds_ref, atol=1e-10)
    np.testing.assert_allclose(dq, dq_ref, atol=1e-10)
    # Bound multipliers have the sign of an optimum: the objective would
    # increase if any active bound were released.
    bound_multipliers = multipliers[lin.defect.size:]
    for (index, _), nu in zip(fixed.items(), bound_multipliers):
        # Lagrangian H Δ + g + Eᵀν = 0, so -ν is the objective gradient.
        assert side[index] * nu >= -1e-10
    free = side == 0
    assert np.all(dy[free] > lo[free]) and np.all(dy[free] < hi[free])


def test_levenberg_term_follows_equation_3_30():
    rng = np.random.default_rng(5)
    lin = random_linearization(rng)
    s0_free = np.array([True, False, True])
    scale_s = np.array([0.5, 2.0, 3.0])
    scale_q = np.array([0.1, 4.0])
    lam = 2.5
    cond = condense(lin, s0_free, scale_s, scale_q)
    unbounded = (np.full(4, -np.inf), np.full(4, np.inf))
    dy_gn, _ = bounded_least_squares(cond.R, cond.z, *unbounded)
    dy_lm, _ = bounded_least_squares(cond.R, cond.z, *unbounded, levenberg=lam)
    # (AᵀA + λI) Δỹ = -Aᵀb in scaled y, with AᵀA = RᵀR and Aᵀb = Rᵀz.
    np.testing.assert_allclose((cond.R.T @ cond.R + lam * np.eye(4)) @ dy_lm,
                               -cond.R.T @ cond.z, atol=1e-10)
    assert np.linalg.norm(dy_lm) < np.linalg.norm(dy_gn)
    # Same step from the full KKT system with λ/scale² added on the y entries
    # (λ I in scaled variables), which is independent of the condensing.
    y_scale = np.concatenate([scale_s[s0_free], scale_q])
    X, _, _ = dense_kkt_step(lin, s0_free, y_weight=lam / y_scale ** 2)
    ds_ref, dq_ref = full_step(lin, s0_free, X)
    ds, dq = cond.expand(dy_lm)
    np.testing.assert_allclose(ds, ds_ref, atol=1e-10)
    np.testing.assert_allclose(dq, dq_ref, atol=1e-10)



def test_descent_step_carries_slope_and_curvature_of_the_dense_step():
    """The descent's rᵀJΔ and ‖JΔ‖² are those of the full subproblem's step,
    with and without the Levenberg term; the termination measure uses the one
    without it."""
    rng = np.random.default_rng(7)
    lin = random_linearization(rng)
    s0_free = np.array([True, False, True])
    scale_s = np.array([0.5, 2.0, 3.0])
    scale_q = np.array([0.1, 4.0])
    J, r, *_ = dense_subproblem(lin, s0_free)
    X_gn, _, _ = dense_kkt_step(lin, s0_free)
    y_scale = np.concatenate([scale_s[s0_free], scale_q])
    X_lm, _, _ = dense_kkt_step(lin, s0_free, y_weight=2.5 / y_scale ** 2)
    box = (np.full(4, -np.inf), np.full(4, np.inf))
    gn = GaussNewtonDescent(s0_free, *box, scale_s, scale_q).step(lin, np.zeros(4))
    lm = GaussNewtonDescent(s0_free, *box, scale_s, scale_q, 2.5).step(lin, np.zeros(4))
    assert gn.slope == pytest.approx(r @ J @ X_gn, rel=1e-10)
    assert gn.curvature == pytest.approx(np.sum((J @ X_gn) ** 2), rel=1e-10)
    assert gn.gn_slope == gn.slope
    assert lm.slope == pytest.approx(r @ J @ X_lm, rel=1e-10)
    assert lm.curvature == pytest.approx(np.sum((J @ X_lm) ** 2), rel=1e-10)
    assert lm.gn_slope == pytest.approx(gn.slope, rel=1e-10)
    y = np.zeros(4)
    nodes = np.ones((lin.defect.shape[0] + 1, lin.defect.shape[1]))
    measure = Termination(1e-6, 1e-3, 1e-4, y_scale).measure(nodes, y, lin, lm)
    dof = r.size - y.size
    assert measure.stationarity == pytest.approx(abs(r @ J @ X_gn) / (r @ r / dof), rel=1e-10)
    assert measure.infeasibility == pytest.approx(np.max(np.abs(lin.defect)) / (1e-3 + 1e-4),
                                                  rel=1e-12)
    assert measure.value == max(measure.stationarity / 1e-6, measure.infeasibility)


def test_trial_points_stay_in_the_box_and_the_full_step_lands_on_its_bounds():
    problem = decay_problem()
    s = decay_start(problem)
    descent = GaussNewtonDescent(np.array([True]), np.array([-np.inf, 0.0]),
                                 np.array([np.inf, 0.6]), np.ones(1), np.ones(1))
    here = descent.iterate(s, np.array([0.5]), problem.linearize(s, np.array([0.5])),
                           measure=lambda s, y, lin, step: None)
    np.testing.assert_array_equal(here.step.side, [0, 1])
    s_full, q_full = descent.trial_point(here, 1.0)
    assert q_full[0] == 0.6
    assert s_full[0, 0] == here.s[0, 0] + here.step.ds[0, 0]
    s_half, q_half = descent.trial_point(here, 0.5)
    assert 0.5 < q_half[0] < 0.6
    np.testing.assert_array_equal(s_half[1:], s[1:] + 0.5 * here.step.ds[1:])

def test_levenberg_keeps_the_solution():
    problem = decay_problem()
    # The stationarity measure is quadratic in the step (|r'J dx| >= |J dx|^2 / 2), so
    # 1e-16 here asks for a step of about 1e-8 a-priori standard deviations.
    result = run_decay(problem, decay_start(problem), k_start=0.5, levenberg=1.0,
                       max_iter=200, kkt_tol=1e-16)
    assert result.converged
    assert abs(result.q[0] - 1.3) < 1e-8


# --------------------------------------------------------------------------
# Integration failures

class FailingCalls:
    """Wraps a problem; raises IntegrationError on chosen linearize calls
    (counted from 1) or whenever k exceeds ``k_max``."""

    def __init__(self, problem, fail_linearize_calls=(), k_max=np.inf):
        self.problem = problem
        self.fail = set(fail_linearize_calls)
        self.k_max = k_max
        self.n_linearize = 0

    def _check(self, q):
        if q[0] > self.k_max:
            raise IntegrationError("step size underflow", trajectory=0, time=1.0)

    def evaluate(self, s, q):
        self._check(q)
        return self.problem.evaluate(s, q)

    def linearize(self, s, q):
        self.n_linearize += 1
        if self.n_linearize in self.fail:
            raise IntegrationError("too many steps", trajectory=0, time=2.0)
        self._check(q)
        return self.problem.linearize(s, q)


def test_integration_error_at_trial_point_shortens_the_step():
    problem = decay_problem()
    failing = FailingCalls(problem, fail_linearize_calls={2})  # the first full step
    seen = []
    result = solve_in_box(failing.evaluate, failing.linearize, decay_start(problem),
                   np.array([0.5]), np.array([True]), np.array([-np.inf, 0.0]),
                   np.array([np.inf, 10.0]), np.ones(1), np.ones(1),
                   kkt_tol=1e-10, on_iteration=seen.append)
    assert result.converged
    assert result.integration_failures == 1
    assert seen[1].failed_trials == 1
    assert seen[1].step_length < 1.0
    assert abs(result.q[0] - 1.3) < 1e-8


def test_integration_error_region_is_avoided():
    problem = decay_problem()
    failing = FailingCalls(problem, k_max=1.0)
    # Fitting towards k = 1.3 from k = 0.5, while k > 1 cannot be integrated:
    # every step into that region fails, the iterate stays admissible.
    result = solve_in_box(failing.evaluate, failing.linearize, decay_start(problem),
                   np.array([0.5]), np.array([True]), np.array([-np.inf, 0.0]),
                   np.array([np.inf, 10.0]), np.ones(1), np.ones(1),
                   kkt_tol=1e-10, max_iter=30)
    assert result.integration_failures > 0
    assert result.q[0] <= 1.0
    assert not result.converged


def test_integration_error_at_initial_point_propagates():
    problem = decay_problem()
    failing = FailingCalls(problem, fail_linearize_calls={1})
    with pytest.raises(IntegrationError):
        solve_in_box(failing.evaluate, failing.linearize, decay_start(problem),
              np.array([0.5]), np.array([True]), np.array([-np.inf, 0.0]),
              np.array([np.inf, 10.0]), np.ones(1), np.ones(1))


def test_every_trial_failing_reports_integration_failed():
    problem = decay_problem()
    failing = FailingCalls(problem, fail_linearize_calls=set(range(2, 100)),
                           k_max=0.5)  # start sits exactly on the admissible edge
    result = solve_in_box(failing.evaluate, failing.linearize, decay_start(problem),
                   np.array([0.5]), np.array([True]), np.array([-np.inf, 0.0]),
                   np.array([np.inf, 10.0]), np.ones(1), np.ones(1))
    assert result.status is FitStatus.INTEGRATION_FAILED
    assert result.q[0] == 0.5 and result.iterations == 0


# --------------------------------------------------------------------------
# Watchdog

def kinetics_problem(seed=0):
    """A -> B -> C, B and C measured (the peer benchmark's small problem)."""
    def A_of(p):
        return np.array([[-p[0], 0, 0], [p[0], -p[1], 0], [0, p[1], 0.0]])

    def dA_of(p):
        return [np.array([[-1.0, 0, 0], [1, 0, 0], [0, 0, 0]]),
                np.array([[0, 0, 0], [0, -1.0, 0], [0, 1, 0]])]

    times = np.linspace(0, 10, 21)
    truth = np.array([expm(A_of([0.8, 0.3]) * t) @ [1.0, 0, 0] for t in times])[:, 1:]
    data = truth + 0.02 * np.random.default_rng(seed).standard_normal(truth.shape)
    nodes = np.linspace(0, 10, 11)
    problem = LinearOdeProblem(A_of, dA_of, [[0, 1.0, 0], [0, 0, 1.0]], nodes, times, data, 0.02)
    s_init = np.array([expm(A_of([2.0, 0.1]) * t) @ [0.7, 0, 0] for t in nodes])
    return problem, s_init


def run_kinetics(problem, s_init):
    return solve_in_box(problem.evaluate, problem.linearize, s_init, np.array([2.0, 0.1]),
                 np.array([True, False, False]), lower=np.array([0.1, 1e-3, 1e-3]),
                 upper=np.array([5, 20, 20.0]), scale_s=np.ones(3), scale_q=np.ones(2))


def test_watchdog_takes_the_full_step_that_pays_off_next(monkeypatch):
    """From a coarse start the second full step raises the merit; taken on
    probation, the next full step more than recovers: fewer iterations and
    callbacks than plain backtracking, the same estimate."""
    import qfit.fit.linesearch as linesearch

    problem, s_init = kinetics_problem()
    watched = run_kinetics(problem, s_init)
    watched_calls = problem.calls
    monkeypatch.setattr(linesearch, "_MAX_RELAXED", 0)
    problem, s_init = kinetics_problem()
    plain = run_kinetics(problem, s_init)
    assert watched.converged and plain.converged
    assert (watched.relaxed_steps, watched.watchdog_returns) == (1, 0)
    assert (plain.relaxed_steps, plain.watchdog_returns) == (0, 0)
    assert (watched.iterations, watched_calls) == (7, 8)
    assert (plain.iterations, problem.calls) == (9, 14)
    np.testing.assert_allclose(watched.q, plain.q, rtol=1e-5)
    assert abs(watched.objective - plain.objective) < 1e-6 * plain.objective


def test_watchdog_returns_to_the_watched_point_when_probation_fails():
    """Single shooting of the oscillator from half its frequency: the relaxed
    step does not pay off, the iteration backtracks from the watched point
    and still converges to the same minimum."""
    problem, s_init = oscillator_problem(1)
    result = solve_in_box(problem.evaluate, problem.linearize, s_init, np.array([1.0, 0.0]),
                   np.array([True, True]), lower=np.array([-10, -10, 0.1, -5.0]),
                   upper=np.array([10, 10, 10, 5.0]), scale_s=np.ones(2), scale_q=np.ones(2),
                   max_iter=60)
    assert result.converged
    assert (result.relaxed_steps, result.watchdog_returns) == (1, 1)
    assert abs(result.q[0] - 1.1293) < 1e-3        # the minimum plain backtracking finds


def test_no_relaxed_step_in_the_last_iteration():
    """At the iteration limit the returned point passed the merit test: the
    watchdog does not relax the last step (it could not be checked)."""
    problem, s_init = kinetics_problem()
    result = solve_in_box(problem.evaluate, problem.linearize, s_init, np.array([2.0, 0.1]),
                   np.array([True, False, False]), lower=np.array([0.1, 1e-3, 1e-3]),
                   upper=np.array([5, 20, 20.0]), scale_s=np.ones(3), scale_q=np.ones(2),
                   max_iter=2)
    assert result.status == FitStatus.MAX_ITER and result.relaxed_steps == 0
    assert result.objective < 1000.0        # the relaxed point had 18857
