"""When a fit stops, and what it says about the point it stops at: the
scale-free convergence test, the noise floor of the objective, the
continuous trajectory at the solution and the warnings (issue 12)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fitkit import fit_project, make_data, oscillator_text
from qfit.fit.checks import ContinuityCheck, fit_warnings
from qfit.fit.unknowns import Unknown

#: the dead-zone oscillator started off the truth; sigma 0.002 is the data's noise
START = dict(k=3.5, c=0.4, sigma=0.002)


@pytest.fixture(scope="module")
def data_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("convergence")
    make_data(folder, oscillator_text(), noise=0.001, seed=1)
    return folder


def fit_with(folder: Path, name: str, **changes) -> Path:
    """A fit project in ``folder``: START with ``changes`` to the template."""
    path = folder / f"{name}.qfp"
    path.write_text(oscillator_text(**{**START, **changes}))
    return path


def estimates(result) -> np.ndarray:
    return np.array([u.value for u in result.unknowns if not u.fixed])


def test_scaling_every_sigma_changes_neither_iterations_nor_estimates(data_folder):
    """All sigmas times 1e-6 ... 1e6: the same iterations, the same estimates
    to 1e-8, the same standard deviations (the variance factor is applied)."""
    reference = fit_project(fit_with(data_folder, "unit"))
    assert reference.converged and reference.iterations >= 3
    for factor in (1e-6, 1e-3, 1e3, 1e6):
        path = fit_with(data_folder, f"scaled{factor:g}", sigma=START["sigma"] * factor,
                        force_sigma=factor)
        result = fit_project(path)
        assert result.status == reference.status == "converged"
        assert result.iterations == reference.iterations, factor
        np.testing.assert_allclose(estimates(result), estimates(reference), rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose([u.std for u in result.unknowns if not u.fixed],
                                   [u.std for u in reference.unknowns if not u.fixed], rtol=1e-6)
        assert result.objective == pytest.approx(reference.objective / factor ** 2, rel=1e-8)


def test_a_loose_integrator_tolerance_ends_converged_at_its_noise_floor(data_folder):
    """At -t 1e-5 the objective's integration error hides the last digits:
    converged (exit 0), saying so.  The estimate carries the integrator's
    bias at that tolerance (0.2 standard deviations here), not more."""
    path = fit_with(data_folder, "loose")
    tight = fit_project(path, rtol=1e-10)
    loose = fit_project(path, rtol=1e-5)
    assert loose.status == "converged_at_noise" and loose.converged
    assert loose.exit_status == 0
    assert loose.message.startswith("converged to the integrator's accuracy")
    std = np.array([u.std for u in tight.unknowns if not u.fixed])
    assert np.all(np.abs(estimates(loose) - estimates(tight)) < 0.5 * std)
    assert tight.status == "converged"


def test_the_continuous_objective_is_the_single_shooting_objective(data_folder):
    """objective_continuous is ½‖r‖² of one trajectory over the horizon: the
    same project with one shooting interval, started at the estimates, has
    that objective before its first step."""
    result = fit_project(fit_with(data_folder, "ms"))
    values = {u.label: u.value for u in result.unknowns}
    single = fit_with(data_folder, "single", n=1, k=values["k"], c=values["c"], d=values["d"],
                      x0=values["x"], delay=values["delay(position)"],
                      offset=values["offset(position)"])
    at_start = fit_project(single, max_iter=0, start="simulation")
    assert at_start.objective == pytest.approx(result.objective_continuous, rel=1e-12)
    assert result.objective_continuous == pytest.approx(result.objective, rel=1e-7)
    assert result.objective_continuous != result.objective   # computed, not copied
    assert result.warnings == ()


def test_open_matching_conditions_are_warned_about(data_folder):
    """Stopped after one step from a coarse start, the nodes are not on one
    trajectory: the continuous objective differs and the fit says so."""
    result = fit_project(fit_with(data_folder, "coarse", k=2.0, c=1.5), max_iter=1)
    assert not result.converged and result.exit_status == 3
    assert math.isfinite(result.objective_continuous)
    text = [w for w in result.warnings if w.startswith("the continuous trajectory")]
    assert len(text) == 1
    assert f"has objective {result.objective_continuous:.10g}, not {result.objective:.10g}" \
        in text[0]
    assert text[0].endswith("the matching conditions are not closed to the integrator's "
                            "accuracy, or the model's solution is too sensitive to its initial "
                            "state to be reproduced")


def test_continuity_allows_the_tolerance_and_the_noise():
    check = ContinuityCheck.of(100.0, 100.0 + 3e-6, tol=1e-6, variance=2.0, noise=None)
    assert check.allowed == 2e-6 and not check.holds and check.warning()
    assert ContinuityCheck.of(100.0, 100.0 + 3e-6, 1e-6, 2.0, noise=1e-6).holds
    failed = ContinuityCheck(1.0, float("nan"), 0.0, failure="step size underflow at t = 3")
    assert not failed.holds
    assert failed.warning() == ("the continuous trajectory from the estimated initial state "
                                "could not be integrated (step size underflow at t = 3); the "
                                ".plot shows the multiple-shooting trajectory")


def _unknown(name, value, init, lower=0.0, upper=10.0, at_bound=False, fixed=False):
    return Unknown("param", name, "-", init, lower, upper, fixed=fixed, value=value,
                   at_bound=at_bound)


def test_each_warning_and_its_threshold():
    quiet = fit_warnings([_unknown("a", 1.0, 2.0)], 1.0, 0.5, (), None)
    assert quiet == ()
    assert fit_warnings([], 1.0, 0.999e-3, (), None)[0].startswith(
        "goodness of fit Q = 0.000999 < 0.001: ")
    assert fit_warnings([], 1.0, 1e-3, (), None) == ()
    assert fit_warnings([], 10.5, None, (), None)[0].startswith(
        "variance factor 10.5 outside [0.1, 10]")
    assert fit_warnings([], 0.099, None, (), None)[0].startswith(
        "variance factor 0.099 outside [0.1, 10]")
    assert fit_warnings([], 10.0, None, (), None) == fit_warnings([], 0.1, None, (), None) == ()
    moved = _unknown("beta", 10.0, 0.6, at_bound=True)
    stayed = _unknown("gamma", 0.0, 0.0, at_bound=True)
    assert fit_warnings([moved, stayed], 1.0, None, (), None) == (
        "beta ended at its upper bound 10, which it did not start at: the optimum may lie "
        "beyond it, or the fit went astray",)
    assert fit_warnings([replace(moved, fixed=True)], 1.0, None, (), None) == ()
    assert fit_warnings([], None, None, (("k", "c"),), None) == (
        "not identifiable from the data together: k, c",)


def test_sensitivities_that_are_not_finite_make_a_failed_trial(data_folder, monkeypatch):
    """A point where the integration succeeds but its sensitivities are not
    finite is a trial the search shortens the step from, not a crash in the
    linear algebra of the next step."""
    from qfit import api
    from qfit.errors import IntegrationError
    from qfit.fit import shooting as shooting_module
    from qfit.fit.shooting import Shooting

    problem = api.load_problem(fit_with(data_folder, "nan"))
    shooting = Shooting(problem)
    s = np.tile(problem.s0_init, (len(problem.nodes), 1))
    honest = shooting_module.integrate_intervals

    def poisoned(*args, **options):
        solution = honest(*args, **options)
        if options.get("sensitivities"):
            solution.Gx_end[0, 0, -1] = np.nan
        return solution

    monkeypatch.setattr(shooting_module, "integrate_intervals", poisoned)
    with pytest.raises(IntegrationError, match="^the sensitivities of the model are not "
                                               "finite here$"):
        shooting.linearize(s, problem.q_init)
    assert np.isfinite(shooting.evaluate(s, problem.q_init).objective())


def test_a_trial_far_costlier_than_the_iterate_fails_fast(data_folder):
    """After a linearization, a point may cost 50 times its steps per interval
    (at least 10,000): a stiff trial (k = 1e11) fails instead of grinding."""
    from qfit import api
    from qfit.errors import IntegrationError
    from qfit.fit.shooting import MIN_STEP_BUDGET, STEP_BUDGET_FACTOR, Shooting

    problem = api.load_problem(fit_with(data_folder, "budget"))
    shooting = Shooting(problem)
    s = np.tile(problem.s0_init, (len(problem.nodes), 1))
    shooting.linearize(s, problem.q_init)
    solution = shooting.last_solution
    steps = int(solution.steps_per_trajectory.max())
    assert shooting.step_budget == max(MIN_STEP_BUDGET, STEP_BUDGET_FACTOR * steps)
    stiff = problem.q_init.copy()
    stiff[problem.labels.index("k") - problem.n_s0_free] = 1e11
    with pytest.raises(IntegrationError,
                       match=f"more than max_steps = {shooting.step_budget} steps"):
        shooting.evaluate(s, stiff)


ROOT_DECAY = '''\
import numpy as np
from qfit import Model


class RootDecay(Model):
    """c' = -k c^1.5: not defined (NaN) for c < 0."""
    states = ("c",)
    params = ("k",)
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        return [-p[0] * np.power(x[0], 1.5)]

    def output(self, t, x, p, u):
        return [x[0]]
'''

ROOT_PROJECT = """\
model = models/root.py:RootDecay
timing: 1
  0 40 20
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - 0 1 2 inf 1 y
params: 1
  0 k - 0.01 {k} 10 inf 1 n
outputs: 1
  0 z_c - data/c.txt n 0.1 0.02 0 y
geometry: 1
  0 0 0 0 y 0 0 0 y
"""


def test_a_data_start_the_model_cannot_integrate_falls_back_to_the_simulation(tmp_path):
    """Nodes smoothed from noisy data near 0 go negative, where c^1.5 is NaN:
    the fit starts again from the simulated nodes and converges."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "root.py").write_text(ROOT_DECAY)
    make_data(tmp_path, ROOT_PROJECT.format(k=1.0), noise=0.02, seed=4)
    (tmp_path / "fit.qfp").write_text(ROOT_PROJECT.format(k=0.5))
    from qfit import api
    from qfit.errors import IntegrationError
    from qfit.fit.shooting import Shooting
    from qfit.fit.start import start_nodes

    problem = api.load_problem(tmp_path / "fit.qfp")
    nodes = start_nodes(problem, problem.q_init, 1e-8, 1e-8, "data")
    assert nodes[:, 0].min() < 0.0          # the case: the data start leaves c >= 0
    with pytest.raises(IntegrationError):
        Shooting(problem).linearize(nodes, problem.q_init)
    result = fit_project(tmp_path / "fit.qfp")
    assert result.converged
    assert result.unknown("k").value == pytest.approx(1.0, abs=3 * result.unknown("k").std)


def test_the_start_delay_does_not_choose_the_residual_samples(data_folder):
    """With nstop > 0 the samples are chosen with the centre of a free delay's
    range, so fits from other start delays minimise the same objective."""
    from qfit import api

    taus = []
    for delay in (-0.05, 0.0, 0.07):
        problem = api.load_problem(fit_with(data_folder, f"nstop{delay:g}", nstop=7,
                                            delay=delay))
        taus.append([rs.tau for rs in problem.fitted_sets])
        assert len(taus[-1][0]) > 7 * 10 - 5
    for other in taus[1:]:
        np.testing.assert_array_equal(other[0], taus[0][0])
    fixed = api.load_problem(fit_with(data_folder, "fixed_delay", nstop=7, delay=0.05,
                                      fix_delay="y"))
    assert not np.array_equal(fixed.fitted_sets[0].tau, taus[0][0])   # a fixed delay shifts them
