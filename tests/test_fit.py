"""Estimation end to end: recovery, honest uncertainties, delays, bounds,
multiple vs single shooting, warm start, smooth objective in the delay."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fitkit import copy_models, driven_decay_text, fit_project, make_data, oscillator_text


def test_exact_data_recovers_truth_with_delay_and_offset(tmp_path):
    make_data(tmp_path, oscillator_text())
    start = oscillator_text(x0=1.1, k=3.5, c=0.4, d=0.12, delay=0.0, offset=0.0)
    (tmp_path / "fit.qfp").write_text(start)
    result = fit_project(tmp_path / "fit.qfp", kkt_tol=1e-10, rtol=1e-11)
    assert result.converged
    truth = {"k": 4, "c": 0.3, "d": 0.1, "x": 1.0, "delay(position)": 0.02,
             "offset(position)": 0.05}
    for label, value in truth.items():
        est = result.unknown(label)
        assert not est.fixed
        assert abs(est.value - value) <= 1e-6 * abs(value), (label, est.value)
    assert result.unknown("v").fixed and result.unknown("v").value == 0.0
    assert result.unknown("delay(spring_force)").fixed


def test_the_result_holds_the_fitted_residuals(tmp_path):
    """The residuals in the result are the objective's: the used output's weighted
    residuals sum to chi2, the unused output (spring_force) is reported at its
    samples too, and the norms are theirs."""
    make_data(tmp_path, oscillator_text(), noise=0.01, seed=1)
    (tmp_path / "fit.qfp").write_text(oscillator_text(k=3.5, c=0.4))
    result = fit_project(tmp_path / "fit.qfp")
    position, force = result.residuals
    assert (position.name, position.used, force.name, force.used) == \
        ("position", True, "spring_force", False)
    assert position.weighted @ position.weighted == pytest.approx(result.chi2, rel=1e-12)
    assert 2 * result.objective == pytest.approx(result.chi2, rel=1e-12)  # no priors
    np.testing.assert_allclose(position.weighted, position.raw / 0.01, rtol=1e-15)  # f = 0
    delay = result.unknown("delay(position)").value
    tau = position.time - delay
    np.testing.assert_allclose(tau / 0.01, np.rint(tau / 0.01), atol=1e-6)  # at the samples
    assert len(force.time) == 1001 and result.n_residuals == len(position.time)
    for res, norms in zip(result.residuals, result.outputs):
        assert norms.n == len(res.weighted)
        assert norms.weighted_l2 == math.sqrt(res.weighted @ res.weighted)
        assert norms.unweighted_l1 == np.abs(res.raw).sum()


def _decay_project(n_samples=21, noise_sigma=0.02, offset_free=True):
    return f"""\
model = models/decay.py:Decay
timing: 1
  0 2 2
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c mol 0 1 5 inf 1 n
params: 1
  0 k 1/s 0.01 1.5 10 inf 1 n
outputs: 1
  0 z_c mol z.txt n {2 / (n_samples - 1)!r} {noise_sigma} 0 y
geometry: 1
  0 0 0 0 y -1 0.1 1 {'n' if offset_free else 'y'}
"""


def test_confidence_intervals_are_honest(tmp_path):
    """Over 200 noise realizations the 95 % intervals cover the truth in
    92-98 % of the cases, for every free unknown (c0, k, offset)."""
    from qfit import api


    copy_models(tmp_path)
    sigma = 0.02
    make_data(tmp_path, _decay_project(noise_sigma=sigma))
    problem = api.load_problem(tmp_path / "truth.qfp")
    clean = problem.residual_sets[0]
    truth = {"c": 1.0, "k": 1.5, "offset(z_c)": 0.1}
    start = {"c": 1.2, "k": 1.0, "offset(z_c)": 0.0}
    unknowns = tuple(dataclasses.replace(u, init=start[u.label]) if u.label in start else u
                     for u in problem.unknowns)
    rng = np.random.Generator(np.random.PCG64(20261213))
    hits = {label: 0 for label in truth}
    runs = 200
    for _ in range(runs):
        noisy = dataclasses.replace(clean, observed=clean.observed
                                    + rng.normal(0, sigma, clean.observed.size))
        trial = dataclasses.replace(problem, residual_sets=(noisy,), unknowns=unknowns)
        result = api.fit(trial, api.FitOptions(plot_samples=2))
        assert result.converged
        for label, value in truth.items():
            est = result.unknown(label)
            hits[label] += est.ci_lower <= value <= est.ci_upper
    coverage = {label: count / runs for label, count in hits.items()}
    assert all(0.92 <= c <= 0.98 for c in coverage.values()), coverage


def test_weighted_intervals_use_the_sandwich_covariance(tmp_path):
    """With deliberate weights (not inverse noise levels) on the residuals,
    the 95 % intervals still cover the truth 92-98 % of the time: the
    covariance is C (A'W^2A) C, not C."""
    from qfit import api


    copy_models(tmp_path)
    sigma = 0.02
    make_data(tmp_path, _decay_project(n_samples=41, noise_sigma=sigma, offset_free=False))
    problem = api.load_problem(tmp_path / "truth.qfp")
    clean = problem.residual_sets[0]
    weight = 1.0 + 8.0 * np.exp(-3.0 * clean.tau)     # stress the start, as curvature would
    rng = np.random.Generator(np.random.PCG64(7))
    hits = {"c": 0, "k": 0}
    z_scores = []
    runs = 200
    for _ in range(runs):
        noisy = dataclasses.replace(clean, observed=clean.observed
                                    + rng.normal(0, sigma, clean.observed.size),
                                    factor=weight / sigma, weight=weight)
        result = api.fit(dataclasses.replace(problem, residual_sets=(noisy,)),
                             api.FitOptions(plot_samples=2))
        for label, value in (("c", 1.0), ("k", 1.5)):
            est = result.unknown(label)
            hits[label] += est.ci_lower <= value <= est.ci_upper
        k = result.unknown("k")
        z_scores.append((k.value - 1.5) / k.std)
    coverage = {label: count / runs for label, count in hits.items()}
    # Measured over seeds 7-9: coverage 0.96-0.985, std of the z-scores
    # 0.89-0.94 (slightly conservative); the plain covariance C would give
    # z-scores of std 1.61 and coverage 0.49 (c) and 0.79 (k) on seed 7.
    assert all(0.92 <= c <= 0.99 for c in coverage.values()), coverage
    assert 0.8 <= np.std(z_scores) <= 1.1


def test_curvature_weight_of_a_sample_ignores_its_own_value():
    from qfit.fit.problem import curvature_weights

    t = np.linspace(0, 1, 400)
    signal = np.sin(20 * t) + np.random.Generator(np.random.PCG64(3)).normal(0, 0.05, t.size)
    w = curvature_weights(signal, 5.0)
    assert w.min() >= 1.0 and abs(w.mean() - 6.0) < 0.5
    bumped = signal.copy()
    bumped[200] += 1.0
    w2 = curvature_weights(bumped, 5.0)
    changed = np.flatnonzero(np.abs(w2 - w) > 1e-12 * w)
    assert 200 not in changed or abs(w2[200] - w[200]) < 0.05 * w[200]
    assert len(changed) > 10          # the neighbours do see the bump
    # a constant signal has no curvature: all weights 1
    assert np.all(curvature_weights(np.full(50, 3.0), 5.0) == 1.0)
    assert np.all(curvature_weights(signal, 0.0) == 1.0)


@pytest.mark.parametrize("n", [1, 2, 5, 9, 10, 137])
def test_zero_padded_correlation_matches_scipy_ndimage(n):
    """The curvature smoothing does without scipy (start-up); same numbers."""
    from scipy.ndimage import correlate1d

    from qfit.fit.problem import _correlate_zero_padded

    rng = np.random.Generator(np.random.PCG64(n))
    kernel, values = rng.normal(size=9), rng.normal(size=n)
    np.testing.assert_allclose(_correlate_zero_padded(values, kernel),
                               correlate1d(values, kernel, mode="constant"),
                               rtol=0, atol=1e-14)


def test_delay_of_a_50hz_signal(tmp_path):
    """-31 ms on a 50 Hz signal: within three standard deviations, std < 5 ms."""
    make_data(tmp_path, oscillator_text(dt=0.02, delay=-0.031, offset=0.0, sigma=0.01),
              noise=0.005, seed=7)
    start = oscillator_text(dt=0.02, delay=0.0, offset=0.0, fix_offset="y", sigma=0.01,
                            k=3.8, c=0.35)
    (tmp_path / "fit.qfp").write_text(start)
    result = fit_project(tmp_path / "fit.qfp")
    assert result.converged
    delay = result.unknown("delay(position)")
    assert delay.std < 0.005
    assert abs(delay.value + 0.031) < 3 * delay.std


def test_unknown_pinned_at_bound_is_reported(tmp_path):
    make_data(tmp_path, oscillator_text(), noise=0.001, seed=3)
    (tmp_path / "fit.qfp").write_text(oscillator_text(c=0.15, c_max=0.2, k=3.8))
    result = fit_project(tmp_path / "fit.qfp")
    assert result.converged
    c = result.unknown("c")
    assert c.at_bound and c.value == 0.2 and math.isnan(c.std) and math.isnan(c.ci_lower)
    assert "c" not in result.covariance_names
    for label in ("k", "d", "x", "delay(position)", "offset(position)"):
        est = result.unknown(label)
        assert not est.at_bound and 0 < est.std < math.inf, label
    assert np.all(np.isfinite(result.covariance))


@pytest.mark.slow
def test_multiple_shooting_succeeds_where_single_shooting_fails(tmp_path):
    """The oscillator started at a badly wrong frequency (k = 9 instead of 4):
    single shooting ends in a local minimum, 40 shooting intervals find the truth."""
    common = dict(fix_x="y", fix_d="y", fix_delay="y", delay=0, fix_offset="y", offset=0)
    make_data(tmp_path, oscillator_text(**common), noise=0.001, seed=5)
    results = {}
    for n in (1, 40):
        path = tmp_path / f"fit{n}.qfp"
        path.write_text(oscillator_text(n=n, k=9, **common))
        results[n] = fit_project(path, max_iter=60)
    single, multiple = results[1], results[40]
    assert multiple.converged
    assert abs(multiple.unknown("k").value - 4) < 0.01
    assert abs(single.unknown("k").value - 4) > 1
    assert single.objective > 1000 * multiple.objective


def test_warm_start_converges_in_one_iteration(tmp_path):
    from qfit import api
    from qfit.io.restart import format_restart

    make_data(tmp_path, oscillator_text(), noise=0.001, seed=11)
    (tmp_path / "fit.qfp").write_text(oscillator_text(k=3.5, c=0.4))
    first = fit_project(tmp_path / "fit.qfp")
    assert first.converged and first.iterations >= 3
    import json


    problem = api.load_problem(tmp_path / "fit.qfp")
    restart = json.loads(format_restart(first, problem.labels))
    second = fit_project(tmp_path / "fit.qfp", restart=restart)
    assert second.converged and second.iterations <= 1
    assert abs(second.unknown("k").value - first.unknown("k").value) < 1e-6


def test_objective_is_smooth_in_the_delay(tmp_path):
    """On noisy 100 Hz data the objective as a function of the delay has one
    minimum over +-3 sample periods: no ripple with the sample period."""
    from qfit import api
    from qfit.fit.shooting import Shooting
    from qfit.fit.start import initial_nodes

    make_data(tmp_path, oscillator_text(), noise=0.02, seed=2)
    problem = api.load_problem(tmp_path / "truth.qfp")
    shooting = Shooting(problem, rtol=1e-10)
    q0 = problem.q_init
    s = initial_nodes(problem, q0, shooting.rtol, shooting.atol)
    column = problem.delay_column[0]
    delays = 0.02 + np.linspace(-0.03, 0.03, 241)
    values = []
    for d in delays:
        q = q0.copy()
        q[column] = d
        values.append(shooting.evaluate(s, q).objective())
    values = np.array(values)
    interior_minima = np.flatnonzero((values[1:-1] < values[:-2]) & (values[1:-1] < values[2:]))
    assert len(interior_minima) == 1
    assert abs(delays[interior_minima[0] + 1] - 0.02) < 0.002


def test_initial_nodes_follow_the_forward_simulation(tmp_path, monkeypatch):
    """The starting nodes are one forward simulation over the horizon (through
    the dead-zone switches) read at the node times; if that fails, interval
    by interval, restarting a failed interval from the previous node."""
    from qfit import api
    import qfit.integrate
    from qfit.errors import IntegrationError
    from qfit.fit import shooting as shooting_module
    from qfit.fit.start import initial_nodes

    make_data(tmp_path, oscillator_text(), noise=0.0, seed=0)
    problem = api.load_problem(tmp_path / "truth.qfp")
    shooting = shooting_module.Shooting(problem, rtol=1e-8)
    q0 = problem.q_init
    nodes = initial_nodes(problem, q0, shooting.rtol, shooting.atol)
    exact = np.empty_like(nodes)
    exact[0] = problem.s0_init
    for k in range(len(problem.nodes) - 1):   # sequential at 1e-12
        one = qfit.integrate.integrate(problem.model, problem.nodes[k:k + 1],
                                       problem.nodes[k + 1:k + 2], exact[k][:, None],
                                       problem.params(q0)[:, None], rtol=1e-12, atol=1e-12)
        exact[k + 1] = one.x_end[:, 0]
    error = np.max(np.abs(nodes - exact))
    assert 0 < error < 1e-4, error            # INITIAL_TOL = 1e-6, over 10 s

    calls = []
    real = qfit.integrate.integrate

    def failing(model, t0, t1, x0, p, **options):
        calls.append((float(t0[0]), float(t1[0])))
        if float(t1[0]) - float(t0[0]) > 1.5 or abs(float(t0[0]) - 3.0) < 1e-9:
            raise IntegrationError("refused by the test", 0, float(t0[0]))
        return real(model, t0, t1, x0, p, **options)

    monkeypatch.setattr(qfit.integrate, "integrate", failing)
    fallback = initial_nodes(problem, q0, shooting.rtol, shooting.atol)
    assert calls[0] == (0.0, 10.0) and len(calls) == 11
    np.testing.assert_array_equal(fallback[4], fallback[3])   # [3, 4] failed: restart
    assert np.max(np.abs(fallback[:4] - exact[:4])) < 1e-4


def test_result_trajectory_reuses_the_last_linearization(tmp_path):
    """The .plot and norms read the last linearization's dense output; its
    nominal trajectory is bitwise the nominal-only integration's (switches
    included), and any other point integrates anew."""
    from qfit import api
    from qfit.fit.driver import plot_times
    from qfit.fit.shooting import Shooting
    from qfit.fit.start import initial_nodes

    make_data(tmp_path, oscillator_text(), noise=0.0, seed=0)
    problem = api.load_problem(tmp_path / "truth.qfp")
    shooting = Shooting(problem)
    q = problem.q_init
    s = initial_nodes(problem, q, shooting.rtol, shooting.atol)
    shooting.linearize(s, q)
    reused = shooting.solution_at(s, q)
    assert reused is shooting.last_solution
    fresh = shooting._integrate(s, q, sensitivities=False)
    t, k = plot_times(problem.nodes, 1000)
    np.testing.assert_array_equal(reused.outputs(t, k), fresh.outputs(t, k))
    np.testing.assert_array_equal(reused.states(t, k, sensitivities=False), fresh.states(t, k))
    other = q.copy()
    other[0] *= 1.01
    assert shooting.solution_at(s, other) is not shooting.last_solution


def test_priors_pull_towards_the_initial_value(tmp_path):
    """A finite sigma on a parameter adds (value - init)/sigma: a strong prior
    keeps k near its initial value, inf switches it off."""
    make_data(tmp_path, oscillator_text(), noise=0.001, seed=4)
    strong = oscillator_text(k=3.0).replace("0.1 3.0 100 inf 1 n", "0.1 3.0 100 1e-6 1 n")
    (tmp_path / "fit.qfp").write_text(strong)
    result = fit_project(tmp_path / "fit.qfp")
    assert abs(result.unknown("k").value - 3.0) < 1e-4
    (tmp_path / "fit.qfp").write_text(oscillator_text(k=3.0))
    assert abs(fit_project(tmp_path / "fit.qfp").unknown("k").value - 4.0) < 0.01


def test_controls_drive_the_model(tmp_path):
    """A control input from a data file (linear interpolation) enters the fit."""
    copy_models(tmp_path)
    t = np.arange(0, 401) * 0.01
    (tmp_path / "u.txt").write_text("".join(f"{float(v)!r}\n" for v in np.sin(3 * t)))
    make_data(tmp_path, driven_decay_text(k=2.0, b=1.5))
    (tmp_path / "fit.qfp").write_text(driven_decay_text(k=1.0, b=1.0))
    result = fit_project(tmp_path / "fit.qfp", kkt_tol=1e-10, rtol=1e-11)
    assert result.converged
    assert abs(result.unknown("k").value - 2.0) < 1e-6
    assert abs(result.unknown("b").value - 1.5) < 1e-6


@pytest.mark.parametrize("max_iter", [0, 1, 2])
def test_bound_flags_come_from_the_returned_point(tmp_path, max_iter):
    """A fit stopped early reports at_bound only for unknowns that lie on their
    bound; one the next step would merely head for is reported with its std
    and interval (from this start the first steps aim at a bound of c)."""
    make_data(tmp_path, oscillator_text(), noise=0.01, seed=3)
    (tmp_path / "fit.qfp").write_text(oscillator_text(k=3, c=0.5, x0=0.8))
    result = fit_project(tmp_path / "fit.qfp", max_iter=max_iter)
    assert not result.converged
    for u in result.unknowns:
        if u.at_bound:
            assert u.value in (u.lower, u.upper), u
        elif not u.fixed:
            assert 0 < u.std < math.inf and u.ci_lower < u.value < u.ci_upper, u
    assert not result.unknown("c").at_bound   # interior, or (at -i 2) on a bound it leaves


def test_a_fitted_output_without_usable_samples_is_an_error_at_its_file(tmp_path):
    """All samples missing: no residual is left, and the fit must not 'converge'
    on nothing; the error points at the output's data file."""
    from qfit import api
    from qfit.errors import ProjectError

    make_data(tmp_path, oscillator_text())
    x = tmp_path / "data" / "x.txt"
    x.write_text("nan\n" * len(x.read_text().splitlines()))
    with pytest.raises(ProjectError) as info:
        api.load_problem(tmp_path / "truth.qfp")
    assert (info.value.line, info.value.col) == (14, 16)
    assert "output 'position' has no measured sample inside the horizon" in str(info.value)
    (tmp_path / "unused.qfp").write_text(oscillator_text().replace("n 0.01 0.01 0 y",
                                                                   "n 0.01 0.01 0 n"))
    with pytest.raises(ProjectError) as info:        # now no output is fitted at all
        api.load_problem(tmp_path / "unused.qfp")
    assert (info.value.line, info.value.col) == (14, 41)
    assert "no output is fitted (use = n on every output)" in str(info.value)
    assert api.load_problem(tmp_path / "unused.qfp", simulation=True).n_residuals == 0
