"""qfit multistart: the Latin-hypercube starts, the distinct optima of a
frequency fit with many local minima, the result files, failing starts,
independence of the number of workers, and the messages for bad input."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
import yaml

from fitkit import copy_models, make_data

PROJECT = """\
model = models/multistart.py:{model}
timing: 1
  0 10 1
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 phase rad -1 0 1 inf 1 y
params: 2
  0 w 1/s 0.5 {w} 4 inf 1 {fix}
  1 a - 0.1 1 10 inf 1 {fix}
outputs: 1
  0 z - data/z.txt n 0.05 0.1 0 y
geometry: 1
  0 0 0 0 y 0 0 0 y
"""
TRUE_W, START_W = 2.0, 1.3   # from w = 1.3 a fit lands in the local minimum at w = 1.22


def project_text(model="Sine", w=START_W, fix="n") -> str:
    return PROJECT.format(model=model, w=w, fix=fix)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Sine data (w = 2, a = 1, noise 0.1) and the projects that fit them."""
    folder = tmp_path_factory.mktemp("multistart")
    copy_models(folder)
    make_data(folder, project_text(w=TRUE_W), noise=0.1, seed=1)
    for name, text in {"p.qfp": project_text(), "fragile.qfp": project_text("FragileSine"),
                       "fixed.qfp": project_text(fix="y")}.items():
        (folder / name).write_text(text)
    return folder


def multistart(folder, *args, project="p.qfp"):
    from qfit.cli import main

    return main(["multistart", str(folder / project), "-q", *map(str, args)])


def read(path):
    return yaml.safe_load(path.read_text())


@pytest.fixture(scope="module")
def twelve(folder):
    """12 starts in this process, results in out1/."""
    assert multistart(folder, "-n", 12, "-j", 1, "-o", folder / "out1") == 0
    return folder / "out1"


def test_finds_the_global_optimum_and_reports_the_local_ones(folder, twelve):
    summary = read(twelve / "p.yaml")
    w = summary["params"]["w"]
    assert abs(w["value"] - TRUE_W) < 3 * w["std"]
    section = summary["multistart"]
    optima = list(section["optima"].values())
    assert len(optima) >= 2
    assert section["n_starts"] == 12 and section["seed"] == 0
    assert sum(o["frequency"] for o in optima) == section["converged"]
    assert [o["objective"] for o in optima] == sorted(o["objective"] for o in optima)
    assert optima[0]["objective"] == summary["objective"]
    assert abs(optima[0]["values"][0] - TRUE_W) < 3 * w["std"]
    assert section["best_start"] in optima[0]["starts"]
    # every local optimum is worse by far more than noise: chi2 differences of thousands
    assert optima[1]["objective"] - optima[0]["objective"] > 1000


def test_start_zero_is_the_projects_fit(folder, twelve):
    from qfit import api

    data = read(twelve / "p.multistart.yaml")
    start0 = data["starts"][0]
    assert start0["values"] == [START_W, 1.0]
    plain = api.fit(api.load_problem(folder / "p.qfp"))
    assert start0["objective"] == plain.objective
    assert start0["estimate"] == [plain.unknown("w").value, plain.unknown("a").value]
    assert abs(plain.unknown("w").value - 1.2213) < 1e-3   # the wrong basin
    assert start0["optimum"] != 1


def test_the_multistart_file_lists_every_start(twelve):
    data = read(twelve / "p.multistart.yaml")
    assert data["format"] == "qfit-multistart-1"
    assert [s["start"] for s in data["starts"]] == list(range(12))
    assert data["sampled"] == {"w": {"lower": 0.5, "upper": 4.0, "log": False},
                               "a": {"lower": 0.1, "upper": 10.0, "log": True}}
    members = {o["optimum"]: o["starts"] for o in data["optima"]}
    best = min(data["starts"], key=lambda s: (s["objective"], s["start"]))
    assert data["best_start"] == best["start"]
    for s in data["starts"]:
        assert s["status"] == "converged" and s["iterations"] > 0
        assert s["start"] in members[s["optimum"]]
    assert (twelve / "p.multistart.png").stat().st_size > 10_000
    assert "multistart.optima.optimum_1.frequency" in (twelve / "p.m").read_text()


def test_the_m_file_reads_back_with_the_section(twelve):
    from qfit.io.summary import read_summary

    assert read_summary(twelve / "p.m")["multistart"] == read(twelve / "p.yaml")["multistart"]


def test_latin_hypercube_within_bounds_log_scaled_over_decades(folder):
    from qfit import api
    from qfit.analysis.multistart import start_design

    problem = api.load_problem(folder / "p.qfp")
    n = 50
    design = start_design(problem, n, seed=3)
    assert design.labels == ("w", "a") and design.log_scaled == (False, True)
    assert design.values[0].tolist() == [START_W, 1.0]
    w, a = design.values[1:].T
    assert np.all((0.5 <= w) & (w <= 4)) and np.all((0.1 <= a) & (a <= 10))
    # one start in each of the n - 1 slices: linear in w, logarithmic in a
    assert sorted(np.floor((w - 0.5) / 3.5 * (n - 1)).astype(int)) == list(range(n - 1))
    assert sorted(np.floor(np.log(a / 0.1) / np.log(100) * (n - 1)).astype(int)) == \
        list(range(n - 1))
    assert np.array_equal(start_design(problem, n, seed=3).values, design.values)
    assert not np.array_equal(start_design(problem, n, seed=4).values, design.values)
    assert start_design(problem, 1).values.tolist() == [[START_W, 1.0]]


def test_an_infinite_bound_samples_a_few_scales_from_init():
    from qfit.analysis.multistart import INFINITE_SPAN, sampling_range
    from qfit.fit.unknowns import Unknown

    free = Unknown("offset", "z", "-", init=0.5, lower=-math.inf, upper=math.inf, scale=2.0)
    assert sampling_range(free) == (0.5 - 2 * INFINITE_SPAN, 0.5 + 2 * INFINITE_SPAN)
    positive = Unknown("param", "k", "-", init=1.0, lower=0.0, upper=math.inf, scale=1.0)
    assert sampling_range(positive) == (0.0, 1.0 + INFINITE_SPAN)
    near = Unknown("param", "k", "-", init=1.0, lower=-math.inf, upper=1.5, scale=1.0)
    assert sampling_range(near) == (1.0 - INFINITE_SPAN, 1.5)


def outcome(index, objective, estimate, std=(0.01, 0.01)):
    from qfit.analysis.multistart import StartOutcome

    return StartOutcome(index=index, status="converged", converged=True, iterations=3,
                        objective=objective, estimate=tuple(estimate), std=tuple(std))


def test_optima_by_objective_and_values_whatever_the_order():
    from qfit.analysis.multistart import cluster_optima, failed_outcome

    outcomes = [outcome(0, 10.0, (1.0, 1.0)), outcome(1, 10.0 + 1e-7, (1.005, 1.0)),
                outcome(2, 10.0, (3.0, 1.0)),          # same objective, elsewhere
                outcome(3, 12.0, (1.0, 1.0)),          # same place, worse objective
                outcome(4, 10.0, (3.0, 1.0)), failed_outcome(5, "integration failed")]
    expected = cluster_optima(outcomes, scales=(1.0, 1.0))
    assert [(o.number, o.representative, o.starts) for o in expected] == \
        [(1, 0, (0, 1)), (2, 2, (2, 4)), (3, 3, (3,))]
    for seed in range(5):
        random.Random(seed).shuffle(outcomes)
        assert cluster_optima(outcomes, scales=(1.0, 1.0)) == expected


def test_a_failing_start_is_reported_and_the_others_go_on(folder, capsys):
    from qfit.cli import main

    status = main(["multistart", str(folder / "fragile.qfp"), "-n", "8", "-j", "1",
                   "-o", str(folder / "fragile")])
    out = capsys.readouterr().out
    assert status == 0
    data = read(folder / "fragile" / "fragile.multistart.yaml")
    failed = [s for s in data["starts"] if s["status"] == "failed"]
    assert failed and data["failed"] == len(failed)
    assert all(s["values"][0] > 3.5 and s["optimum"] is None and s["objective"] is None
               for s in failed)
    assert data["converged"] + data["failed"] + data["not_converged"] == 8
    for s in failed:
        assert f"start {s['start']} failed: {s['message']}" in out
        assert "\n" not in s["message"] and s["message"]


@pytest.mark.parametrize("args, message", [
    (("-n", "0"), "qfit: error: -n (number of starts) must be >= 1, got 0\n"),
    (("--seed", "-1"), "qfit: error: --seed must be >= 0, got -1\n"),
    (("-j", "0"), "qfit: error: -j (worker processes) must be >= 1, got 0\n"),
])
def test_bad_options(folder, capsys, args, message):
    assert multistart(folder, *args) == 2
    assert capsys.readouterr().err == message


def test_a_project_without_free_unknowns(folder, capsys):
    assert multistart(folder, "-j", "1", project="fixed.qfp") == 2
    assert capsys.readouterr().err == (
        "qfit: error: fixed.qfp: no free unknown to start from elsewhere (every parameter, "
        "initial state, delay and offset is fixed)\n")


def test_two_workers_give_the_same_files(folder, twelve):
    assert multistart(folder, "-n", 12, "-j", 2, "-o", folder / "out2") == 0
    for name in ("p.multistart.yaml", "p.yaml", "p.m", "p.plot", "p.multistart.png"):
        assert (folder / "out2" / name).read_bytes() == (twelve / name).read_bytes(), name
