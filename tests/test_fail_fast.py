"""Fail fast and say why (issue 14 item 4, issue 13 item 1): a model that
is not finite, stiff or blows up stops with a message that names the model,
the interval, the time and the values; the step limit follows the
tolerance; --time-limit ends a fit like the iteration limit; numpy's
floating-point warnings from model code become one qfit warning per line.

Every command-line case runs in a subprocess with a timeout, so a hang
fails the test instead of stalling the suite."""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from fitkit import copy_models, make_data, model_class
from qfit.errors import EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, IntegrationError
from qfit.integrate import IntegrationStatus, SampledControl, integrate
from qfit.integrate.control import step_limit
from qfit.integrate.model_warnings import watch_model_warnings
from qfit.integrate.rkf45 import BatchRHS, rk_step
from qfit.integrate.status import TrajectoryError
from qfit.models.base import Model

#: seconds after which a command-line case counts as hung
HANG = 120

PROJECT = """\
model = models/{model}
timing: 1
  0 10 10
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - 0 1 2 inf 1 y
params: 1
  0 k - 0.01 {k} 1e8 inf 1 n
outputs: 1
  0 z_c - data/z_c.txt n 0.1 0.01 0 y
"""


def qfit(*args, cwd):
    return subprocess.run([sys.executable, "-m", "qfit", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=HANG)


@pytest.fixture
def folder(tmp_path):
    """A folder with the test models and decay data z_c = exp(-t) on [0, 10]."""
    copy_models(tmp_path)
    make_data(tmp_path, PROJECT.format(model="decay.py:Decay", k=1.0))
    return tmp_path


def fit_project(folder, model, k, name="fit.qfp"):
    (folder / name).write_text(PROJECT.format(model=model, k=k))
    return name


def col(*values):
    return np.array(values, dtype=float)[:, None]


# -- not finite ----------------------------------------------------------------------
def test_a_rhs_that_turns_nan_stops_the_fit_naming_interval_model_and_values(folder):
    """NaN for t > 6: the start simulation reports the intervals it cannot
    integrate (their end nodes restart from their start nodes, so node 8 is
    node 7's c(6)), and the fit stops at the first interval that starts in the
    NaN region, with the model, its file, the time, the state, the parameter
    and the rhs values: exit 2."""
    out = qfit(fit_project(folder, "failing.py:NanLate", 1.0), "-o", "out", cwd=folder)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    lines = out.stderr.splitlines()
    assert lines[-4:] == [
        "qfit: error: shooting interval 8 of 10 (t = 7 .. 8) at t = 7: rhs() of model NanLate "
        "(models/failing.py) returned NaN in c' at this point of the trajectory, so no step "
        "can leave it; check the model and the parameter values there",
        "  at t = 7: states c = 0.00247874",      # c(6) = exp(-6), at the start's tolerance
        "  parameters k = 1",
        "  rhs c' = nan"]
    started = [line for line in lines if "the start simulation cannot integrate" in line]
    assert len(started) == 1, out.stderr       # once, though the data start falls back
    assert started[0].startswith(
        "qfit: the start simulation cannot integrate 4 of 10 shooting intervals (7, 8, 9, "
        "10), whose end nodes start from their start nodes; the first, shooting interval 7 of "
        "10 (t = 6 .. 7), at t = 6: rhs() of model NanLate (models/failing.py) returns NaN "
        "in c' within every step from here, down to a step of ")
    assert "Traceback" not in out.stderr and "RuntimeWarning" not in out.stderr


def test_an_inf_rhs_warns_once_at_the_model_line_and_stops_at_the_interval(folder):
    """log|t - 5| is -inf at the node t = 5: one warning naming the model's
    line (numpy's division by zero), then the error of interval 6; no raw
    RuntimeWarning, no qfit source path."""
    out = qfit(fit_project(folder, "failing.py:LogPole", 1.0), cwd=folder)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    lines = out.stderr.splitlines()
    warned = [line for line in lines if line.startswith("qfit: warning:")]
    assert len(warned) == 1 and warned[0].startswith(
        "qfit: warning: models/failing.py:105: division by zero in rhs() of model LogPole at ")
    assert ("qfit: error: shooting interval 6 of 10 (t = 5 .. 6) at t = 5: rhs() of model "
            "LogPole (models/failing.py) returned inf in c' at this point of the trajectory, "
            "so no step can leave it") in out.stderr
    assert "RuntimeWarning" not in out.stderr and "qfit/" not in out.stderr


def test_a_blow_up_stops_the_simulation_without_numpy_warnings(folder):
    """c = 1 / (1 - t/2) from c(0) = 1.  (A fit from the data's nodes need not
    fail: no interval of one time unit reaches the blow-up.)"""
    out = qfit("simulate", fit_project(folder, "failing.py:BlowUp", 0.5), "-o", "sim",
               cwd=folder)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert out.stderr.startswith("qfit: error: the simulation over the horizon (t = 0 .. 10) "
                                 "at t = 1.99999999")
    assert (": the step size has stayed below h_min = 1e-11 (1e-12 of the interval) for 30 "
            "steps: the solution is near a singularity (it may blow up here, |c| = ") in out.stderr
    assert "RuntimeWarning" not in out.stderr and "warning" not in out.stderr


def test_the_nan_past_t6_trajectory_stops_at_6_within_few_attempts():
    NanLate = model_class("failing", "NanLate")

    with pytest.raises(TrajectoryError) as info:
        integrate(NanLate(), [0.0], [10.0], col(1.0), col(1.0))
    err = info.value
    assert err.status is IntegrationStatus.NOT_FINITE and err.exit_status == EXIT_BAD_INPUT
    assert 6 - 1e-10 < err.time <= 6.0
    text = str(err)
    assert "returns NaN in c' within every step from here, down to a step of" in text
    assert "  parameters k = 1\n  rhs c' = nan" in text
    assert text.splitlines()[1].startswith("  at t = 6.0000000000")   # the NaN stage, past 6


def test_a_line_search_into_the_nan_region_shortens_the_step_and_converges(tmp_path):
    """rhs() is NaN for k < 0.8; from k = 4 the Gauss-Newton step lands there,
    the trial fails, the step is shortened and the fit converges to k = 1."""
    from qfit import api

    copy_models(tmp_path)
    text = PROJECT.replace("0 10 10", "0 4 4")
    make_data(tmp_path, text.format(model="decay.py:Decay", k=1.0))
    (tmp_path / "fit.qfp").write_text(text.format(model="failing.py:NanBelow", k=4.0))
    seen = []
    result = api.fit(api.load_problem(tmp_path / "fit.qfp"), on_iteration=seen.append)
    assert result.converged
    assert result.unknown("k").value == pytest.approx(1.0, abs=1e-6)
    assert sum(info.failed_trials for info in seen) >= 1
    assert seen[1].step_length < 1.0


def test_a_start_in_the_nan_region_is_bad_input(folder):
    out = qfit(fit_project(folder, "failing.py:NanBelow", 0.5), cwd=folder)
    assert out.returncode == EXIT_BAD_INPUT
    assert out.stderr == ("qfit: error: model NanBelow: rhs() is not finite at the start "
                          "(t = 0, the initial values) in c\n")


def test_a_nan_trial_stage_is_a_rejected_step_not_a_failure():
    """c' = -k c is NaN for c < 0, which the solution never reaches but the
    stages of long steps do, once c is far below atol: those steps are
    rejected and the integration ends where it should."""
    DomainDecay = model_class("failing", "DomainDecay")

    class Counting(DomainDecay):
        negative = 0

        def rhs(self, t, x, p, u):
            Counting.negative += int((x[0] < 0).sum())
            return super().rhs(t, x, p, u)

    sol = integrate(Counting(), [0.0], [30.0], col(1.0), col(1.0), rtol=1e-3, atol=1e-3)
    assert Counting.negative > 0 and sol.n_attempts > sol.n_steps
    assert abs(sol.x_end[0, 0] - math.exp(-30)) < 1e-6


class MasksNaN(Model):
    """rhs NaN at t = 0.25 exactly, and 0 for a NaN state: a NaN of stage 2
    (zero weight in the solution) that the later stages would hide."""

    states = ("c",)
    params = ("k",)
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        f = np.where(np.isnan(x[0]), 0.0, -p[0] * x[0])
        return [np.where(t == 0.25, np.nan, f)]

    def output(self, t, x, p, u):
        return [x[0]]


@pytest.mark.parametrize("directions", [False, True])
def test_a_step_with_a_nan_stage_is_marked_even_when_later_stages_hide_it(directions):
    model = MasksNaN()
    p = np.array([[1.0, 1.0]])
    E = np.eye(1) if directions else None
    rhs = BatchRHS(model, None, p, E)
    cols = np.arange(2)
    t, h, x = np.zeros(2), np.array([1.0, 0.4]), np.ones((1, 2))   # stage 2 at 0.25, 0.1
    k1 = model.eval_rhs(t, x, p, np.zeros((0, 2)))
    D = KD1 = None
    if directions:
        D = np.zeros((1, 1, 2))             # the direction of k, D(0) = 0
        k1, KD1 = rhs(cols, t, x, D, None)
    x5, _, est, _, _ = rk_step(rhs, cols, t, h, x, k1, D, KD1, None)
    assert np.isfinite(x5).all()            # the solution alone would not show it
    assert np.isnan(est[0, 0]) and np.isfinite(est[0, 1])


# -- stiff, blow-up, step limit --------------------------------------------------------
def test_a_stiff_model_stops_with_a_message_that_says_so(folder):
    """eigenvalue -1e6: the step is held at RKF4(5)'s stability bound; the fit
    stops with exit 2, says the model looks stiff and names the option that
    integrates it (tests/test_integrator_choice.py: it does)."""
    out = qfit(fit_project(folder, "failing.py:StiffDecay", 1e6), cwd=folder)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    error = [line for line in out.stderr.splitlines() if line.startswith("qfit: error:")]
    assert len(error) == 1 and error[0].startswith("qfit: error: shooting interval 1 of 10 "
                                                    "(t = 0 .. 1) at t = ")
    assert ": the model looks stiff here: for 15 steps the step size " in error[0]
    assert "a rate |lambda| ~ 1e+06 per time unit" in error[0]
    assert ("more than max_steps = 100000 steps allow. integrate it with the implicit method: "
            "'integrator = auto' (or rodas) in the project, or --integrator auto") in error[0]
    assert "  parameters k = 1e+06" in out.stderr
    # and the option it names integrates the model (k runs to where the data,
    # exp(-t), are explained least badly: no stiffness message on the way)
    auto = qfit(fit_project(folder, "failing.py:StiffDecay", 1e6), "--integrator", "auto", "-q",
                cwd=folder)
    assert auto.returncode in (0, 3), auto.stderr
    assert "stiff" not in auto.stderr


def test_stiffness_is_found_early_and_a_mildly_stiff_problem_is_solved():
    StiffDecay = model_class("failing", "StiffDecay")

    with pytest.raises(TrajectoryError) as info:
        integrate(StiffDecay(), [0.0], [1.0], col(1.0), col(1e6))
    assert info.value.status is IntegrationStatus.STIFF
    assert info.value.time < 1e-3          # a few hundred steps of 3.7e-6
    k = 1e4      # 2,700 steps at the stability bound: within the limit, so solved
    sol = integrate(StiffDecay(), [0.0], [1.0], col(1.0), col(k))
    exact = (k * k * math.cos(1) + k * math.sin(1) + math.exp(-k)) / (k * k + 1)
    assert sol.x_end[0, 0] == pytest.approx(exact, rel=1e-7)
    assert sol.n_steps > 2000


def test_a_blow_up_stops_as_a_step_size_collapse():
    BlowUp = model_class("failing", "BlowUp")

    with pytest.raises(TrajectoryError) as info:
        integrate(BlowUp(), [0.0], [2.0], col(1.0), col(1.0))
    err = info.value
    assert err.status is IntegrationStatus.STEP_COLLAPSE and abs(err.time - 1.0) < 1e-6
    assert ("the step size has stayed below h_min = 2e-12 (1e-12 of the interval) for 30 "
            "steps: the solution is near a singularity (it may blow up here, |c| = ") in str(err)


def test_the_step_limit_says_what_a_user_can_do():
    StiffDecay = model_class("failing", "StiffDecay")

    with pytest.raises(TrajectoryError) as info:
        integrate(StiffDecay(), [0.0], [10.0], col(1.0), col(1.0), max_steps=5)
    text = str(info.value)
    assert info.value.status is IntegrationStatus.MAX_STEPS
    assert ("more than max_steps = 5 steps (the limit for this interval at this tolerance); "
            "loosen the tolerance (-t), check the model for stiffness or a blow-up, or use "
            "shorter shooting intervals (more nodes in the timing block)") in text
    assert "raise max_steps" not in text and "\n  parameters k = 1" in text


def test_the_step_limit_follows_the_tolerance_and_the_kinks():
    assert step_limit(1e-8) == 100_000
    assert step_limit(1e-14) == math.ceil(1e5 * 10 ** 1.2) == 1_584_894
    assert step_limit(1e-6) == 39_811 and step_limit(1e-4) == step_limit(1e-2) == 20_000
    assert step_limit(1e-300) == step_limit(1e-14) and step_limit(1.0) == 20_000
    assert step_limit(1e-6, atol=1e-10) == step_limit(1e-10)
    assert step_limit(1e-8, intervals=7) == 700_000
    DrivenDecay = model_class("decay", "DrivenDecay")

    # 201 samples: 199 kinks inside (0, 2), every one ends a step
    control = SampledControl([(np.sin(np.arange(201) / 10.0), 0.01)])
    sol = integrate(DrivenDecay(), [0.0], [2.0], col(1.0), col(1.0, 1.0), control=control,
                    max_steps=10)
    assert sol.n_attempts > 199
    # samples at 0, 0.5 and 1: two kinks inside (0, 2), 8 steps more
    control = SampledControl([(np.array([0.0, 1.0, 0.0]), 0.5)])
    with pytest.raises(TrajectoryError, match="more than max_steps = 18 steps"):
        integrate(DrivenDecay(), [0.0], [2.0], col(1.0), col(1.0, 1.0), control=control,
                  max_steps=10, rtol=1e-12, atol=1e-12)


def test_trajectory_errors_are_bad_input_and_can_be_renamed():
    err = TrajectoryError(IntegrationStatus.MAX_STEPS, 3, 1.5, "the reason")
    assert isinstance(err, IntegrationError) and err.exit_status == EXIT_BAD_INPUT
    assert str(err) == "trajectory 3 at t = 1.5: the reason"
    named = err.named("shooting interval 4 of 9 (t = 3 .. 4)")
    assert str(named) == "shooting interval 4 of 9 (t = 3 .. 4) at t = 1.5: the reason"
    assert (named.trajectory, named.time, named.status) == (3, 1.5, IntegrationStatus.MAX_STEPS)


# -- time limit ----------------------------------------------------------------------
def test_a_time_limit_ends_the_fit_as_the_iteration_limit_does(folder):
    name = fit_project(folder, "decay.py:Decay", 0.3)
    out = qfit(name, "-o", "out", "--time-limit", "1e-9", cwd=folder)
    assert out.returncode == EXIT_NOT_CONVERGED, out.stderr
    message = ("not converged: the time limit (--time-limit) ran out; the results are those "
               "of the last iterate (raise the limit, or go on from them with -c)")
    assert f"qfit: {message}\n" in out.stderr
    summary = (folder / "out" / "fit.yaml").read_text()
    assert "status: time_limit\n" in summary and "converged: false\n" in summary
    assert "time_limit: 1.0e-09" in summary
    assert "qfit.options.time_limit = 1e-09;" in (folder / "out" / "fit.m").read_text()
    for bad in ("0", "-1", "inf", "nan"):
        out = qfit(name, "--time-limit", bad, cwd=folder)
        assert out.returncode == EXIT_BAD_INPUT
        assert out.stderr.startswith("qfit: error: --time-limit must be a number of seconds > 0")


def test_a_time_limit_inside_a_line_search_returns_the_last_iterate(tmp_path, monkeypatch):
    """A clock that ticks once per look: the deadline passes after the first
    trial point of the first search (which fails in the NaN region), so the
    fit ends there, at its start, with status time_limit."""
    from qfit import api
    from qfit.fit import gauss_newton, linesearch

    copy_models(tmp_path)
    text = PROJECT.replace("0 10 10", "0 4 4")
    make_data(tmp_path, text.format(model="decay.py:Decay", k=1.0))
    (tmp_path / "fit.qfp").write_text(text.format(model="failing.py:NanBelow", k=4.0))
    ticks = iter(range(1, 1000))

    class Clock:
        @staticmethod
        def monotonic():
            return float(next(ticks))

    monkeypatch.setattr(gauss_newton, "time", Clock)
    monkeypatch.setattr(linesearch, "time", Clock)
    seen = []
    result = api.fit(api.load_problem(tmp_path / "fit.qfp"),
                     api.FitOptions(time_limit=1.5, started=0.0), on_iteration=seen.append)
    assert result.status == "time_limit" and not result.converged
    assert result.iterations == 0 and result.unknown("k").value == 4.0
    assert result.exit_status == EXIT_NOT_CONVERGED


# -- floating-point warnings --------------------------------------------------------
def test_floating_point_warnings_of_model_code_are_one_qfit_warning_per_line(tmp_path):
    """np.exp overflows in the model's gate for t < 0.15: one warning line
    naming the file, line, model and time, then the fit goes on."""
    copy_models(tmp_path)
    make_data(tmp_path, PROJECT.format(model="failing.py:SwitchedOn", k=1.0))
    out = qfit(fit_project(tmp_path, "failing.py:SwitchedOn", 0.5), "-o", "out",
               cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stderr.splitlines()
    ours = [i for i, line in enumerate(lines)
            if line.startswith("qfit: warning: models/failing.py")]
    assert len(ours) == 1
    assert lines[ours[0]].startswith(
        "qfit: warning: models/failing.py:74: overflow in rhs() of model SwitchedOn at t = ")
    assert lines[ours[0]].endswith("(numpy floating-point warning; later ones from this line "
                                   "are not shown)")
    assert lines[ours[0] + 1] == "    gate = 1.0 / (1.0 + np.exp(-2000.0 * (t - 0.5)))"
    assert "RuntimeWarning" not in out.stderr


def test_floating_point_warnings_go_through_logging_once_per_line():
    SwitchedOn = model_class("failing", "SwitchedOn")

    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("qfit.model")
    logger.addHandler(handler)
    level = logger.level
    logger.setLevel(logging.WARNING)   # whatever an earlier in-process qfit -q set
    try:
        with warnings.catch_warnings(record=True) as caught, watch_model_warnings(fresh=True):
            warnings.simplefilter("always")
            for _ in range(2):
                sol = integrate(SwitchedOn(), [0.0], [1.0], col(1.0), col(1.0))
                sol.outputs(np.linspace(0, 1, 11), np.zeros(11, int))
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    assert [r.levelno for r in records] == [logging.WARNING]
    assert records[0].getMessage().startswith("%s:74: overflow in rhs() of model SwitchedOn "
                                              "at t = 0 " % _shown_path(SwitchedOn))
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]


def _shown_path(model_class) -> str:
    import inspect
    import os

    path = inspect.getsourcefile(model_class)
    relative = os.path.relpath(path)
    return path if relative.startswith("..") else relative
