"""PROJECT.yaml: content, determinism, agreement with PROJECT.m (read by
Octave and by our own .m parser), written for unconverged fits too."""

from __future__ import annotations

import functools
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from qfit.io.matlab import format_matlab
from qfit.io.summary import (FORMAT, SummaryError, dump_yaml, format_summary, parse_matlab,
                             read_summary, result_from_summary, summary_dict)
from resultkit import fit, synthetic_result, write_project


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """One converged fit of the small oscillator: (project path, results folder)."""
    folder = tmp_path_factory.mktemp("summary")
    project = write_project(folder)
    assert fit(project, "-o", folder / "out") == 0
    return project, folder / "out"


def test_fit_writes_yaml_beside_m(fitted):
    project, out = fitted
    data = yaml.safe_load((out / "osc.yaml").read_text())
    assert data["format"] == FORMAT
    assert data["project"] == "osc.qfp" and data["model"] == "DeadZoneOscillator"
    assert data["converged"] is True and data["status"] == "converged"
    from qfit import __version__
    assert data["version"] == __version__
    assert list(data["params"]) == ["k", "c", "d"]
    k = data["params"]["k"]
    assert abs(k["value"] - 4.0) < 10 * k["std"] + 1e-3 and k["std"] > 0
    assert k["ci"][0] < k["value"] < k["ci"][1]
    assert k["fixed"] is False and k["at_bound"] is False
    assert data["params"]["d"]["fixed"] is True
    assert set(data["delays"]) == set(data["offsets"]) == {"position", "spring_force"}
    assert data["outputs"]["position"]["used"] is True
    assert data["outputs"]["spring_force"]["used"] is False
    n = data["outputs"]["position"]["n"]
    l2 = data["outputs"]["position"]["weighted_l2"]
    assert data["outputs"]["position"]["weighted_l2_per_sample"] == pytest.approx(l2 / n ** 0.5)
    assert data["options"] == {"integrator_tol": 1e-8, "kkt_tol": 1e-6, "levenberg": 0.0,
                               "max_iter": 100, "warm_start": False}
    names = data["covariance_names"]
    assert names == ["x", "k", "c", "delay(position)", "offset(position)"]
    assert len(data["correlation"]) == len(names)
    assert all(row[i] == pytest.approx(1.0) for i, row in enumerate(data["correlation"]))


def test_yaml_is_deterministic_and_has_no_paths(fitted, tmp_path):
    project, out = fitted
    assert fit(project, "-o", tmp_path) == 0
    first, second = (out / "osc.yaml").read_bytes(), (tmp_path / "osc.yaml").read_bytes()
    assert first == second
    text = first.decode()
    assert str(project.parent) not in text and str(tmp_path) not in text
    assert "/tmp" not in text
    assert not re.search(r"\d{4}-\d\d-\d\d|\d\d:\d\d:\d\d", text)  # no dates or times


def test_m_and_yaml_agree_through_our_parser(fitted):
    _, out = fitted
    from_m, from_yaml = read_summary(out / "osc.m"), read_summary(out / "osc.yaml")
    assert from_m == from_yaml


def _octave_json(m_file):
    script = f"source('{m_file}'); disp(jsonencode(qfit));"
    done = subprocess.run(["octave", "--no-gui", "--quiet", "--no-window-system", "--eval",
                           script], capture_output=True, text=True, timeout=120)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    assert lines, f"octave printed no JSON:\n{done.stdout}\n{done.stderr}"
    return json.loads(lines[-1])


def _same(octave_value, yaml_value):
    """Octave's jsonencode writes NaN and Inf as null and [] for an undefined value."""
    if yaml_value is None:
        return octave_value in (None, [])
    if isinstance(yaml_value, float) and not math.isfinite(yaml_value):
        return octave_value is None
    if isinstance(yaml_value, bool):
        return octave_value is yaml_value
    if isinstance(yaml_value, list):
        return (isinstance(octave_value, list) and len(octave_value) == len(yaml_value)
                and all(_same(a, b) for a, b in zip(octave_value, yaml_value)))
    return octave_value == yaml_value  # 17 significant digits: exact round trip


@pytest.mark.skipif(shutil.which("octave") is None, reason="octave is not installed")
def test_octave_reads_the_m_file_as_the_yaml_says(fitted, tmp_path):
    _, out = fitted
    # a second case with quotes in strings, Inf bounds, fixed entries, undefined
    # statistics, a name MATLAB must clean, null directions
    synthetic = synthetic_result(with_trajectory=False)
    (tmp_path / "syn.m").write_text(format_matlab(synthetic))
    (tmp_path / "syn.yaml").write_text(format_summary(synthetic))
    for m_file, yaml_file in ((out / "osc.m", out / "osc.yaml"),
                              (tmp_path / "syn.m", tmp_path / "syn.yaml")):
        octave = _octave_json(m_file)
        data = yaml.safe_load(yaml_file.read_text())
        compared = 0
        for key in ("project", "model", "version", "status", "message", "converged",
                    "iterations", "objective", "chi2", "n_residuals", "n_estimated", "dof",
                    "variance_factor", "variance_factor_applied", "goodness_of_fit",
                    "confidence_level"):
            assert _same(octave[key], data[key]), (m_file, key, octave[key], data[key])
            compared += 1
        for key, value in data["options"].items():
            assert _same(octave["options"][key], value)
        for group in ("params", "states", "delays", "offsets", "outputs"):
            by_name = {entry["name"]: entry for entry in octave[group].values()}
            assert list(by_name) == list(data[group]), (m_file, group)
            for name, entry in data[group].items():
                for field, value in entry.items():
                    assert _same(by_name[name][field], value), (m_file, group, name, field,
                                                                by_name[name][field], value)
                    compared += 1
        for key in ("covariance", "correlation"):
            matrix = octave[key]
            if len(data[key]) == 1:  # jsonencode writes a 1x1 matrix as a number
                matrix = [[matrix]]
            assert _same(matrix, data[key])
        names = octave["covariance_names"]
        assert _same(names if isinstance(names, list) else [names], data["covariance_names"])
        assert _same(octave["null_directions"], data["null_directions"])
        assert compared > 50


def test_synthetic_round_trips_through_both_formats():
    result = synthetic_result(with_trajectory=False)
    expected = summary_dict(result)
    assert yaml.safe_load(format_summary(result)) == expected
    from_m = parse_matlab(format_matlab(result))
    assert from_m == expected
    assert from_m["message"] == "converged: it's the 'KKT' measure"
    assert from_m["params"]["d-zone"]["fixed"] is True
    assert from_m["states"]["x"]["bounds"] == [-5.0, math.inf]
    assert from_m["variance_factor"] is None and from_m["goodness_of_fit"] is None
    assert from_m["null_directions"] == [["k", "c"]]
    # and back to a FitResult (what qfit plot uses)
    again = result_from_summary(expected)
    assert again.unknown("k").value == result.unknown("k").value
    assert again.unknown("delay(position)").at_bound is True
    assert again.covariance_names == result.covariance_names
    assert (again.correlation == result.correlation).all()
    assert format_summary(again) == format_summary(result)


def test_no_unknowns_and_one_unknown():
    from dataclasses import replace

    import numpy as np

    result = synthetic_result(with_trajectory=False)
    empty = replace(result, covariance_names=(), covariance=np.zeros((0, 0)),
                    correlation=np.zeros((0, 0)), null_directions=())
    assert parse_matlab(format_matlab(empty)) == summary_dict(empty)
    one = replace(result, covariance_names=("k",), covariance=np.array([[2e-6]]),
                  correlation=np.array([[1.0]]), null_directions=(("k",),))
    parsed = parse_matlab(format_matlab(one))
    assert parsed == summary_dict(one)
    assert parsed["covariance"] == [[2e-6]] and parsed["null_directions"] == [["k"]]


def test_unconverged_fit_writes_yaml_marked(tmp_path):
    project = write_project(tmp_path, k_init=6.0, c_init=0.1)
    assert fit(project, "-i", "1") == 3
    data = read_summary(tmp_path / "osc.yaml")
    assert data["converged"] is False and data["status"] != "converged"
    assert read_summary(tmp_path / "osc.m") == data


@pytest.mark.parametrize("text, suffix", [
    ("not: [valid", ".yaml"), ("a: 1\n", ".yaml"), ("qfit.x = ;\n", ".m"),
    ("disp(1);\n", ".m"), ("", ".m"),
])
def test_unreadable_result_files(tmp_path, text, suffix):
    path = tmp_path / f"r{suffix}"
    path.write_text(text)
    with pytest.raises(SummaryError) as info:
        read_summary(path)
    assert str(path) in str(info.value) and info.value.exit_status == 2
    with pytest.raises(SummaryError, match="not found"):
        read_summary(tmp_path / "missing.yaml")


def test_names_that_clean_to_the_same_matlab_field_stay_distinct():
    from qfit.io.matlab import unique_field_names

    assert unique_field_names(["a-b", "a_b", "a.b", "1x", "k"]) == ["a_b", "a_b_2", "a_b_3",
                                                                    "x_1x", "k"]


def test_damaged_summary_value_is_an_input_error():
    from qfit.io.summary import SummaryError, result_from_summary

    with pytest.raises(SummaryError, match="x.yaml: not a qfit result file \\(a value of the "
                                           "wrong type"):
        result_from_summary({"objective": "abc"}, path="x.yaml")


# ----------------------------------------------------------------------------- the YAML writer
# format_summary writes the YAML with its own emitter (qfit.io.summary.dump_yaml),
# not with PyYAML; it must write exactly what this Dumper (the one it replaced) writes.


@functools.lru_cache(maxsize=None)
def _reference_dumper():
    class Dumper(yaml.SafeDumper):
        """Mappings in block style, lists (vectors, matrix rows, names) in flow style."""

    def represent_list(dumper, data):
        flow = all(not isinstance(v, list) for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    def represent_dict(dumper, data):
        return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=False)

    Dumper.add_representer(list, represent_list)
    Dumper.add_representer(dict, represent_dict)
    return Dumper


def _reference(data) -> str:
    return yaml.dump(data, Dumper=_reference_dumper(), sort_keys=False, allow_unicode=True,
                     width=1 << 16)


def _assert_same_as_pyyaml(data):
    expected = _reference(data)
    assert dump_yaml(data) == expected
    return expected


def _body(text: str) -> str:
    header, body = text.split("\n", 1)
    assert header.startswith("# qfit ")
    return body


def test_writer_matches_pyyaml_on_fit_results(fitted, tmp_path):
    from dataclasses import replace

    import numpy as np

    _, out = fitted
    written = (out / "osc.yaml").read_text(encoding="utf-8")
    data = read_summary(out / "osc.yaml")  # floats read back exactly
    assert _assert_same_as_pyyaml(data) == _body(written)

    project = write_project(tmp_path, k_init=6.0, c_init=0.1)
    assert fit(project, "-i", "1") == 3  # unconverged
    written = (tmp_path / "osc.yaml").read_text(encoding="utf-8")
    assert _assert_same_as_pyyaml(read_summary(tmp_path / "osc.yaml")) == _body(written)

    result = synthetic_result(with_trajectory=False)
    empty = replace(result, covariance_names=(), covariance=np.zeros((0, 0)),
                    correlation=np.zeros((0, 0)), null_directions=(), options={})
    one = replace(result, covariance_names=("k",), covariance=np.array([[2e-6]]),
                  correlation=np.array([[1.0]]), null_directions=(("k",),))
    odd = replace(result, project="yes", model="models/a b.py:Odd", version="1e3",
                  message="it's \"odd\": 100% (ok)\n#2 - x\ttab ünïcødé",
                  objective=math.nan, chi2=math.inf, confidence_level=1e16,
                  unknowns=tuple(replace(e, unit=u) for e, u in
                                  zip(result.unknowns, ["1/min", "mol/l", "N m", "", "~",
                                                         "null", "- m"])))
    for r in (result, empty, one, odd):
        text = format_summary(r)
        assert _body(text) == _assert_same_as_pyyaml(summary_dict(r))
        assert _nan_free(yaml.safe_load(text)) == _nan_free(summary_dict(r))


def _nan_free(data):
    """nan != nan: compare nan as a marker."""
    if isinstance(data, dict):
        return {k: _nan_free(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_nan_free(v) for v in data]
    if isinstance(data, float) and data != data:
        return "<nan>"
    return data


TRICKY = ["yes", "No", "ON", "off", "null", "Null", "~", "", " ", "  ", "1e3", "1.0e3", "1.5",
          ".5", "1_000", "0x1f", "0b101", "017", "-1", "+1", "1:20", "190:20:30.15", ".inf",
          "-.Inf", ".NaN", "2001-12-14", "2001-12-14t21:59:43.10-05:00", "=", "<<", "!", "&",
          "*", " a", "a ", "a: b", "a:b", "a :b", ":a", "?", "? a", "-", "- x", "-x", "--- a",
          "...", "..x", "#x", "a #x", "a#x", "it's", "'q'", '"q"', "[a]", "{a}", "a, b", "a,b",
          "%x", "@x", "`x", "|", ">", "1/min", "mol/l", "N m", "models/consecutive.py:Consecutive",
          "delay(position)", "converged: the KKT measure (predicted ...) fell below",
          "a\nb", "a\n", "\na", "a\n\nb", "a \nb", "a\n b", "a\tb", "\t", "\x00", "\x07", "\x1b",
          "\x7f", "\x85", "\xa0", "\u2028", "\u2029", "\ufeff", "\ufffe", "é", "ü m", "μs",
          "日本語", "😀", "a😀b", "\U0010ffff", "\\", "\\n", "x" * 122, "x" * 123, "x" * 200,
          "a\x85b", "a\u2028b", "\r", "a\rb", "0.1.0", "0.1.0\n", "09", "00", "0", "0190",
          ".", "..", "1.", "1..2", "true\n", "~\n", "!\n", "12:30", "1_0", "+", "+.inf",
          ".5e+3", "1.0e+3", "2001-1-1 1:00:00", "2001-12-14 21:59:43.10 -5"]

YAML_ALPHABET = (" \t\n\r:#-?,[]{}'\"!&*|>%@`~.=<_+/()0123456789abexyzTNn"
                 "\x00\x07\x1b\x7f\x85\xa0\u2028\u2029\ufeff\ufffe\ufffd\u00e9\u03bc\u65e5"
                 "\U0001f600\U0010ffff")

texts = st.one_of(st.sampled_from(TRICKY), st.text(alphabet=YAML_ALPHABET, max_size=12),
                  st.text(alphabet="0123456789._-+:eEx \n", max_size=8), st.text(max_size=20))
floats = st.one_of(st.floats(), st.sampled_from([math.inf, -math.inf, math.nan, -0.0, 0.0,
                                                  1e-300, 5e-324, 1e16, 1e17, -1e16, 1e-8,
                                                  1.5e300, 1.7976931348623157e308, 0.1, 3.0]))
scalars = st.one_of(texts, floats, st.integers(), st.integers(-10, 10), st.booleans(),
                    st.none())
vectors = st.lists(scalars, max_size=5)
matrices = st.lists(st.lists(floats, max_size=4), max_size=4)
nested = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(texts, inner, max_size=4), max_leaves=12)
values = st.one_of(scalars, vectors, matrices, nested, st.just({}).map(dict),
                   st.just([]).map(list))
entries = st.dictionaries(texts, values, max_size=6)
summaries = st.fixed_dictionaries(
    {"format": st.just(FORMAT), "project": texts, "model": texts, "message": texts,
     "converged": st.booleans(), "iterations": st.integers(), "objective": floats,
     "variance_factor": st.one_of(st.none(), floats),
     "options": st.dictionaries(texts, scalars, max_size=5),
     "params": st.dictionaries(texts, entries, max_size=4),
     "outputs": st.dictionaries(texts, entries, max_size=3),
     "covariance_names": st.lists(texts, max_size=4), "covariance": matrices,
     "null_directions": st.lists(st.lists(texts, max_size=3), max_size=3)})


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(summaries)
@example({"format": FORMAT, "project": "", "model": " a", "message": "a\n b",
          "converged": True, "iterations": 0, "objective": -0.0, "variance_factor": None,
          "options": {}, "params": {"": {"": []}, "x" * 123: {"a\nb": {}}}, "outputs": {},
          "covariance_names": [], "covariance": [[]], "null_directions": [["~", "a: b"]]})
def test_writer_matches_pyyaml_on_summary_shaped_data(data):
    _assert_same_as_pyyaml(data)


@settings(max_examples=1000, deadline=None)
@given(texts)
def test_plain_text_resolves_as_pyyaml_resolves_it(text):
    from yaml.nodes import ScalarNode

    from qfit.io.summary import _resolves_to_other_tag

    tag = yaml.resolver.Resolver().resolve(ScalarNode, text, (True, False))
    assert _resolves_to_other_tag(text) == (tag != "tag:yaml.org,2002:str")


@settings(max_examples=300, deadline=None)
@given(st.one_of(nested, st.dictionaries(texts, nested, max_size=5)))
def test_writer_matches_pyyaml_on_any_nesting(data):
    _assert_same_as_pyyaml(data)


@pytest.mark.parametrize("text", [
    "word " * 14000, "it's " * 14000, "tab\t " * 12000 + "\n", "a\n" * 10 + "b " * 33000,
    "x" * 70000, ("a" * 65530 + " ") * 3])
def test_writer_matches_pyyaml_on_lines_past_the_width(text):
    # strings (plain, single and double quoted) and flow sequences are folded
    # at the width; the summary never gets there, but the writer must still agree
    _assert_same_as_pyyaml({"message": text, "k": {text[:30]: [text, 1.0]}})
    _assert_same_as_pyyaml({"names": [text[:50]] * 2000, "row": [[0.1] * 7000]})


def test_format_summary_does_not_import_yaml():
    tests = Path(__file__).resolve().parent
    code = (f"import sys; sys.path.insert(0, {str(tests)!r})\n"
            "from resultkit import synthetic_result\n"
            "import qfit.io.summary\n"
            "text = qfit.io.summary.format_summary(synthetic_result(with_trajectory=False))\n"
            "assert text.startswith('# qfit ')\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('yaml', '_yaml')))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
