"""Joint projects: several experiments with shared and local unknowns in one fit."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from fitkit import fit_project, run_qfit
from jointkit import EXPERIMENTS, PAIR, TRUTH, make_experiments


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    return make_experiments(tmp_path_factory.mktemp("joint"))


@pytest.fixture(scope="module")
def joint_fit(experiments):
    return fit_project(experiments, kkt_tol=1e-8, rtol=1e-10)


def test_the_joint_fit_recovers_the_truth_within_three_sigma(joint_fit):
    result = joint_fit
    assert result.converged
    truth = dict(TRUTH)
    for name in PAIR:
        T, c0, b, o, _ = EXPERIMENTS[name]
        truth.update({f"b[{name}]": b, f"c[{name}]": c0, f"offset(z_c)[{name}]": o})
    for label, value in truth.items():
        u = result.unknown(label)
        assert abs(u.value - value) < 3 * u.std, (label, u.value, value, u.std)
    assert [u.label for u in result.unknowns if not u.fixed] == [
        "k", "a", "b[one]", "c[one]", "offset(z_c)[one]", "b[two]", "c[two]",
        "offset(z_c)[two]"]


def test_shared_parameters_are_better_determined_than_by_either_experiment(experiments,
                                                                           joint_fit):
    alone = {name: fit_project(experiments.parent / name / "fit.qfp", kkt_tol=1e-8,
                               rtol=1e-10) for name in PAIR}
    for label in TRUTH:
        joint_std = joint_fit.unknown(label).std
        for name, result in alone.items():
            assert joint_std < result.unknown(label).std, (label, name)


def test_one_experiment_gives_the_single_project_result(tmp_path):
    """A joint file with one experiment whose rows are the experiment's own:
    the very fit of the experiment alone."""
    joint = make_experiments(tmp_path, names=("two",))
    text = joint.read_text().replace("0 k 1/s 0.01 1 10 inf 1 n\n  1 a - -5 0.3 5 inf 1 n",
                                     "0 k 1/s 0.01 1.0 10 inf 1 n\n  1 b - 0 1.0 10 inf 1 n\n"
                                     "  2 a - -5 0.3 5 inf 1 n").replace("params: 2", "params: 3")
    joint.write_text(text)
    single = fit_project(tmp_path / "two" / "fit.qfp")
    together = fit_project(joint)
    assert together.iterations == single.iterations
    assert math.isclose(together.objective, single.objective, rel_tol=1e-10)
    for u in single.unknowns:
        label = u.label if u.kind == "param" else f"{u.label}[two]"
        v = together.unknown(label)
        assert math.isclose(v.value, u.value, rel_tol=1e-10, abs_tol=1e-14), label
        if u.fixed:
            continue
        assert math.isclose(v.std, u.std, rel_tol=1e-8), label


def test_result_files_per_experiment_and_byte_identical_reruns(experiments, tmp_path):
    out = tmp_path / "out"
    first = run_qfit(experiments, "-q", "-o", out)
    assert first.returncode == 0, first.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["joint.m", "joint.one.plot", "joint.residuals", "joint.restart.json",
                     "joint.two.plot", "joint.yaml"]
    texts = {p.name: p.read_bytes() for p in out.iterdir()}
    assert run_qfit(experiments, "-q", "-o", out).returncode == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == texts
    from qfit.io.summary import read_summary

    data = read_summary(out / "joint.yaml")
    assert data["experiments"]["two"]["unknowns"] == [
        "k", "a", "b[two]", "c[two]", "delay(z_c)[two]", "offset(z_c)[two]"]
    assert data["experiments"]["one"]["project"] == "one/fit.qfp"
    assert set(data["params"]) == {"k", "a", "b[one]", "b[two]"}
    assert set(data["outputs"]) == {"z_c[one]", "z_c[two]"}
    plot = np.loadtxt(out / "joint.two.plot")
    assert plot[0, 0] == 0.0 and plot[-1, 0] == 3.0   # on the experiment's own clock
    # a warm start from the joint restart file is at the solution at once
    again = run_qfit(experiments, "-c", "-o", out)
    assert again.returncode == 0, again.stderr
    assert "\n   0 " in again.stdout and "\n   1 " not in again.stdout


def _joint_error(tmp_path, experiments, text):
    shutil.copytree(experiments.parent, tmp_path / "j", dirs_exist_ok=True)
    (tmp_path / "j" / "bad.qfp").write_text(text)
    out = run_qfit("check", tmp_path / "j" / "bad.qfp")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    return out.stderr.splitlines()[0]


HEAD = "model = models/decay.py:ForcedDecay\nparams: 0\nexperiments: 2\n"


@pytest.mark.parametrize("rows, message", [
    ("  0 one one/fit.qfp\n  1 one two/fit.qfp\n",
     "bad.qfp:5:5: experiment name 'one' is used twice (first as experiment 0)"),
    ("  0 one one/fit.qfp\n  1 two one/fit.qfp\n",
     "bad.qfp:5:9: experiment 'two' lists the file 'one/fit.qfp' of experiment 'one' again"),
    ("  0 one one/fit.qfp\n  1 two three/fit.qfp\n",
     "bad.qfp:5:9: experiment file 'three/fit.qfp' of experiment 'two' not found (paths are "
     "relative to the joint file)"),
    ("  0 one one/fit.qfp\n  1 two[x] two/fit.qfp\n",
     "bad.qfp:5:5: experiment name 'two[x]' may hold only letters, digits and _ + - (it "
     "becomes part of labels such as c_roll[coast] and of file names such as "
     "joint.coast.plot)"),
    ("  0 one one/fit.qfp\n  1 .. two/fit.qfp\n",
     "bad.qfp:5:5: experiment name '..' may hold only letters, digits and _ + - (it "
     "becomes part of labels such as c_roll[coast] and of file names such as "
     "joint.coast.plot)"),
    ("  0 one one/fit.qfp\n  1 two two\n",
     "bad.qfp:5:9: experiment file 'two' of experiment 'two' is a folder; name the project "
     "file in it"),
    ("  0 one one/fit.qfp\n  1 two bad.qfp\n",
     "bad.qfp:5:9: experiment 'two': 'bad.qfp' is a joint project that lists this one (or "
     "itself): list single projects here"),
])
def test_bad_experiment_rows_are_errors_at_their_line(tmp_path, experiments, rows, message):
    assert _joint_error(tmp_path, experiments, HEAD + rows).endswith(message)


def test_an_experiment_with_another_model_is_an_error_at_its_line(tmp_path, experiments):
    text = HEAD.replace("models/decay.py:ForcedDecay", "models/decay.py:DrivenDecay")
    line = _joint_error(tmp_path, experiments, text + "  0 one one/fit.qfp\n  1 two two/fit.qfp\n")
    assert line.endswith("bad.qfp:4:9: experiment 'one' uses model "
                         "'../models/decay.py:ForcedDecay' but the joint project's model is "
                         "'models/decay.py:DrivenDecay'; all experiments share one model")


def test_blocks_of_an_experiment_in_the_joint_file_are_errors(tmp_path, experiments):
    line = _joint_error(tmp_path, experiments, HEAD + "  0 one one/fit.qfp\n  1 two two/fit.qfp\n"
                        "timing: 1\n  0 4 4\n")
    assert "bad.qfp:6:1: block 'timing:' does not belong in a joint project" in line


def test_a_shared_parameter_the_model_lacks_is_an_error_at_its_row(tmp_path, experiments):
    text = ("model = models/decay.py:ForcedDecay\nexperiments: 1\n  0 one one/fit.qfp\n"
            "params: 1\n  0 kk 1/s 0 1 10 inf 1 n\n")
    line = _joint_error(tmp_path, experiments, text)
    assert line.endswith("bad.qfp:5:5: shared parameter 'kk' is not a parameter of model "
                         "ForcedDecay; did you mean 'k'?")


def test_deps_lists_every_experiment_file_and_data_file(experiments):
    out = run_qfit("deps", "joint.qfp", cwd=experiments.parent)
    assert out.returncode == 0, out.stderr
    assert out.stdout == (
        "joint.m joint.one.plot joint.two.plot joint.yaml joint.residuals: joint.qfp \\\n"
        " models/decay.py one/fit.qfp one/u.txt one/z.txt two/fit.qfp two/u.txt \\\n"
        " two/z.txt\n")


def test_simulate_eig_and_plot_work_per_experiment(experiments, tmp_path):
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    project = folder / "joint.qfp"
    sim = run_qfit("simulate", project, "--write-measurements", tmp_path / "data", "-q")
    assert sim.returncode == 0, sim.stderr
    for name in PAIR:
        T = EXPERIMENTS[name][0]
        table = np.loadtxt(folder / f"joint.{name}.sim.plot")
        assert table[-1, 0] == T
        assert len((tmp_path / "data" / name / "z.txt").read_text().split()) == 50 * T + 1
    assert run_qfit(project, "-q").returncode == 0
    eig = run_qfit("eig", project, "--from-fit", "--times", "3")
    assert eig.returncode == 0, eig.stderr
    from qfit.io.eigfile import read_eigenvalues

    for name in PAIR:   # lambda = -k, the shared estimate
        values = read_eigenvalues(folder / f"joint.{name}.eig.yaml")
        assert np.allclose(values["eigenvalues"].real, -TRUTH["k"], rtol=1e-2)
    plot = run_qfit("plot", project)
    assert plot.returncode == 0, plot.stderr
    for name in PAIR:
        assert (folder / f"joint.{name}.outputs-1.png").stat().st_size > 0
        assert (folder / f"joint.{name}.residuals-1.png").stat().st_size > 0


def test_batch_fits_a_joint_project_as_qfit_does(experiments, tmp_path):
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    assert run_qfit(folder / "joint.qfp", "-q", "-o", tmp_path / "alone").returncode == 0
    out = run_qfit("batch", folder / "joint.qfp", "-j", "1", "-o", tmp_path / "batch")
    assert out.returncode == 0, out.stderr
    for name in ("joint.yaml", "joint.one.plot", "joint.two.plot"):
        assert (tmp_path / "batch" / name).read_bytes() == (tmp_path / "alone" / name).read_bytes()
    again = run_qfit("batch", folder / "joint.qfp", "-j", "1", "-o", tmp_path / "batch")
    assert "1 up to date" in again.stdout


@pytest.mark.slow
def test_profile_and_multistart_take_a_joint_project(experiments, tmp_path):
    """The shared rate's profile interval is its linearised one (the model is
    nearly linear in it), and a multistart finds the joint optimum."""
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    project = folder / "joint.qfp"
    out = run_qfit("profile", project, "--unknowns", "k", "--points", "3", "-j", "1", "-q")
    assert out.returncode == 0, out.stderr
    from qfit.io.summary import read_summary
    import yaml

    profile = yaml.safe_load((folder / "joint.profile.yaml").read_text())
    entry = profile["unknowns"]["k"]
    fitted = read_summary(folder / "joint.yaml")["params"]["k"]
    low, high = entry["profile_interval"]
    assert low == pytest.approx(fitted["ci"][0], rel=1e-3)
    assert high == pytest.approx(fitted["ci"][1], rel=1e-3)
    multi = run_qfit("multistart", project, "-n", "3", "-j", "1", "-q")
    assert multi.returncode == 0, multi.stderr
    best = read_summary(folder / "joint.yaml")
    assert best["multistart"]["n_starts"] == 3
    assert best["params"]["k"]["value"] == pytest.approx(fitted["value"], rel=1e-6)


def test_three_experiments_are_linked_and_recovered(tmp_path):
    """The links of the chain hold for every experiment after the first:
    each starts from its own initial state."""
    result = fit_project(make_experiments(tmp_path, names=("one", "two", "three")),
                         kkt_tol=1e-8, rtol=1e-10)
    assert result.converged
    truth = dict(TRUTH)
    for name in ("one", "two", "three"):
        _, c0, b, o, _ = EXPERIMENTS[name]
        truth.update({f"b[{name}]": b, f"c[{name}]": c0, f"offset(z_c)[{name}]": o})
    for label, value in truth.items():
        u = result.unknown(label)
        assert abs(u.value - value) < 3 * u.std, (label, u.value, value, u.std)


def test_every_experiment_starts_from_its_own_data(experiments):
    """A fit of an experiment alone starts an observed initial state from the
    smoothed data at t = 0; in the joint fit each experiment's does too (its
    project's init is 1.2 times the truth)."""
    from qfit import api

    problem = api.load_problem(experiments)
    nodes = problem.start_nodes(problem.q_init, 1e-8, 1e-8, "data")
    q = problem.with_start_states(nodes, problem.q_init)
    column = problem.labels.index("c[two]") - problem.n_s0_free
    assert problem.q_init[column] == pytest.approx(1.2 * EXPERIMENTS["two"][1])
    assert q[column] == pytest.approx(EXPERIMENTS["two"][1] - EXPERIMENTS["two"][3], abs=0.01)


def test_a_failure_names_the_experiment_its_interval_and_its_own_time(tmp_path):
    """A rate that makes the model blow up: the message names the
    experiment, its interval and the time on the experiment's own clock
    (inside that interval, not on the joint clock, where the second
    experiment starts at 8 s)."""
    joint = make_experiments(tmp_path)
    fit = tmp_path / "two" / "fit.qfp"
    fit.write_text(fit.read_text().replace("0 k 1/s 0.01 1.0 10 inf 1 n",
                                           "0 k 1/s -1e9 1.0 10 inf 1 n"))
    text = joint.read_text().replace("0 k 1/s 0.01 1 10 inf 1 n", "0 k 1/s -1e9 -400 10 inf 1 y")
    joint.write_text(text)
    out = run_qfit(joint, "-q")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    line = out.stderr.splitlines()[0]
    import re

    found = re.search(r"experiment '(\w+)', shooting interval (\d+) of \d+ \(t = (\S+) \.\. "
                      r"(\S+)\) at t = (\S+):", line)
    assert found, line
    start, end, at = (float(found.group(i)) for i in (3, 4, 5))
    assert start <= at <= end, line
    assert end <= EXPERIMENTS[found.group(1)][0]


def test_rescaled_sigmas_give_the_same_joint_estimates(experiments, joint_fit, tmp_path):
    """The sigmas times 1e4 in every experiment: the same optimum (the
    convergence test is in standard deviations, so it does not stop at the
    start), the same standard deviations (the variance factor absorbs the
    scale)."""
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    for name in PAIR:
        fit = folder / name / "fit.qfp"
        fit.write_text(fit.read_text().replace("n 0.02 0.001 0 y", "n 0.02 10.0 0 y"))
    result = fit_project(folder / "joint.qfp", kkt_tol=1e-8, rtol=1e-10)
    assert result.converged and result.iterations >= 3
    for u in joint_fit.unknowns:
        if u.fixed:
            continue
        v = result.unknown(u.label)
        assert v.value == pytest.approx(u.value, rel=1e-6, abs=1e-9), u.label
        assert v.std == pytest.approx(u.std, rel=1e-4), u.label


def test_random_starts_reach_the_joint_optimum(experiments, joint_fit):
    """Ten starts log-uniform in [1/3, 3] times the truth of the shared and
    local parameters: every one converges to the same optimum (counted, so
    a regression shows how many fail)."""
    from qfit import api

    problem = api.load_problem(experiments)
    rng = np.random.default_rng(16)
    truth = {"k": 2.0, "a": 0.7, "b[one]": 1.5, "b[two]": 0.8}
    failures = []
    for start in range(10):
        values = {label: value * float(np.exp(rng.uniform(np.log(1 / 3), np.log(3))))
                  for label, value in truth.items()}
        result = api.fit(problem, api.FitOptions(kkt_tol=1e-8, rtol=1e-10, plot_samples=2),
                         start=api.StartPoint(values=values))
        if not (result.converged
                and result.objective == pytest.approx(joint_fit.objective, rel=1e-7)):
            failures.append((start, result.status, result.objective))
    assert failures == []


def test_the_joint_file_may_choose_the_integrator(experiments, tmp_path):
    from qfit import api

    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    joint = folder / "joint.qfp"
    text = joint.read_text()
    assert api.load_problem(joint).integrator == "rkf45"
    joint.write_text(text.replace("experiments: 2", "integrator = rodas\nexperiments: 2"))
    problem = api.load_problem(joint)
    # every experiment's own problem too: simulate and eig integrate those
    assert {problem.integrator} | {part.problem.integrator for part in problem.parts} == {"rodas"}
    overridden = api.load_problem(joint, integrator="auto")
    assert {part.problem.integrator for part in overridden.parts} == {"auto"}
    joint.write_text(text.replace("experiments: 2", "integrator = rodaz\nexperiments: 2"))
    out = run_qfit("check", joint)
    assert out.returncode == 2
    assert out.stderr.splitlines()[0].endswith(
        "joint.qfp:2:14: unknown integrator 'rodaz'; did you mean 'rodas'? (integrator is "
        "rkf45, rodas or auto)")


def test_start_values_of_later_experiments_states_are_kept(experiments):
    """A multistart's or profile's start value of an initial state of the
    second experiment (a column of q) is where the fit starts, not the data."""
    from qfit import api

    problem = api.load_problem(experiments)
    result = api.fit(problem, api.FitOptions(max_iter=0, plot_samples=2),
                     start=api.StartPoint(values={"c[two]": 3.5}))
    assert result.unknown("c[two]").value == 3.5


def test_simulated_measurements_of_experiments_have_their_own_noise(experiments, tmp_path):
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    clean = run_qfit("simulate", folder / "joint.qfp", "--write-measurements", tmp_path / "c",
                     "-q")
    noisy = run_qfit("simulate", folder / "joint.qfp", "--write-measurements", tmp_path / "n",
                     "--noise", "0.01", "--seed", "5", "-q")
    assert clean.returncode == noisy.returncode == 0
    noise = [np.loadtxt(tmp_path / "n" / name / "z.txt")[:151]
             - np.loadtxt(tmp_path / "c" / name / "z.txt")[:151] for name in PAIR]
    scaled = [n / np.ptp(n) for n in noise]
    assert abs(np.corrcoef(scaled[0], scaled[1])[0, 1]) < 0.3


def test_plot_refuses_results_of_other_experiments(experiments, tmp_path):
    folder = tmp_path / "j"
    shutil.copytree(experiments.parent, folder)
    assert run_qfit(folder / "joint.qfp", "-q").returncode == 0
    joint = folder / "joint.qfp"
    joint.write_text(joint.read_text().replace("experiments: 2", "experiments: 1")
                     .replace("  1 two two/fit.qfp\n", ""))
    out = run_qfit("plot", joint)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "the results are of the experiments one, two, the project has one" in out.stderr
