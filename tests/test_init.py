"""``qfit init MODEL``: the project it writes parses, names the model's
states, parameters, controls and outputs with their units, passes ``qfit
check`` once the data are there, and fits; its errors are exact."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from fitkit import HERE
from qfit.cli import main

SPRING = '''\
from qfit import Model


class Spring(Model):
    """x'' = -k x - c x', the position measured."""

    states = ("x", "v")
    params = ("k", "c")
    outputs = ("z_x",)
    units = {"x": "m", "v": "m/s", "k": "1/s^2", "c": "1/s", "z_x": "m"}

    def rhs(self, t, x, p, u):
        (pos, vel), (k, c) = x, p
        return [vel, -k * pos - c * vel]

    def output(self, t, x, p, u):
        return [x[0]]


class Misspelt(Spring):
    units = {"x": "m", "kk": "1/s^2"}


class Blank(Spring):
    params = ("k", "c d")
'''


def init(*argv) -> int:
    return main(["init", *map(str, argv)])


def load(path):
    from qfit.project import load_project

    return load_project(path, check_files=False)


def with_values(path: Path, horizon=None, **values) -> None:
    """Rewrite the project at ``path`` with these initial values (a truth
    project for ``qfit simulate``)."""
    from qfit.project.write import format_project

    project = load(path)

    def update(rows):
        return tuple(replace(r, init=values[r.name]) if r.name in values else r for r in rows)

    timing = project.timing if horizon is None else (replace(project.timing[0], t_end=horizon),)
    path.write_text(format_project(replace(project, timing=timing, states=update(project.states),
                                           params=update(project.params))))


def simulate(project: Path, folder: Path, noise=0.0, seed=0) -> None:
    assert main(["simulate", str(project), "--write-measurements", str(folder), "--noise",
                 str(noise), "--seed", str(seed), "-q", "-t", "1e-10"]) == 0


@pytest.fixture
def spring(tmp_path, monkeypatch):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "spring.py").write_text(SPRING)
    monkeypatch.chdir(tmp_path)
    return tmp_path


# -- what is written ------------------------------------------------------------

def test_the_written_project_has_the_models_names_units_and_placeholders(spring, capsys):
    assert init("models/spring.py:Spring") == 0
    assert capsys.readouterr().out == ("wrote Spring.qfp: model Spring\nnext: replace the "
                                       "PLACEHOLDER values, then 'qfit check Spring.qfp'\n")
    project = load(spring / "Spring.qfp")
    assert project.model == "models/spring.py:Spring"
    assert [(s.name, s.unit, s.min, s.init, s.max, s.fix) for s in project.states] == [
        ("x", "m", -float("inf"), 0.0, float("inf"), False),
        ("v", "m/s", -float("inf"), 0.0, float("inf"), False)]
    assert [(p.name, p.unit, p.min, p.init, p.max, p.sigma, p.scale) for p in project.params] == [
        ("k", "1/s^2", 0.0, 1.0, float("inf"), float("inf"), 1.0),
        ("c", "1/s", 0.0, 1.0, float("inf"), float("inf"), 1.0)]
    assert project.controls == ()
    [out] = project.outputs
    assert (out.name, out.unit, out.file, out.sample_time, out.sigma, out.use) == (
        "z_x", "m", "z_x.txt", 0.01, 1.0, True)
    assert [(t.t_end, t.n_intervals) for t in project.timing] == [(10.0, 10)]
    assert project.objective.nstop == 0
    text = (spring / "Spring.qfp").read_text()
    for block in ("timing: 1", "objective: 1", "states: 2", "params: 2", "controls: 0",
                  "outputs: 1", "geometry: 1"):
        assert f"\n{block}\n" in text, block
    assert ("The columns\n** name, unit, min, max and sca are required by the format (QuickFit's "
            "Listing\n** A.2) but qfit does not use them.") in text
    assert text.count("PLACEHOLDER") >= 6


def test_a_model_file_and_data_are_named_relative_to_the_project(spring):
    (spring / "data").mkdir()
    (spring / "data" / "z_x.txt").write_text("0\n1\n2\n")
    assert init("models/spring.py:Spring", "-o", "projects/deep/p.qfp", "--data", "data",
                "--sampletime", "0.5") == 0
    project = load(spring / "projects" / "deep" / "p.qfp")
    assert project.model == "../../models/spring.py:Spring"
    assert project.outputs[0].file == "../../data/z_x.txt"
    assert project.outputs[0].sample_time == 0.5
    assert project.horizon == 1.0                     # 3 samples at 0.5 s
    absolute = spring / "data"
    assert init("models/spring.py:Spring", "-o", "q.qfp", "--data", absolute) == 0
    assert load(spring / "q.qfp").outputs[0].file == f"{absolute}/z_x.txt"


def test_every_builtin_model_gets_a_project_with_its_names(tmp_path, monkeypatch):
    from qfit.bind import load_model_for
    from qfit.models.registry import BUILTIN_MODELS

    monkeypatch.chdir(tmp_path)
    for name in BUILTIN_MODELS:
        assert init(name, "-q") == 0
        project = load(tmp_path / f"{name}.qfp")
        model = load_model_for(project)            # the names match the model's
        assert [o.name for o in project.outputs] == list(model.outputs)
        assert len(project.geometry) == len(model.outputs)
    pt = load(tmp_path / "Powertrain.qfp")
    units = {p.name: p.unit for p in pt.params}
    assert units["p_J_dmf1"] == "kg.m^2"                # the model says 'kg m^2'
    assert [(c.name, c.unit, c.file) for c in pt.controls] == [("u_M_mot", "Nm", "u_M_mot.txt")]


def test_the_help_and_the_column_lists_agree_with_the_registry_and_the_format():
    from qfit.commands import init as command
    from qfit.models.registry import BUILTIN_MODELS
    from qfit.project.columns import BLOCKS

    assert command.BUILTIN_NAMES == tuple(BUILTIN_MODELS)
    assert command.COLUMNS == {name: tuple(c.name for c in BLOCKS[name].columns)
                               for name in command.COLUMNS}
    assert set(command.COLUMNS) == set(BLOCKS) - {"cntrls", "experiments"}   # init writes one project, not a joint one


def test_the_objective_columns_other_than_nstop_are_unused(tmp_path):
    """What the written comment claims: name, unit, min, max and sca of the
    objective change nothing, not even when min > max."""
    from fitkit import fit_project, make_data, oscillator_text

    make_data(tmp_path / "data", oscillator_text(data="."), noise=0.01, seed=4)
    results = []
    for row in ("0 LSQ - 0 1 1 0", "0 anything kg 7 -3 -1e9 0"):
        text = oscillator_text(k=3).replace("0 LSQ - 0 1 1 0", row)
        assert row in text
        (tmp_path / "p.qfp").write_text(text)
        result = fit_project(tmp_path / "p.qfp")
        results.append((result.objective, [u.value for u in result.unknowns]))
    assert results[0] == results[1]


def test_model_units_default_to_a_dash():
    from qfit.models.examples import BouncingBall, DeadZoneOscillator, SwitchedChain

    for model in (DeadZoneOscillator(), BouncingBall(), SwitchedChain()):
        names = [*model.states, *model.params, *model.controls, *model.outputs]
        assert all(model.unit(n) != "-" for n in names), model.name
    assert DeadZoneOscillator().unit("spring_force") == "m/s^2"
    assert DeadZoneOscillator().unit("no such name") == "-"


# -- with data ------------------------------------------------------------------

@pytest.mark.parametrize("model, truth, horizon", [
    ("DeadZoneOscillator", dict(x=1, k=4, c=0.3, d=0.1), None),
    ("BouncingBall", dict(h=1, g=9.81, e=0.8), 2.0),
    ("SwitchedChain", dict(x1=0.5, x3=-0.3, k=2, k_c=3, c=0.1, d=0.05), None),
    ("tests/models/decay.py:DrivenDecay", dict(c=1, k=0.5, b=2), None),
])
def test_init_then_simulate_then_init_with_data_passes_check(tmp_path, monkeypatch, capsys,
                                                             model, truth, horizon):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(HERE / "models", tmp_path / "tests" / "models")
    assert init(model, "-o", "truth/truth.qfp", "-q") == 0
    with_values(tmp_path / "truth" / "truth.qfp", horizon, **truth)
    data = tmp_path / "data"
    data.mkdir()
    if "DrivenDecay" in model:                     # the control input comes from a file
        steps = "\n".join(str(float(i // 300)) for i in range(1001)) + "\n"
        (tmp_path / "truth" / "u.txt").write_text(steps)
        (data / "u.txt").write_text(steps)
    simulate(tmp_path / "truth" / "truth.qfp", data, noise=0.01, seed=1)
    capsys.readouterr()
    assert init(model, "--data", "data", "-o", "fit.qfp") == 0
    n_outputs = len(load(tmp_path / "truth" / "truth.qfp").outputs)
    assert capsys.readouterr().out.startswith(
        f"wrote fit.qfp: model {model.rpartition(':')[2]}, data for {n_outputs} of "
        f"{n_outputs} outputs\n")
    assert main(["check", "fit.qfp"]) == 0
    report = capsys.readouterr().out
    assert f"horizon  0 .. {horizon or 10:g} s in 1 time slice, 10 shooting intervals" in report
    assert f"fitted   {n_outputs} of {n_outputs} outputs" in report


def test_an_output_without_data_is_a_commented_row_that_can_be_switched_on(tmp_path, monkeypatch,
                                                                           capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    samples = "".join(f"{i * 1e-3}\n" for i in range(101))
    (tmp_path / "data" / "position.txt").write_text(samples)
    (tmp_path / "data" / "position.dat").write_text(samples)
    assert init("DeadZoneOscillator", "--data", "data", "-o", "p.qfp") == 0
    err = capsys.readouterr().err
    assert err == ("qfit: warning: 'position': took position.txt of the files named after it, "
                   "not position.dat\n"
                   "qfit: warning: no data file for output 'spring_force' in data; its row is "
                   "commented out\n")
    text = (tmp_path / "p.qfp").read_text()
    assert "\noutputs: 1\n" in text and "\ngeometry: 1\n" in text
    commented = next(line for line in text.splitlines() if "spring_force.txt" in line)
    assert commented.split() == ["**", "1", "spring_force", "m/s^2", "spring_force.txt", "n",
                                 "0.01", "1", "0", "y"]
    assert main(["check", "p.qfp"]) == 0
    assert "horizon  0 .. 1 s" in capsys.readouterr().out
    # what the comment tells the user to do: the file, the row, the count
    (tmp_path / "spring_force.txt").write_text(samples)
    edited = text.replace(commented, "  " + commented[2:]).replace("\noutputs: 1\n",
                                                                   "\noutputs: 2\n")
    (tmp_path / "p.qfp").write_text(edited)
    assert main(["check", "p.qfp"]) == 0
    assert "fitted   2 of 2 outputs" in capsys.readouterr().out


def test_a_control_without_data_keeps_its_placeholder_and_is_reported(spring, capsys):
    shutil.copy(HERE / "models" / "decay.py", spring / "models" / "decay.py")
    (spring / "data").mkdir()
    (spring / "data" / "z_c.txt").write_text("1\n2\n")
    assert init("models/decay.py:DrivenDecay", "--data", "data", "-o", "p.qfp") == 0
    assert capsys.readouterr().err == (
        "qfit: warning: no data file for control 'u' in data; the project names u.txt, which "
        "'qfit check' will report missing\n")
    assert [c.file for c in load(spring / "p.qfp").controls] == ["u.txt"]


def test_files_of_different_lengths_get_a_note(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "position.txt").write_text("0\n" * 11)
    (tmp_path / "d" / "spring_force").write_text("0\n" * 101 + "\n\n")
    assert init("DeadZoneOscillator", "--data", "d", "--sampletime", "0.1") == 0
    assert capsys.readouterr().err == (
        "qfit: warning: the data files differ in length (position.txt: 11 samples, "
        "spring_force: 101); the horizon is what the shortest covers at 0.1 s; if they were "
        "sampled at different rates, set each file's sampletime and t_end\n")
    assert load(tmp_path / "DeadZoneOscillator.qfp").horizon == 1.0


def test_from_a_model_file_to_a_fit_that_recovers_the_parameters(spring, capsys):
    """The tutorial: write a model, 'qfit init', set the truth, simulate
    noisy measurements, 'qfit init --data', check, fit from the placeholders."""
    truth = dict(x=1.0, k=4.0, c=0.3)
    assert init("models/spring.py:Spring", "-o", "truth.qfp", "-q") == 0
    with_values(spring / "truth.qfp", **truth)
    simulate(spring / "truth.qfp", spring / "data", noise=0.01, seed=3)
    assert init("models/spring.py:Spring", "--data", "data", "-o", "fit/fit.qfp", "-q") == 0
    assert main(["check", "fit/fit.qfp", "-q"]) == 0
    assert main(["fit/fit.qfp", "-q"]) == 0
    summary = yaml.safe_load((spring / "fit" / "fit.yaml").read_text())
    assert summary["converged"] is True
    estimates = {**summary["params"], **summary["states"]}
    for name, value in truth.items():
        estimate = estimates[name]
        assert abs(estimate["value"] - value) < 4 * estimate["std"], (name, estimate)
        assert estimate["std"] < 0.01 * value, (name, estimate)


def test_unbounded_placeholders_converge_instead_of_overflowing(spring, capsys):
    """The same tutorial with the parameters unbounded: the first full steps
    reach k < 0, where the spring grows like exp(sqrt(-k) t) and the
    sensitivities multiplied over the intervals overflow.  Such a point is a
    failed trial (the step shortens), not an internal error."""
    from qfit.project.write import format_project

    truth = dict(x=1.0, k=4.0, c=0.3)
    assert init("models/spring.py:Spring", "-o", "truth.qfp", "-q") == 0
    with_values(spring / "truth.qfp", **truth)
    simulate(spring / "truth.qfp", spring / "data", noise=0.01, seed=3)
    assert init("models/spring.py:Spring", "--data", "data", "-o", "fit.qfp", "-q") == 0
    project = load(spring / "fit.qfp")
    unbounded = tuple(replace(p, min=-float("inf")) for p in project.params)
    (spring / "fit.qfp").write_text(format_project(replace(project, params=unbounded)))
    capsys.readouterr()
    assert main(["fit.qfp", "-q"]) == 0
    assert "internal error" not in capsys.readouterr().err
    summary = yaml.safe_load((spring / "fit.yaml").read_text())
    estimates = {**summary["params"], **summary["states"]}
    for name, value in truth.items():
        assert abs(estimates[name]["value"] - value) < 4 * estimates[name]["std"], name


# -- errors -----------------------------------------------------------------------

def test_an_unknown_model(tmp_path, monkeypatch, capsys):
    from qfit.models.registry import available_models

    monkeypatch.chdir(tmp_path)
    assert init("DeadZoneOscilator") == 2
    assert capsys.readouterr().err == (
        "qfit: error: unknown model 'DeadZoneOscilator' (did you mean 'DeadZoneOscillator'?); "
        f"available models: {', '.join(available_models())}; or give "
        "path/to/file.py:ClassName\n")
    assert init("models/none.py:Model") == 2
    assert capsys.readouterr().err == (f"qfit: error: model file not found: {tmp_path}/models/"
                                       "none.py (from model spec 'models/none.py:Model')\n")
    assert list(tmp_path.iterdir()) == []


def test_an_existing_project_file_is_kept_unless_forced(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "BouncingBall.qfp").write_text("mine\n")
    assert init("BouncingBall") == 2
    assert capsys.readouterr().err == ("qfit: error: BouncingBall.qfp exists; give --force to "
                                       "overwrite it, or another name with -o\n")
    assert (tmp_path / "BouncingBall.qfp").read_text() == "mine\n"
    assert init("BouncingBall", "--force", "-q") == 0
    assert load(tmp_path / "BouncingBall.qfp").model == "BouncingBall"
    assert main(["--force", "init", "BouncingBall", "-q"]) == 0   # a leading flag, too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["BouncingBall.qfp"]  # no temp file
    (tmp_path / "folder").mkdir()
    assert init("BouncingBall", "-o", "folder") == 2
    assert capsys.readouterr().err == ("qfit: error: folder is a folder; give the project "
                                       "file's name with -o\n")


def test_data_folder_errors(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / ".qfit-cache").mkdir()     # hidden entries do not count
    assert init("DeadZoneOscillator", "--data", "empty") == 2
    assert capsys.readouterr().err == (
        "qfit: error: --data empty: no files in the folder; it should hold one data file per "
        "measured output, named after the output (e.g. position.txt)\n")
    (tmp_path / "other").mkdir()
    for name in ("x.txt", "force.txt"):
        (tmp_path / "other" / name).write_text("1\n")
    assert init("DeadZoneOscillator", "--data", "other") == 2
    assert capsys.readouterr().err == (
        "qfit: error: --data other: no file there is named after an output of model "
        "DeadZoneOscillator (outputs: position, spring_force; a data file is NAME or "
        "NAME.EXT, e.g. NAME.txt); the folder holds force.txt, x.txt\n")
    assert init("DeadZoneOscillator", "--data", "missing") == 2
    assert capsys.readouterr().err == "qfit: error: --data missing: not found\n"
    (tmp_path / "one").mkdir()
    (tmp_path / "one" / "position.txt").write_text("1\n\n")
    assert init("DeadZoneOscillator", "--data", "one") == 2
    assert capsys.readouterr().err == ("qfit: error: one/position.txt has 1 sample; a data file "
                                       "needs at least two to span a time horizon\n")
    assert not (tmp_path / "DeadZoneOscillator.qfp").exists()


def test_bad_declarations_and_options(spring, capsys):
    assert init("models/spring.py:Misspelt") == 2
    assert capsys.readouterr().err == (
        "qfit: error: model Misspelt: units names 'kk', which is no state, parameter, control "
        "or output of the model (did you mean 'k'?)\n")
    assert init("models/spring.py:Blank") == 2
    assert capsys.readouterr().err == (
        "qfit: error: model Blank: the name 'c d' in params cannot be written in a project "
        "file (a name is one word without blanks or '*')\n")
    assert init("models/spring.py:Spring", "--sampletime", "-1") == 2
    assert capsys.readouterr().err == ("qfit: error: --sampletime must be a finite number > 0, "
                                       "got -1\n")
    (spring / "my data").mkdir()
    (spring / "my data" / "z_x.txt").write_text("1\n2\n")
    assert init("models/spring.py:Spring", "--data", "my data") == 2
    assert capsys.readouterr().err == (
        "qfit: error: the path of data file of z_x, 'my data/z_x.txt', cannot be written in a "
        "project file (a path there is one word without blanks or '*'); rename or move it\n")
