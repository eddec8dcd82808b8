"""Choosing the integrator: the project key ``integrator``, the command-line
override ``--integrator``, and what the results report about it."""

from __future__ import annotations

import pytest

from fitkit import copy_models, decay_text, make_data, run_qfit

from qfit.errors import ProjectError
from qfit.project import parse_project
from qfit.project.write import format_project


#: c' = -k c from c(0) = 1, k = 0.7, sampled at 50 Hz with noise
DECAY = """\
model = models/decay.py:Decay
{key}timing: 1
  0 2 4
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c mol 0 {c0} 5 inf 1 n
params: 1
  0 k 1/s 0.01 {k} 10 inf 1 n
outputs: 1
  0 z_c mol data/z_c.txt n 0.02 0.01 0 y
"""


def parse(key=""):
    return parse_project(decay_text(key), "p.qfp", check_files=False)


def error_of(key) -> ProjectError:
    with pytest.raises(ProjectError) as info:
        parse(key)
    return info.value


# -- the key -------------------------------------------------------------------

def test_the_default_integrator_is_rkf45_and_every_value_parses_and_round_trips():
    assert parse().integrator == "rkf45"
    for value in ("rkf45", "rodas", "auto"):
        project = parse(f"integrator = {value}\n")
        assert project.integrator == value
        again = parse_project(format_project(project), "p.qfp", check_files=False)
        assert again.integrator == value
    # the default stays implicit in a written project
    assert "integrator" not in format_project(parse())


def test_a_bad_integrator_is_an_error_at_its_value():
    err = error_of("integrator = rodaz\n")
    assert (err.line, err.col) == (2, 14)
    assert err.detail == ("unknown integrator 'rodaz'; did you mean 'rodas'? "
                          "(integrator is rkf45, rodas or auto)")
    assert str(err).startswith("p.qfp:2:14: ")
    err = error_of("integrator = radau\n")
    assert err.detail.endswith("(integrator is rkf45, rodas or auto)")
    err = error_of("integrator = rkf45\nintegrator = rodas\n")
    assert (err.line, err.detail) == (3, "key 'integrator' is set twice (first on line 2)")


def test_the_names_are_the_integrators_methods():
    from qfit.commands.options import INTEGRATORS as OPTION_VALUES
    from qfit.integrate.solve import METHODS
    from qfit.project.types import INTEGRATORS

    assert INTEGRATORS == METHODS == OPTION_VALUES


# -- the problem and the override ------------------------------------------------

@pytest.fixture(scope="module")
def decay_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("decay")
    copy_models(folder)
    make_data(folder, DECAY.format(key="", c0=1.0, k=0.7), noise=0.01, seed=4)
    (folder / "rodas.qfp").write_text(DECAY.format(key="integrator = rodas\n", c0=1.2, k=0.4))
    (folder / "rkf45.qfp").write_text(DECAY.format(key="", c0=1.2, k=0.4))
    return folder


def test_the_problem_takes_the_key_and_an_override(decay_folder):
    from qfit import api

    assert api.load_problem(decay_folder / "rodas.qfp").integrator == "rodas"
    assert api.load_problem(decay_folder / "rkf45.qfp").integrator == "rkf45"
    assert api.load_problem(decay_folder / "rodas.qfp", integrator="auto").integrator == "auto"


def test_the_integrations_of_a_fit_use_the_problems_integrator(decay_folder, monkeypatch):
    import qfit.integrate

    from qfit import api

    methods = []
    real = qfit.integrate.integrate

    def recording(*args, **options):
        methods.append(options.get("method"))
        options["method"] = "rkf45"
        return real(*args, **options)

    monkeypatch.setattr(qfit.integrate, "integrate", recording)
    problem = api.load_problem(decay_folder / "rkf45.qfp")
    api.fit(problem, api.FitOptions(integrator="auto", plot_samples=10))
    assert len(methods) > 3 and set(methods) == {"auto"}
    methods.clear()
    api.simulate(api.load_problem(decay_folder / "rodas.qfp", simulation=True), per_interval=10)
    assert methods and set(methods) == {"rodas"}


def _summary(folder, project):
    from qfit.io.summary import read_summary

    return read_summary(folder / f"{project}.yaml")


def test_the_command_line_overrides_the_key_and_the_yaml_reports_the_steps(decay_folder):
    out = run_qfit(decay_folder / "rodas.qfp", "--integrator", "rkf45", "-v", "-o", "over",
                   cwd=decay_folder)
    assert out.returncode == 0, out.stderr
    report = _summary(decay_folder / "over", "rodas")["integrator"]
    assert report["method"] == "rkf45"
    assert report["steps"]["rodas"] == 0 and report["steps"]["rkf45"] > 4
    total = report["steps"]["rkf45"]
    assert (f"integrator rkf45: {total} accepted steps in the last linearization "
            f"(rkf45 {total}, rodas 0)") in out.stdout
    # without -v the line is not printed
    quiet = run_qfit(decay_folder / "rodas.qfp", "--integrator", "rkf45", "-o", "over",
                     cwd=decay_folder)
    assert "integrator rkf45" not in quiet.stdout


def test_a_bad_integrator_option_is_a_usage_error(decay_folder):
    out = run_qfit(decay_folder / "rkf45.qfp", "--integrator", "euler", cwd=decay_folder)
    assert out.returncode == 2
    assert "invalid choice: 'euler'" in out.stderr and "Traceback" not in out.stderr


def test_the_integrator_report_round_trips_through_the_result_files(decay_folder):
    from qfit.io.summary import read_summary, result_from_summary

    run_qfit(decay_folder / "rkf45.qfp", "-q", "-o", "plain", cwd=decay_folder, check=True)
    for suffix in ("yaml", "m"):
        data = read_summary(decay_folder / "plain" / f"rkf45.{suffix}")
        assert data["integrator"]["method"] == "rkf45"
        assert result_from_summary(data).integrator == data["integrator"]


def test_a_fit_with_rodas_gives_the_estimates_of_rkf45(decay_folder):
    from qfit import api

    results = {}
    for method in ("rkf45", "rodas"):
        problem = api.load_problem(decay_folder / "rkf45.qfp")
        results[method] = api.fit(problem, api.FitOptions(integrator=method, plot_samples=10))
    rk, ro = results["rkf45"], results["rodas"]
    assert rk.converged and ro.converged
    assert ro.integrator["method"] == "rodas"
    assert ro.integrator["steps"]["rodas"] > 0 and ro.integrator["steps"]["rkf45"] == 0
    for label in ("k", "c"):
        a, b = rk.unknown(label), ro.unknown(label)
        # both integrate to 1e-8: the estimates agree far inside their std devs
        assert abs(a.value - b.value) < 1e-3 * a.std, label
        assert b.std == pytest.approx(a.std, rel=1e-4)
    assert abs(rk.unknown("k").value - 0.7) < 3 * rk.unknown("k").std
    assert ro.objective == pytest.approx(rk.objective, rel=1e-6)
