"""Joint projects: several experiments with shared and local unknowns in one fit."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from fitkit import fit_project, run_qfit
from jointkit import EXPERIMENTS, TRUTH, make_experiments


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
    for name, (T, c0, b, o, _) in EXPERIMENTS.items():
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
                               rtol=1e-10) for name in EXPERIMENTS}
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
     "bad.qfp:5:5: experiment name 'two[x]' may hold only letters, digits and _ . + - (it "
     "becomes part of labels such as c_roll[coast])"),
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
