"""Statistics of the estimate: covariance (5.26), variance factor (5.28),
intervals (5.39), goodness of fit (5.16), rank deficiency."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special, stats as dist
from scipy.linalg import expm

from qfit.fit.condensing import ShootingEvaluation, ShootingLinearization
from qfit.fit.gauss_newton import Box, SolveOptions, solve
from qfit.fit.stats import fit_statistics, statistics_of


class DecayShooting:
    """x' = -k x with the exact flow; k = sum(q) (so two rates are not
    identifiable separately).  Optional Gaussian prior on q[0]."""

    def __init__(self, nodes, times, data, sigma, prior=None):
        self.nodes = np.asarray(nodes, float)
        self.times = np.asarray(times, float)
        self.data = np.asarray(data, float)
        self.sigma = sigma
        self.prior = prior  # (mean, std) for q[0]
        k = np.searchsorted(self.nodes, self.times, side="right") - 1
        self.interval = np.clip(k, 0, self.nodes.size - 2)

    def _compute(self, s, q, with_derivatives):
        k = float(np.sum(q))
        m = self.nodes.size - 1
        residuals, dr_ds, dr_dq = [], [], []
        for j in range(m):
            idx = self.interval == j
            tau = self.times[idx] - self.nodes[j]
            decay = np.exp(-k * tau)
            residuals.append((s[j, 0] * decay - self.data[idx]) / self.sigma)
            dr_ds.append((decay / self.sigma)[:, None])
            dk = -tau * s[j, 0] * decay / self.sigma
            dr_dq.append(np.repeat(dk[:, None], q.size, axis=1))
        h = np.diff(self.nodes)
        G = np.exp(-k * h)[:, None, None]
        defect = (G[:, 0, 0] * s[:-1, 0] - s[1:, 0])[:, None]
        if self.prior is None:
            prior, prior_ds0, prior_dq = np.zeros(0), np.zeros((0, 1)), np.zeros((0, q.size))
        else:
            mean, std = self.prior
            prior = np.array([(q[0] - mean) / std])
            prior_ds0 = np.zeros((1, 1))
            prior_dq = np.zeros((1, q.size))
            prior_dq[0, 0] = 1.0 / std
        if not with_derivatives:
            return ShootingEvaluation(residuals, prior, defect)
        P = np.repeat((-h * s[:-1, 0] * G[:, 0, 0])[:, None, None], q.size, axis=2)
        return ShootingLinearization(residuals, prior, defect, dr_ds, dr_dq,
                                     G, P, prior_ds0, prior_dq)

    def evaluate(self, s, q):
        return self._compute(s, q, False)

    def linearize(self, s, q):
        return self._compute(s, q, True)


def fit_decay(problem, q_start, kkt_tol=1e-9, lower_q=0.0):
    s = np.interp(problem.nodes, problem.times, problem.data)[:, None].copy()
    nq = len(q_start)
    box = Box(np.array([True]), np.r_[-np.inf, np.full(nq, lower_q)], np.full(1 + nq, np.inf),
              np.ones(1), np.ones(nq))
    return solve(problem.evaluate, problem.linearize, s, np.asarray(q_start, float), box,
                 SolveOptions(kkt_tol=kkt_tol, max_iter=50))


TIMES = np.linspace(0.0, 3.0, 20)
NODES = np.array([0.0, 1.0, 2.0, 3.0])


# --------------------------------------------------------------------------
# Linear Gaussian problems: exact formulas

def test_covariance_is_inverse_fisher_for_linear_problem():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(40, 3))
    r = rng.normal(size=40)
    st = fit_statistics(A, r, np.array([1.0, -2.0, 3.0]), ["a", "b", "c"],
                        scale_by_variance_factor=False)
    inverse = np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(st.covariance_apriori, inverse, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.covariance, inverse, rtol=1e-12, atol=1e-15)
    beta2 = (r @ r) / (40 - 3)
    assert st.variance_factor == pytest.approx(beta2, rel=1e-14)
    np.testing.assert_allclose(st.covariance_scaled, beta2 * inverse, rtol=1e-12,
                               atol=1e-15)
    assert (st.n_residuals, st.n_free, st.n_estimated, st.dof) == (40, 3, 3, 37)
    np.testing.assert_allclose(st.std_dev, np.sqrt(np.diag(inverse)), rtol=1e-12)
    np.testing.assert_allclose(st.rel_std_dev_percent,
                               100 * st.std_dev / np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(st.correlation,
                               inverse / np.outer(st.std_dev, st.std_dev), atol=1e-12)
    assert np.all(np.diag(st.correlation) == 1.0)
    assert not st.rank_deficient and np.isfinite(st.condition_number)


def test_r_factor_gives_the_same_statistics_as_the_jacobian():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(30, 4))
    r = rng.normal(size=30)
    R = np.linalg.qr(A, mode="r")
    full = fit_statistics(A, r, np.ones(4))
    factored = fit_statistics(R, r, np.ones(4))
    np.testing.assert_allclose(factored.covariance, full.covariance, rtol=1e-10)
    np.testing.assert_allclose(factored.singular_values, full.singular_values,
                               rtol=1e-10)


def test_solver_covariance_equals_inverse_fisher_of_linear_shooting_problem():
    """x' = M x with fixed M: the residuals are linear in (s_0, offset), so
    the condensed Jacobian at the solution is the exact design matrix."""
    M = np.array([[-0.3, 1.0], [-1.0, -0.2]])
    nodes = np.array([0.0, 1.5, 3.0, 4.5])
    times = np.linspace(0.0, 4.5, 25)
    x0, offset, sigma = np.array([1.0, -0.5]), 0.2, 0.05
    rng = np.random.default_rng(4)
    data = np.array([(expm(M * t) @ x0)[0] for t in times]) + offset
    data += sigma * rng.normal(size=times.size)
    interval = np.clip(np.searchsorted(nodes, times, side="right") - 1, 0, 2)

    def compute(s, q, with_derivatives):
        res, drs, drq = [], [], []
        for k in range(3):
            idx = np.flatnonzero(interval == k)
            flows = [expm(M * (times[i] - nodes[k])) for i in idx]
            res.append(np.array([(F @ s[k])[0] + q[0] - data[i]
                                 for F, i in zip(flows, idx)]) / sigma)
            drs.append(np.array([F[0] for F in flows]) / sigma)
            drq.append(np.ones((idx.size, 1)) / sigma)
        G = np.array([expm(M * h) for h in np.diff(nodes)])
        defect = np.array([G[k] @ s[k] - s[k + 1] for k in range(3)])
        if not with_derivatives:
            return ShootingEvaluation(res, np.zeros(0), defect)
        return ShootingLinearization(res, np.zeros(0), defect, drs, drq, G,
                                     np.zeros((3, 2, 1)), np.zeros((0, 2)),
                                     np.zeros((0, 1)))

    result = solve(lambda s, q: compute(s, q, False), lambda s, q: compute(s, q, True),
                   np.zeros((4, 2)), np.zeros(1),
                   Box(np.array([True, True]), np.full(3, -np.inf), np.full(3, np.inf),
                       np.ones(2), np.ones(1)), SolveOptions(kkt_tol=1e-12))
    assert result.converged
    design = np.array([np.r_[expm(M * t)[0], 1.0] for t in times]) / sigma
    st = statistics_of(result, ["x1", "x2", "offset"])
    np.testing.assert_allclose(st.covariance_apriori,
                               np.linalg.inv(design.T @ design), rtol=1e-9)
    # The estimate is the ordinary least-squares solution.
    ols = np.linalg.lstsq(design, data / sigma, rcond=None)[0]
    np.testing.assert_allclose(st.values, ols, rtol=1e-9)


def test_goodness_of_fit_is_the_chi_square_survival_function():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(25, 2))
    r = 1.3 * rng.normal(size=25)
    st = fit_statistics(A, r, np.ones(2))
    chi2 = r @ r
    assert st.chi2 == pytest.approx(chi2)
    # (5.15): Γ(ν/2, χ²/2)/Γ(ν/2) is the regularized upper incomplete gamma.
    assert st.goodness_of_fit == pytest.approx(special.gammaincc(23 / 2, chi2 / 2),
                                               rel=1e-12)


def test_interval_quantiles_t_when_scaled_normal_when_apriori():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(8, 3))
    r = rng.normal(size=8)
    values = np.array([1.0, 2.0, 3.0])
    scaled = fit_statistics(A, r, values)
    assert scaled.variance_factor_applied
    assert scaled.quantile == pytest.approx(dist.t.ppf(0.975, 5))
    np.testing.assert_allclose(scaled.confidence_upper - values,
                               scaled.quantile * scaled.std_dev)
    np.testing.assert_allclose(values - scaled.confidence_lower,
                               scaled.quantile * scaled.std_dev)
    # One unknown of (5.39): F_{1,ν} quantile = t_ν quantile squared.
    assert scaled.quantile ** 2 == pytest.approx(dist.f.ppf(0.95, 1, 5))
    assert scaled.joint_quantile == pytest.approx(3 * dist.f.ppf(0.95, 3, 5))
    apriori = fit_statistics(A, r, values, scale_by_variance_factor=False)
    assert not apriori.variance_factor_applied
    assert apriori.quantile == pytest.approx(1.959963984540054)
    assert apriori.joint_quantile == pytest.approx(dist.chi2.ppf(0.95, 3))
    np.testing.assert_allclose(scaled.std_dev,
                               np.sqrt(scaled.variance_factor) * apriori.std_dev)


def test_no_degrees_of_freedom_leaves_variance_factor_undefined():
    A = np.array([[1.0, 0.0], [0.0, 2.0]])
    st = fit_statistics(A, np.array([0.0, 0.0]), np.array([1.0, 0.0]))
    assert st.dof == 0
    assert st.variance_factor is None and st.goodness_of_fit is None
    assert not st.variance_factor_applied
    np.testing.assert_allclose(st.std_dev, [1.0, 0.5])
    assert st.rel_std_dev_percent[1] == np.inf  # value 0: relative error unbounded
    assert not np.any(np.isnan(st.covariance)) and not np.any(np.isnan(st.correlation))


def test_unknown_at_bound_is_excluded_from_covariance():
    rng = np.random.default_rng(8)
    A = rng.normal(size=(30, 3))
    r = rng.normal(size=30)
    at_bound = np.array([False, True, False])
    st = fit_statistics(A, r, np.array([1.0, 5.0, 2.0]), ["a", "b", "c"], at_bound,
                        scale_by_variance_factor=False)
    free = ~at_bound
    np.testing.assert_allclose(st.covariance[np.ix_(free, free)],
                               np.linalg.inv(A[:, free].T @ A[:, free]), rtol=1e-12)
    assert np.all(st.covariance[1] == 0) and np.all(st.covariance[:, 1] == 0)
    assert st.std_dev[1] == 0.0 and st.n_free == 2 and st.dof == 28
    assert st.confidence_lower[1] == st.confidence_upper[1] == 5.0
    np.testing.assert_array_equal(st.identifiable, [True, False, True])
    assert np.all(st.correlation[1] == 0.0)


def test_deliberate_weights_give_the_sandwich_covariance_and_effective_dof():
    rng = np.random.default_rng(11)
    n = 30
    A = rng.normal(size=(n, 3))           # Jacobian of the weighted residuals r = w e
    r = rng.normal(size=n)
    w = 1.0 + 4.0 * rng.random(n)
    at_bound = np.array([False, True, False])
    st = fit_statistics(A, r, np.array([1.0, 5.0, 2.0]), None, at_bound,
                        noise_jacobian=w[:, None] * A, noise_residuals=r / w,
                        unweighted_jacobian=A / w[:, None])
    F = A[:, ~at_bound]
    C = np.linalg.inv(F.T @ F)
    noise_fisher = F.T @ (w[:, None] ** 2 * F)
    sandwich = C @ noise_fisher @ C
    nu = n - 2 * 2 + np.trace(C @ (F.T @ (F / w[:, None] ** 2)) @ C @ noise_fisher)
    e2 = np.sum((r / w) ** 2)
    free = np.ix_(~at_bound, ~at_bound)
    np.testing.assert_allclose(st.covariance_apriori[free], sandwich, rtol=1e-12)
    assert np.all(st.covariance_apriori[1] == 0) and np.all(st.covariance_apriori[:, 1] == 0)
    assert st.dof == n - 2 and st.chi2 == pytest.approx(e2, rel=1e-14)
    assert st.variance_factor == pytest.approx(e2 / nu, rel=1e-12)
    np.testing.assert_allclose(st.covariance[free], e2 / nu * sandwich, rtol=1e-12)
    assert st.quantile == pytest.approx(dist.t.ppf(0.975, nu), rel=1e-12)
    assert st.joint_quantile == pytest.approx(2 * dist.f.ppf(0.95, 2, nu), rel=1e-10)
    assert st.goodness_of_fit == pytest.approx(dist.chi2.sf(e2, nu), rel=1e-10)


def test_unit_weights_give_the_plain_statistics():
    rng = np.random.default_rng(12)
    A = rng.normal(size=(12, 2))
    r = rng.normal(size=12)
    plain = fit_statistics(A, r, np.ones(2))
    unit = fit_statistics(A, r, np.ones(2), noise_jacobian=A, noise_residuals=r,
                          unweighted_jacobian=A)
    np.testing.assert_allclose(unit.covariance, plain.covariance, rtol=1e-12)
    assert unit.quantile == pytest.approx(plain.quantile, rel=1e-12)
    assert unit.goodness_of_fit == pytest.approx(plain.goodness_of_fit, rel=1e-12)
    # without the unweighted Jacobian the dof stay n_r - n_est exactly
    no_trace = fit_statistics(A, r, np.ones(2), noise_jacobian=A, noise_residuals=r)
    assert no_trace.quantile == plain.quantile
    assert no_trace.variance_factor == plain.variance_factor


def test_inconsistent_sizes_are_named():
    A = np.eye(3)
    with pytest.raises(ValueError, match=r"^2 values for 3 Jacobian columns$"):
        fit_statistics(A, np.ones(3), np.ones(2))
    with pytest.raises(ValueError, match=r"^2 noise residuals for 3 residuals$"):
        fit_statistics(A, np.ones(3), np.ones(3), noise_jacobian=A,
                       noise_residuals=np.ones(2))


# --------------------------------------------------------------------------
# Rank deficiency

def test_rank_deficiency_names_the_unknowns_involved():
    rng = np.random.default_rng(9)
    base = rng.normal(size=(20, 2))
    # Column c = 2·b: only b + 2c is determined.
    A = np.column_stack([base[:, 0], base[:, 1], 2.0 * base[:, 1], rng.normal(size=20)])
    st = fit_statistics(A, rng.normal(size=20), np.ones(4), ["a", "b", "c", "d"])
    assert st.rank_deficient and st.n_estimated == 3 and st.dof == 17
    assert st.null_names() == [["b", "c"]]
    np.testing.assert_array_equal(st.null_unknowns[0], [1, 2])
    v = st.null_directions[0]
    assert abs(v[0]) < 1e-8 and abs(v[3]) < 1e-8
    np.testing.assert_allclose(abs(v[1] / v[2]), 1.0, rtol=1e-8)  # equilibrated
    np.testing.assert_array_equal(st.identifiable, [True, False, False, True])
    assert np.all(np.isinf(st.std_dev[[1, 2]]))
    assert np.all(np.isfinite(st.std_dev[[0, 3]]))
    assert not np.any(np.isnan(st.covariance)) and not np.any(np.isnan(st.correlation))
    assert st.condition_number == np.inf
    # The identifiable unknowns' variances are those with b, c eliminated by
    # the determined combination: regress on (a, b + 2c, d).
    reduced = np.column_stack([A[:, 0], base[:, 1], A[:, 3]])
    ref = np.linalg.inv(reduced.T @ reduced)
    scale = st.variance_factor
    np.testing.assert_allclose(st.std_dev[[0, 3]] ** 2, scale * np.diag(ref)[[0, 2]],
                               rtol=1e-8)


def test_badly_scaled_but_identifiable_unknowns_are_not_rank_deficient():
    rng = np.random.default_rng(10)
    A = rng.normal(size=(20, 3)) * np.array([1e-9, 1.0, 1e9])
    st = fit_statistics(A, rng.normal(size=20), np.ones(3))
    assert not st.rank_deficient
    np.testing.assert_allclose(st.covariance_apriori, np.linalg.inv(A.T @ A), rtol=1e-6)


def test_solver_and_statistics_name_non_identifiable_rates():
    k_true = 1.3
    data = 2.0 * np.exp(-k_true * TIMES)
    problem = DecayShooting(NODES, TIMES, data, 0.1)
    result = fit_decay(problem, [0.2, 0.4])  # k = k1 + k2
    assert result.converged
    assert sum(result.q) == pytest.approx(k_true, abs=1e-8)
    st = statistics_of(result, ["x0", "k1", "k2"])
    assert st.null_names() == [["k1", "k2"]]
    assert np.isfinite(st.std_dev[0]) and np.all(np.isinf(st.std_dev[1:]))
    assert not np.any(np.isnan(st.covariance))


def test_prior_makes_rates_identifiable_and_counts_as_residual():
    data = 2.0 * np.exp(-1.3 * TIMES)
    problem = DecayShooting(NODES, TIMES, data, 0.1, prior=(0.5, 0.01))
    result = fit_decay(problem, [0.2, 0.4])
    assert result.converged
    st = statistics_of(result, ["x0", "k1", "k2"])
    assert not st.rank_deficient
    assert st.n_residuals == TIMES.size + 1
    assert st.dof == TIMES.size + 1 - 3
    assert result.q[0] == pytest.approx(0.5, abs=1e-6)
    assert result.q[1] == pytest.approx(0.8, abs=1e-6)
    assert np.all(np.isfinite(st.std_dev))


# --------------------------------------------------------------------------
# Coverage of the 95 % intervals over noise realizations

def test_interval_coverage_with_guessed_sigmas():
    """The project's sigma (0.2) is 4× the true noise (0.05).  Intervals from
    the covariance scaled by the variance factor still cover the truth in
    95 % of realizations; the a-priori ones are far too wide.

    300 realizations give a binomial standard error of 1.3 %; off-line runs of
    1500 realizations (seeds 1, 2, 12345) gave 0.943–0.951 for both unknowns.
    """
    rng = np.random.default_rng(1)
    truth = np.array([2.0, 1.3])
    clean = truth[0] * np.exp(-truth[1] * TIMES)
    n_real = 300
    covered_scaled = np.zeros(2)
    covered_apriori = np.zeros(2)
    beta2 = []
    for _ in range(n_real):
        data = clean + 0.05 * rng.normal(size=TIMES.size)
        result = fit_decay(DecayShooting(NODES, TIMES, data, 0.2), [1.0])
        assert result.converged
        st = statistics_of(result, ["x0", "k"])
        covered_scaled += (st.confidence_lower <= truth) & (truth <= st.confidence_upper)
        ap = statistics_of(result, ["x0", "k"], scale_by_variance_factor=False)
        covered_apriori += (ap.confidence_lower <= truth) & (truth <= ap.confidence_upper)
        beta2.append(st.variance_factor)
    coverage = covered_scaled / n_real
    assert np.all((0.92 <= coverage) & (coverage <= 0.98)), coverage
    assert np.all(covered_apriori / n_real > 0.995)
    assert np.mean(beta2) == pytest.approx((0.05 / 0.2) ** 2, rel=0.1)


def test_interval_coverage_with_known_sigmas_apriori():
    rng = np.random.default_rng(777)
    truth = np.array([2.0, 1.3])
    clean = truth[0] * np.exp(-truth[1] * TIMES)
    n_real = 300
    covered = np.zeros(2)
    q_values = []
    for _ in range(n_real):
        data = clean + 0.05 * rng.normal(size=TIMES.size)
        result = fit_decay(DecayShooting(NODES, TIMES, data, 0.05), [1.0])
        st = statistics_of(result, ["x0", "k"], scale_by_variance_factor=False)
        covered += (st.confidence_lower <= truth) & (truth <= st.confidence_upper)
        q_values.append(st.goodness_of_fit)
    coverage = covered / n_real
    assert np.all((0.92 <= coverage) & (coverage <= 0.98)), coverage
    # With the right model and sigmas Q is uniform on [0, 1].
    assert dist.kstest(q_values, "uniform").pvalue > 0.01
