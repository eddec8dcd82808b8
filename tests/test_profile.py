"""``qfit profile`` (issue 18 items 1 and 5): on a model whose outputs are
linear in its unknowns the profile is exactly the linearised parabola and
the profile interval is the linearised one; two parameters that enter only
as a product have flat profiles, flagged structurally non-identifiable; on
the demo every free parameter gets an interval or a verdict; bad options
are one-line errors."""

from __future__ import annotations

import math

import pytest
import yaml

from fitkit import copy_models, make_data
from qfit.cli import main

LINE = """\
model = models/profiles.py:Line
timing: 1
  0 10 5
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - -1 0 1 inf 1 y
params: 2
  0 a - -10 {a} 10 inf 1 n
  1 b - -10 {b} 10 inf 1 n
outputs: 1
  0 z - data/z.txt n 0.1 0.05 0 y
"""

PRODUCT = """\
model = models/profiles.py:ProductDecay
timing: 1
  0 5 5
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - 0 1 2 inf 1 y
params: 2
  0 a - 0.2 {a} 5 inf 1 n
  1 b - 0.1 {b} 10 inf 1 n
outputs: 1
  0 z_c - data/z_c.txt n 0.1 0.01 0 y
"""


def project(folder, template, truth, start, noise):
    copy_models(folder)
    make_data(folder, template.format(**truth), noise=noise, seed=1)
    path = folder / "fit.qfp"
    path.write_text(template.format(**start))
    return path


@pytest.fixture
def line(tmp_path):
    return project(tmp_path, LINE, dict(a=1, b=0.5), dict(a=0.3, b=0.1), noise=0.02)


def profile(path, *options):
    status = main(["profile", str(path), "-j", "1", "-q", *map(str, options)])
    assert status == 0
    return yaml.safe_load(path.with_suffix(".profile.yaml").read_text())


def test_linear_model_profile_is_the_parabola(line):
    doc = profile(line, "--points", 6, "-a", 1e-10)
    threshold = doc["threshold"]["quantile"] ** 2
    scale = doc["threshold"]["variance_scale"]
    for label in ("a", "b"):
        entry = doc["unknowns"][label]
        value, std = entry["value"], entry["std"]
        assert len(entry["points"]) >= 5
        for point in entry["points"]:
            p = 2 * (point["objective"] - doc["objective"]) / scale
            assert abs(p - ((point["value"] - value) / std) ** 2) < 1e-6 * threshold
        half = entry["linear_interval"][1] - value
        assert half == pytest.approx(doc["threshold"]["quantile"] * std, rel=1e-12)
        for got, want in zip(entry["profile_interval"], entry["linear_interval"]):
            assert abs(got - want) < 1e-6 * half
        assert entry["ends"] == ["threshold", "threshold"]
        assert not entry["practically_non_identifiable"]
        assert not entry["structurally_non_identifiable"]


def test_profile_reuses_an_up_to_date_fit_and_is_deterministic(line):
    profile(line, "--points", 4)
    first = line.with_suffix(".profile.yaml").read_bytes()
    results = line.with_suffix(".yaml").stat().st_mtime_ns
    profile(line, "--points", 4)
    assert line.with_suffix(".yaml").stat().st_mtime_ns == results   # not refitted
    assert line.with_suffix(".profile.yaml").read_bytes() == first
    assert line.with_suffix(".profile.png").stat().st_size > 0


def test_a_side_out_of_time_ends_open(line, capsys):
    """A side stops at --time-limit: the profile stays open on that side, and
    the note says why (a time limit this small ends every side at once)."""
    profile(line, "--points", 4)    # the fit, so that the run below only profiles
    capsys.readouterr()
    assert main(["profile", str(line), "-j", "1", "--time-limit", "1e-9"]) == 0
    out = capsys.readouterr().out
    doc = yaml.safe_load(line.with_suffix(".profile.yaml").read_text())
    for label in ("a", "b"):
        entry = doc["unknowns"][label]
        assert entry["ends"] == ["time", "time"]
        assert [pt["value"] for pt in entry["points"]] == [entry["value"]]   # the optimum
        assert entry["profile_interval"] == [-math.inf, math.inf]
        assert entry["practically_non_identifiable"]
    assert (f"a: the lower side of the profile stays below the threshold up to "
            f"{doc['unknowns']['a']['value']:.6g}, where the side ran out of time (more with "
            "--time-limit): practically non-identifiable") in out


def test_plot_draws_the_profile_only_when_newer_than_the_fit(line, caplog):
    profile(line, "--points", 3)
    figure = line.with_suffix(".profile.png")
    figure.unlink()
    assert main(["plot", str(line), "-q"]) == 0
    assert figure.is_file()
    figure.unlink()
    import os

    stamp = line.with_suffix(".profile.yaml").stat().st_mtime_ns
    os.utime(line.with_suffix(".yaml"), ns=(stamp + 10**9, stamp + 10**9))
    assert main(["plot", str(line)]) == 0
    assert not figure.exists()


def test_product_of_two_parameters_has_flat_profiles(tmp_path, capsys):
    path = project(tmp_path, PRODUCT, dict(a=1, b=1), dict(a=1.5, b=0.8), noise=0.01)
    status = main(["profile", str(path), "-j", "1"])
    out = capsys.readouterr().out
    doc = yaml.safe_load(path.with_suffix(".profile.yaml").read_text())
    a, b = doc["unknowns"]["a"], doc["unknowns"]["b"]
    assert a["structurally_non_identifiable"] and a["practically_non_identifiable"]
    assert a["ends"] == ["bound", "bound"]
    assert a["profile_interval"] == [-math.inf, math.inf]
    assert "a: the profile is flat (the objective changes by less than 0.01 of the " \
           "threshold over 0.2 .. 5): structurally non-identifiable, the data determine " \
           "only a combination with other unknowns" in out
    # b = ab / a stays reachable only while a = ab / b lies within a's bounds [0.2, 5]
    product = a["value"] * b["value"]
    low, high = b["profile_interval"]
    assert not b["practically_non_identifiable"]
    assert 0.9 * product / 5 < low < 1.01 * product / 5
    assert 0.8 * product / 0.2 < high < 1.1 * product / 0.2
    assert status == 0


@pytest.mark.parametrize("options, message", [
    (["--unknowns", "a,bb"], "--unknowns: no free unknown 'bb' (did you mean 'b'?); the free "
                             "unknowns are a, b"),
    (["--unknowns", "zz"], "--unknowns: no free unknown 'zz'; the free unknowns are a, b"),
    (["--points", "1"], "--points must be >= 2, got 1"),
    (["--level", "1"], "--level must lie strictly between 0 and 1, got 1"),
    (["--level", "0"], "--level must lie strictly between 0 and 1, got 0"),
    (["--level", "-0.5"], "--level must lie strictly between 0 and 1, got -0.5"),
    (["-i", "0"], "-i (iterations per point) must be >= 1, got 0"),
    (["--time-limit", "0"], "--time-limit must be a number of seconds > 0, got 0"),
])
def test_bad_options_are_one_line_errors(line, capsys, options, message):
    assert main(["profile", str(line), "-j", "1", *options]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == f"qfit: error: {message}"


@pytest.mark.slow
def test_demo_reports_every_free_parameter(tmp_path):
    from pathlib import Path

    demo = Path(__file__).parents[1] / "projects" / "small_powertrain.qfp"
    from qfit import api

    parameters = [u.label for u in api.load_problem(demo).estimated if u.kind == "param"]
    assert len(parameters) == 13
    status = main(["profile", str(demo), "-o", str(tmp_path), "-j", "2", "-q",
                   "--points", "2", "-t", "1e-6", "-a", "1e-3",
                   "--unknowns", ",".join(parameters)])
    assert status == 0
    doc = yaml.safe_load((tmp_path / "small_powertrain.profile.yaml").read_text())
    assert list(doc["unknowns"]) == parameters
    for label, entry in doc["unknowns"].items():
        low, high = entry["profile_interval"]
        reported = math.isfinite(low) and math.isfinite(high)
        assert reported or entry["practically_non_identifiable"], label
        assert low < entry["value"] < high
