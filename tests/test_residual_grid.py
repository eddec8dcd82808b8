"""The residual grid (key ``residual_grid``): the key, the equidistant grid,
the seed's Tab. 5.5 count, recovery and smoothness in a free delay."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from fitkit import decay_text, fit_project, make_data, run_qfit

from qfit.errors import ProjectError
from qfit.project import parse_project
from qfit.project.write import format_project


def minimal(key="", nstop=4):
    return decay_text(key, nstop)


def error_of(text) -> ProjectError:
    with pytest.raises(ProjectError) as info:
        parse_project(text, "p.qfp", check_files=False)
    return info.value


# -- the key -------------------------------------------------------------------

def test_the_default_grid_is_samples():
    assert parse_project(minimal(), "p.qfp", check_files=False).residual_grid == "samples"
    for value in ("samples", "equidistant"):
        project = parse_project(minimal(f"residual_grid = {value}\n"), "p.qfp",
                                check_files=False)
        assert project.residual_grid == value


def test_a_wrong_grid_points_at_the_value_with_a_suggestion():
    err = error_of(minimal("residual_grid = equidistent\n"))
    assert (err.line, err.col) == (2, 17)
    assert err.detail == ("unknown residual grid 'equidistent'; did you mean 'equidistant'? "
                          "(residual_grid is samples or equidistant)")
    err = error_of(minimal("residual_grid = nodes\n"))
    assert err.detail == "unknown residual grid 'nodes' (residual_grid is samples or equidistant)"


def test_a_misspelt_key_suggests_residual_grid():
    err = error_of(minimal("residual_gird = samples\n"))
    assert (err.line, err.col) == (2, 1)
    assert err.detail.startswith("unknown key 'residual_gird'; did you mean 'residual_grid'?")


def test_the_key_may_be_set_once():
    err = error_of(minimal("residual_grid = samples\nresidual_grid = equidistant\n"))
    assert (err.line, err.detail) == (3, "key 'residual_grid' is set twice (first on line 2)")


def test_equidistant_needs_grid_steps():
    err = error_of(minimal("residual_grid = equidistant\n", nstop=0))
    assert (err.line, err.col) == (6, 17)       # the nstop column
    assert err.detail == ("residual_grid = equidistant needs nstop >= 1 (the grid steps per "
                          "shooting interval), found 0; nstop = 0 (every sample) is "
                          "residual_grid = samples")
    err = error_of(minimal("residual_grid = equidistant\n", nstop=99_999).replace("0 10 5",
                                                                                "0 10 500"))
    assert err.detail == ("residual_grid = equidistant with nstop 99999 over 500 shooting "
                          "intervals takes 50000000 residuals per output (at most 10000000); "
                          "lower nstop")
    err = error_of(minimal("residual_grid = equidistant\n", nstop=3_000_000))
    assert "nstop 3000000 is too large" in err.detail      # the nstop limit comes first


def test_the_key_round_trips_through_the_writer():
    for key, line in (("", None), ("residual_grid = samples\n", None),
                      ("residual_grid = equidistant\n", "residual_grid = equidistant")):
        project = parse_project(minimal(key), "p.qfp", check_files=False)
        text = format_project(project)
        assert (line in text.splitlines()) if line else "residual_grid" not in text
        again = parse_project(text, "p.qfp", check_files=False)
        assert again == project and again.residual_grid == project.residual_grid
        assert format_project(again) == text


# -- the grid and the interpolation -------------------------------------------------

def test_the_equidistant_times_include_both_ends_of_every_interval():
    from qfit.fit.problem import equidistant_times

    nodes = np.array([0.0, 1.0, 3.0])
    tau = equidistant_times(nodes, 4, 0.0)
    np.testing.assert_array_equal(tau, [0, 0.25, 0.5, 0.75, 1, 1, 1.5, 2, 2.5, 3])
    np.testing.assert_array_equal(equidistant_times(nodes, 4, -0.5), tau + 0.5)


def test_the_interpolation_is_linear_between_samples():
    from qfit.fit.problem import interpolate_samples

    values = np.array([1.0, 3.0, np.nan, 4.0, 8.0])
    tau = np.array([0.0, 0.05, 0.1, 0.15, 0.3, 0.35, 0.4, 0.3 + 1e-12, -0.01, 0.41])
    got = interpolate_samples(values, tau / 0.1)
    np.testing.assert_allclose(got[[0, 1, 2, 4, 5, 6, 7]], [1, 2, 3, 4, 6, 8, 4], rtol=1e-15)
    assert np.isnan(got[3])                  # next to a missing sample
    assert np.isnan(got[8]) and np.isnan(got[9])     # outside the samples
    assert np.all(interpolate_samples(np.full(5, 0.7), np.linspace(0, 0.4, 77) / 0.1) == 0.7)


# -- models and projects for fits ------------------------------------------------------

OSCILLATOR_MODEL = '''\
import numpy as np
from qfit import Model


class Forced(Model):
    """x'' = -k x - c x' + sin(2 t), observed: position, speed, acceleration."""

    states = ("x", "v")
    params = ("k", "c")
    controls = ()
    outputs = ("position", "speed", "acceleration")

    def rhs(self, t, x, p, u):
        (pos, vel), (k, c) = x, p
        return [vel, -k * pos - c * vel + np.sin(2 * t)]

    def output(self, t, x, p, u):
        (pos, vel), (k, c) = x, p
        return [pos, vel, -k * pos - c * vel + np.sin(2 * t)]
'''

FORCED = """\
model = forced.py:Forced
residual_grid = {grid}
timing: 1
  0 {T} {n}
objective: 1
  0 LSQ - 0 1 1 {nstop}
states: 2
  0 x m -5 {x0} 5 inf 1 n
  1 v m/s -5 0 5 inf 1 y
params: 2
  0 k 1/s^2 0.1 {k} 100 inf 1 n
  1 c 1/s 0 {c} 10 inf 0.1 n
outputs: 3
  0 position m x.txt n {dt_x} 0.01 0 y
  1 speed m/s v.txt n {dt_v} 0.02 0 y
  2 acceleration m/s^2 a.txt n {dt_a} 0.05 0 {use_a}
geometry: 3
  0 -0.1 {delay} 0.1 {fix_delay} 0 0 0 y
  1 0 0 0 y 0 0 0 y
  2 0 0 0 y 0 0 0 y
"""

TRUTH = dict(grid="equidistant", T=10, n=10, nstop=50, x0=1, k=4, c=0.3, dt_x=0.001,
             dt_v=0.01, dt_a=0.02, use_a="y", delay=0.02, fix_delay="n")


def forced_text(**changes) -> str:
    return FORCED.format(**{**TRUTH, **changes})


def forced_data(folder, noise=0.0, seed=0, **changes):
    (folder / "forced.py").write_text(OSCILLATOR_MODEL)
    make_data(folder, forced_text(**changes), noise=noise, seed=seed)


def fit_file(folder, name="fit.qfp", **changes):
    (folder / name).write_text(forced_text(**changes))
    return folder / name


# -- the seed's Tab. 5.5 ---------------------------------------------------------------

#: Tab. 5.5 of the seed: output: (weighted l2 overall, per sample, unweighted overall, per sample)
SEED_TAB_5_5 = {"n_mot": (8.6168e1, 7.0741e-1, 1.6691e2, 1.3703e0),
                "M_cs": (1.1857e2, 9.7342e-1, 4.0551e2, 3.3291e0),
                "n_cs": (1.1035e2, 9.0590e-1, 3.8731e2, 3.1797e0),
                "M_ss": (1.0913e2, 8.9593e-1, 1.2032e3, 9.8776e0),
                "n_ss": (1.0526e2, 8.6422e-1, 5.7897e1, 4.7532e-1),
                "v_wh": (1.3315e2, 1.0931e0, 6.1253e-1, 5.0286e-3),
                "a_car": (1.0677e2, 8.7660e-1, 3.2033e0, 2.6298e-2)}


def test_the_seed_ratio_is_37_intervals_of_401_points():
    """Every consistent row of Tab. 5.5 (v_car's two ratios, 117.5 and 132.8,
    disagree with each other and with the rest) has overall / per-sample =
    sqrt(37 * 401) to the table's 5 digits, for outputs sampled at 50 Hz to
    1 kHz: 37 one-second intervals with nstop = 400 and both ends."""
    expected = math.sqrt(37 * 401)
    for name, (w, w_per, u, u_per) in SEED_TAB_5_5.items():
        for overall, per_sample in ((w, w_per), (u, u_per)):
            assert overall / per_sample == pytest.approx(expected, rel=2e-4), name
    for other in (36 * 401, 37 * 400, 37 * 402, 38 * 401):   # the count is that exactly
        assert abs(math.sqrt(other) / expected - 1) > 1e-3


def test_an_equidistant_fit_has_the_seed_count_for_every_sample_rate(tmp_path):
    """The seed's scenario: 37 s in 37 intervals, nstop = 400, outputs at
    1 kHz, 100 Hz and 50 Hz.  With the equidistant grid every output with a
    fixed delay has 37 * 401 residuals, so each output's overall / per-sample
    l2 norm is sqrt(37 * 401) = 121.8 in the -R table and in the .yaml, as in
    Tab. 5.5; the samples grid counts the samples instead."""
    from qfit.io.summary import read_summary

    forced_data(tmp_path, noise=0.01, seed=4, T=37, n=37, nstop=400, dt_v=0.01, fix_delay="y",
                delay=0.0)
    path = fit_file(tmp_path, T=37, n=37, nstop=400, k=3.8, c=0.35, fix_delay="y", delay=0.0)
    out = run_qfit("fit", path, "-R", "-q", check=True)
    table = [line.split() for line in out.stdout.splitlines()
             if line.split()[:1] in (["position"], ["speed"], ["acceleration"])]
    assert [row[0] for row in table] == ["position", "speed", "acceleration"]
    seed_ratio = 8.6168e1 / 7.0741e-1            # n_mot in Tab. 5.5
    for row in table:
        n, l2, l2_per, ul2, ul2_per = int(row[2]), *map(float, (row[4], row[5], row[7], row[8]))
        assert n == 37 * 401
        assert l2 / l2_per == pytest.approx(seed_ratio, rel=5e-4)     # the printed digits
        assert ul2 / ul2_per == pytest.approx(seed_ratio, rel=5e-4)
    summary = read_summary(tmp_path / "fit.yaml")
    for name in ("position", "speed", "acceleration"):
        entry = summary["outputs"][name]
        assert entry["n"] == 37 * 401
        assert entry["weighted_l2"] / entry["weighted_l2_per_sample"] == \
            pytest.approx(math.sqrt(37 * 401), rel=1e-12)
        assert entry["unweighted_l2"] / entry["unweighted_l2_per_sample"] == \
            pytest.approx(math.sqrt(37 * 401), rel=1e-12)
    assert summary["n_residuals"] == 3 * 37 * 401
    assert summary["dof"] == 3 * 37 * 401 - 3          # k, c, x0

    samples = fit_file(tmp_path, "samples.qfp", grid="samples", T=37, n=37, nstop=0, k=3.8,
                       c=0.35, fix_delay="y", delay=0.0)
    from qfit import api

    problem = api.load_problem(samples)
    assert [len(rs.tau) for rs in problem.fitted_sets] == [37001, 3701, 1851]
    # qfit check says what the grid gives, before any fit
    check = run_qfit("check", path, check=True).stdout
    assert (f"residuals {3 * 37 * 401} in the objective (nstop 400 per interval on the "
            "equidistant grid)") in check
    assert check.count(", 14837 residuals") == 3
    check = run_qfit("check", samples, check=True).stdout
    assert "residuals 42553 in the objective (every sample)" in check
    assert ", 37001 residuals" in check and ", 1851 residuals" in check


def test_a_free_delay_loses_the_ends_of_the_grid(tmp_path):
    """The horizon rule: with a free delay in [-0.1, 0.1] (centre 0) the grid
    times within 0.1 s of the ends are left out, on every allowed delay the
    same; a fixed delay shifts the grid by its value."""
    from qfit import api

    forced_data(tmp_path)
    problem = api.load_problem(fit_file(tmp_path))
    position, speed, acceleration = problem.fitted_sets
    assert len(speed.tau) == len(acceleration.tau) == 10 * 51
    step = 1.0 / 50
    assert len(position.tau) == 10 * 51 - 2 * 5         # 0, .., 0.08 and 9.92, .., 10
    assert position.tau.min() >= 0.1 - 1e-12 and position.tau.max() <= 9.9 + 1e-12
    fixed = api.load_problem(fit_file(tmp_path, "fixed.qfp", fix_delay="y", delay=0.03))
    assert fixed.fitted_sets[0].tau[0] == pytest.approx(-0.03 + 2 * step, abs=1e-12)
    np.testing.assert_allclose(np.diff(fixed.fitted_sets[0].tau)[:3], step, rtol=1e-9)


def test_a_grid_on_the_samples_takes_the_samples_and_counts_the_nodes_twice(tmp_path):
    """With grid steps that are whole sample periods the equidistant residuals
    are the samples grid's residuals (same times, same observed values) plus
    the second residual at each node time."""
    from qfit import api

    forced_data(tmp_path, noise=0.01, seed=3)
    common = dict(nstop=100, fix_delay="y", delay=0.0)
    grid = api.load_problem(fit_file(tmp_path, "grid.qfp", **common)).fitted_sets
    samples = api.load_problem(fit_file(tmp_path, "s.qfp", grid="samples", **common)).fitted_sets
    for g, s in zip(grid[:2], samples[:2]):     # position and speed: grid step 10 and 1 samples
        ends = np.arange(1, 11) * 101 - 1               # l = 100 of every interval
        inner = np.setdiff1d(np.arange(len(g.tau)), ends)
        np.testing.assert_allclose(g.tau[inner], s.tau, atol=1e-12)
        np.testing.assert_array_equal(g.observed[inner], s.observed)
        np.testing.assert_array_equal(g.observed[ends[:-1]], g.observed[ends[:-1] + 1])
        assert len(g.tau) == len(s.tau) + 10


# -- fits -------------------------------------------------------------------------------

def test_exact_data_recovers_the_truth_with_a_free_delay(tmp_path):
    """Noise-free data on a grid of 40 steps per second: the 1 kHz position
    (free delay) on its samples, the 100 Hz speed and the 50 Hz acceleration
    interpolated between theirs.  Linear interpolation of exact data errs by
    up to dt^2/8 |z''|, so the recovery is to that order, not to rounding."""
    forced_data(tmp_path, nstop=40)
    result = fit_project(fit_file(tmp_path, nstop=40, k=3.5, c=0.4, x0=1.1, delay=0.0),
                         kkt_tol=1e-10, rtol=1e-10)
    assert result.converged
    truth = {"k": 4.0, "c": 0.3, "x": 1.0, "delay(position)": 0.02}
    errors = {label: abs(result.unknown(label).value / value - 1)
              for label, value in truth.items()}
    assert max(errors.values()) < 1e-3, errors          # 3e-4 (the delay, 6 us)
    assert max(errors.values()) > 1e-5, errors          # the interpolation is there
    assert result.n_residuals == 10 * 41 * 3 - 2 * 4    # the delay's 0.1 s at both ends
    assert result.dof == result.n_residuals - 4


def test_noisy_data_recovers_the_truth_within_its_intervals(tmp_path):
    """Noisy data, grid steps of two samples of the coarsest output (so the
    residuals are samples, not interpolated, and the statistics honest):
    every unknown within 3 standard deviations of the truth."""
    forced_data(tmp_path, noise=0.01, seed=5, nstop=25)
    result = fit_project(fit_file(tmp_path, nstop=25, k=3.5, c=0.4, x0=1.1, delay=0.0))
    assert result.converged
    for label, value in {"k": 4.0, "c": 0.3, "x": 1.0, "delay(position)": 0.02}.items():
        est = result.unknown(label)
        assert abs(est.value - value) < 3 * est.std, (label, est.value, est.std)


def test_the_residual_file_holds_the_grid(tmp_path):
    """The reported residuals are the grid's: times tau + d, an unused output
    on the grid too, and they read back from the residual file."""
    from qfit import api
    from qfit.io.residuals import read_residuals, write_residuals

    forced_data(tmp_path, noise=0.01, seed=1)
    path = fit_file(tmp_path, use_a="n", k=3.8)
    result = fit_project(path)
    problem = api.load_problem(path)
    delay = result.unknown("delay(position)").value
    position, speed, acceleration = result.residuals
    assert not acceleration.used and len(acceleration.time) == 10 * 51
    np.testing.assert_allclose(position.time - delay, problem.residual_sets[0].tau, atol=1e-12)
    assert result.n_residuals == len(position.time) + len(speed.time)
    assert position.weighted @ position.weighted + speed.weighted @ speed.weighted == \
        pytest.approx(result.chi2, rel=1e-12)
    write_residuals(result, tmp_path / "fit.residuals")
    back = read_residuals(tmp_path / "fit.residuals")
    assert [len(r.time) for r in back] == [len(r.time) for r in result.residuals]
    np.testing.assert_allclose(back[0].weighted, position.weighted, rtol=1e-11)


# -- smoothness in the delay -------------------------------------------------------------

def _delay_objective(tmp_path, **changes):
    """(objective(d), its gradient in d from the Jacobian) at nodes on one
    precise simulation, so that residuals at node times are continuous too."""
    from qfit import api
    from qfit.fit.shooting import Shooting
    from qfit.fit.simulation import simulate_horizon

    problem = api.load_problem(fit_file(tmp_path, **changes))
    shooting = Shooting(problem, rtol=1e-11)
    q0 = problem.q_init
    sol = simulate_horizon(problem, problem.s0_init, problem.params(q0), rtol=1e-12, atol=1e-12)
    s = np.asarray(sol.states(problem.nodes, np.zeros(len(problem.nodes), np.int64))).T
    column = problem.delay_column[0]

    def at(d):
        q = q0.copy()
        q[column] = d
        return q

    def objective(d):
        return shooting.evaluate(s, at(d)).objective()

    def gradient(d):
        lin = shooting.linearize(s, at(d))
        r = np.concatenate(lin.residuals)
        return float(r @ np.concatenate(lin.dr_dq)[:, column])

    return objective, gradient


def test_the_gradient_in_the_delay_matches_finite_differences(tmp_path):
    """The observation is interpolated once, at fixed times; the model moves
    with the delay, so the objective is smooth in it: the Jacobian's
    gradient matches central differences, for the 50 Hz output that carries
    the delay here, interpolated at every other grid time (2.5 ms steps), at
    delays that put residuals on the nodes (0, 0.02) and between them."""
    forced_data(tmp_path, noise=0.02, seed=2, dt_x=0.02)
    objective, gradient = _delay_objective(tmp_path, dt_x=0.02, nstop=40, delay=0.0)
    h = 1e-6
    for d in (0.0, 0.013, 0.02, 0.0317, -0.04):
        numeric = (objective(d + h) - objective(d - h)) / (2 * h)
        assert gradient(d) == pytest.approx(numeric, rel=1e-5, abs=1e-6 * abs(numeric) + 1e-3)


def test_the_objective_has_one_minimum_in_the_delay(tmp_path):
    """On noisy 50 Hz data interpolated onto the grid, over +-3 sample periods
    around the truth, the objective has one minimum: no ripple with the
    sample period."""
    forced_data(tmp_path, noise=0.02, seed=2, dt_x=0.02)
    objective, _ = _delay_objective(tmp_path, dt_x=0.02, nstop=40, delay=0.0, use_a="n")
    delays = 0.02 + np.linspace(-0.06, 0.06, 121)
    values = np.array([objective(d) for d in delays])
    minima = np.flatnonzero((values[1:-1] < values[:-2]) & (values[1:-1] < values[2:]))
    assert len(minima) == 1
    assert abs(delays[minima[0] + 1] - 0.02) < 0.004
