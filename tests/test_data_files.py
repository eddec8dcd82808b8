"""Measurement files in projects: the gain column, the t0 window, channels of
multi-channel files with their own times, and the errors of each."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from fitkit import fit_project, make_data, oscillator_text
from qfit.errors import ProjectError


def parse(text, path="p.qfp"):
    from qfit.project import parse_project

    return parse_project(text, path, check_files=False)


def error_of(text):
    with pytest.raises(ProjectError) as info:
        parse(text)
    return info.value


def with_gains(text, *gains):
    """The oscillator text with a gain column on its two outputs."""
    lines = text.split("\n")
    out = []
    for line in lines:
        if "data/x.txt" in line and gains[0] is not None:
            line += f" {gains[0]}"
        elif "data/f.txt" in line and gains[1] is not None:
            line += f" {gains[1]}"
        out.append(line)
    return "\n".join(out)


# -- the gain column ---------------------------------------------------------

def test_gain_column_takes_numbers_and_named_conversions():
    project = parse(with_gains(oscillator_text(), "2.5", "rpm"))
    assert [o.gain for o in project.outputs] == [2.5, math.pi / 30]
    assert parse(with_gains(oscillator_text(), "kmh", "deg")).outputs[0].gain == 1 / 3.6
    assert parse(with_gains(oscillator_text(), "kmh", "deg")).outputs[1].gain == math.pi / 180
    assert [o.gain for o in parse(oscillator_text()).outputs] == [1.0, 1.0]


def test_an_optional_column_is_in_every_row_or_in_none():
    err = error_of(with_gains(oscillator_text(), "2", None))
    assert err.detail == ("output 1 lacks the optional column 'gain' and the first row of "
                          "'outputs:' (line 14) has it: an optional column is given in every "
                          "row of a block or in none")
    assert err.line == 15
    err = error_of(with_gains(oscillator_text(), None, "2"))
    assert err.detail == ("output 1 has the optional column 'gain' and the first row of "
                          "'outputs:' (line 14) does not: an optional column is given in every "
                          "row of a block or in none")
    assert (err.line, err.col) == (15, 44)


def test_bad_gains_point_at_the_column():
    err = error_of(with_gains(oscillator_text(), "fast", "1"))
    assert err.detail == ("column 'gain' of output 0 must be a number or one of rpm, kmh, deg, "
                          "found 'fast'")
    err = error_of(with_gains(oscillator_text(), "0", "1"))
    assert err.detail == ("gain of output 'position' must be a finite number other than 0 "
                          "(data = gain * file value), found 0")
    err = error_of(with_gains(oscillator_text(), "1", "1 7"))
    assert err.detail.startswith("unexpected extra column '7'; a 'outputs:' row is: number name "
                                 "unit file smooth sampletime sigma f use [gain]")


def test_the_writer_keeps_gains_and_t0():
    from qfit.project.write import format_project

    project = parse("t0 = 12.5\n" + with_gains(oscillator_text(), "kmh", "2"))
    again = parse(format_project(project))
    assert again.t0 == 12.5
    assert [o.gain for o in again.outputs] == [1 / 3.6, 2.0]
    assert "gain" not in format_project(parse(oscillator_text()))


def test_gain_scales_the_file(tmp_path):
    """A file in km/h read with gain kmh fits as the file in m/s does."""
    make_data(tmp_path, oscillator_text(), noise=0.01, seed=2)
    plain = fit_project(_write(tmp_path / "plain.qfp", oscillator_text(k=3.6, c=0.35)))
    scaled = tmp_path / "data" / "x_kmh.txt"
    values = np.loadtxt(tmp_path / "data" / "x.txt")
    scaled.write_text("".join(f"{float(v) * 3.6!r}\n" for v in values))
    text = with_gains(oscillator_text(k=3.6, c=0.35), "kmh", "1")
    gained = fit_project(_write(tmp_path / "gained.qfp",
                                text.replace("data/x.txt", "data/x_kmh.txt")))
    assert plain.converged and gained.converged
    for name in ("k", "c", "d"):
        assert gained.unknown(name).value == pytest.approx(plain.unknown(name).value, rel=1e-9)


def _write(path, text):
    path.write_text(text)
    return path


# -- the t0 window -----------------------------------------------------------

def test_t0_moves_the_horizon_into_the_recording(tmp_path):
    """A 15 s recording; the fit takes 4 .. 14 s, where the true x and v at
    t = 4 are the initial states it must estimate."""
    make_data(tmp_path, oscillator_text(T=15, n=15, fix_delay="y", delay=0, fix_offset="y",
                                        offset=0), noise=0.002, seed=5)
    text = "t0 = 4\n" + oscillator_text(T=10, n=10, k=3.5, c=0.4, fix_delay="y", delay=0,
                                        fix_offset="y", offset=0).replace(
        "1 v m/s -5 0 5 inf 1 y", "1 v m/s -5 0 5 inf 1 n")
    from qfit import api

    problem = api.load_problem(_write(tmp_path / "window.qfp", text))
    # the model's clock starts at t0: nodes 0 .. 10, the samples of 4 .. 14 s
    assert problem.nodes[0] == 0.0 and problem.nodes[-1] == 10.0
    used = problem.residual_sets[0]
    assert used.tau.min() == pytest.approx(0.0) and used.tau.max() == pytest.approx(10.0)
    x = np.loadtxt(tmp_path / "data" / "x.txt")
    np.testing.assert_array_equal(used.observed, x[400:1401])
    result = fit_project(tmp_path / "window.qfp")
    assert result.converged
    for name, truth in (("k", 4.0), ("c", 0.3)):
        unknown = result.unknown(name)
        assert abs(unknown.value - truth) < 4 * unknown.std, (name, unknown.value, unknown.std)
    # the state at t0 is the truth's at t = 4 (simulated from x = 1, v = 0)
    truth = api.simulate(api.load_problem(tmp_path / "truth.qfp", simulation=True))
    at_4 = np.flatnonzero(np.isclose(truth.trajectory.time, 4.0))[0]
    for i, name in enumerate(("x", "v")):
        at_t0 = truth.trajectory.states[i, at_4]
        assert abs(result.unknown(name).value - at_t0) < 4 * result.unknown(name).std


def test_data_that_do_not_cover_the_window_name_what_they_cover(tmp_path):
    make_data(tmp_path, oscillator_text(T=15, n=15))
    text = "t0 = 8\n" + oscillator_text()
    from qfit import api

    with pytest.raises(ProjectError) as info:
        api.load_problem(_write(tmp_path / "late.qfp", text))
    assert info.value.detail == (f"output 'position': {tmp_path / 'data' / 'x.txt'} has 1501 "
                                 "samples at 0.01 s, covering 0 .. 15 s, outside the horizon "
                                 "8 .. 18 s (t0 = 8) of the timing block")


def test_t0_must_be_a_finite_number():
    err = error_of("t0 = soon\n" + oscillator_text())
    assert err.detail == ("t0 is the start of the horizon in the recording's time (s) and must "
                          "be a finite number, found 'soon'")
    assert (err.line, err.col) == (1, 6)
    assert error_of("t0 = inf\n" + oscillator_text()).line == 1


# -- channels of tables, with their own times ---------------------------------

def csv_text(sampletime="0", **changes):
    """The oscillator project reading both outputs from one table data/osc.csv."""
    return (oscillator_text(**changes)
            .replace("data/x.txt n 0.01", f"data/osc.csv:x n {sampletime}")
            .replace("data/f.txt n 0.01", f"data/osc.csv:f n {sampletime}"))


def test_simulate_writes_a_table_the_project_reads_back(tmp_path, capsys):
    from qfit.cli import main

    text = oscillator_text()
    _write(tmp_path / "truth.qfp", text)
    assert main(["simulate", "-q", str(tmp_path / "truth.qfp"), "--write-measurements",
                 str(tmp_path / "data"), "--format", "csv", "-t", "1e-11"]) == 0
    table = (tmp_path / "data" / "truth.csv").read_text().splitlines()
    assert table[0] == "t,position,spring_force" and len(table) == 1002
    assert table[2].startswith("0.01,")
    # channels of a table that does not exist yet need a sampletime to be written
    _write(tmp_path / "csv_truth.qfp", csv_text())
    capsys.readouterr()
    assert main(["simulate", "-q", str(tmp_path / "csv_truth.qfp"), "--write-measurements",
                 str(tmp_path / "data"), "--format", "csv"]) == 2
    assert capsys.readouterr().err.startswith(
        f"qfit: error: {tmp_path / 'csv_truth.qfp'}:14:33: output 'position': sampletime 0 "
        "takes the times from data/osc.csv, which does not exist yet; give the time between "
        "the samples to write\n")
    # under the project's own channel names, read back with the times from the file
    _write(tmp_path / "csv_truth.qfp", csv_text("0.01"))
    assert main(["simulate", "-q", str(tmp_path / "csv_truth.qfp"), "--write-measurements",
                 str(tmp_path / "data"), "--format", "csv", "-t", "1e-11"]) == 0
    assert (tmp_path / "data" / "osc.csv").read_text().splitlines()[0] == "t,x,f"
    make_data(tmp_path, text)                    # the same data as text files
    from qfit import api

    table_problem = api.load_problem(_write(tmp_path / "csv.qfp", csv_text()))
    text_problem = api.load_problem(tmp_path / "truth.qfp")
    for a, b in zip(table_problem.residual_sets, text_problem.residual_sets):
        np.testing.assert_array_equal(a.observed, b.observed)
        np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-15)


def test_non_uniform_sample_times_carry_the_residuals(tmp_path):
    """A logger that samples every 8-12 ms: residuals at those times, and the
    fit recovers the truth."""
    rng = np.random.default_rng(3)
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.008, 0.012, 1100))])
    times = times[times <= 10.0 + 0.02]
    (tmp_path / "data").mkdir()
    from qfit.io.csvdata import write_csv

    write_csv(tmp_path / "data" / "osc.csv", [("x", times, np.zeros_like(times)),
                                             ("f", times, np.zeros_like(times))])
    _write(tmp_path / "truth.qfp", csv_text())
    from qfit.cli import main

    assert main(["simulate", "-q", str(tmp_path / "truth.qfp"), "--write-measurements",
                 str(tmp_path / "data"), "--format", "csv", "--noise", "0.005", "--seed", "1",
                 "-t", "1e-11"]) == 0
    from qfit import api

    path = _write(tmp_path / "fit.qfp", csv_text(k=3.5, c=0.4))
    problem = api.load_problem(path)
    used = problem.residual_sets[0]
    inside = times[(times >= 0.1 - 1e-12) & (times <= 10.0 - 0.1 + 1e-12)]  # delay range 0.1
    np.testing.assert_array_equal(used.tau, inside)
    result = fit_project(path)
    assert result.converged
    for name, truth in (("k", 4.0), ("c", 0.3), ("d", 0.1)):
        unknown = result.unknown(name)
        assert abs(unknown.value - truth) < 4 * unknown.std, (name, unknown.value)


def test_controls_are_interpolated_over_their_own_times():
    from qfit.integrate import SampledControl

    times = np.array([0.0, 0.3, 0.35, 1.0])
    values = np.array([1.0, 2.0, -1.0, 0.5])
    control = SampledControl.from_times([(times, values)])
    t = np.linspace(-0.5, 1.5, 41)
    np.testing.assert_array_equal(control(t)[0], np.interp(t, times, values))
    np.testing.assert_array_equal(control.breakpoints, times)
    with pytest.raises(ValueError, match="times must increase strictly"):
        SampledControl.from_times([(np.array([0.0, 0.0]), np.array([1.0, 2.0]))])


def test_a_timed_control_drives_the_model_as_the_same_samples_in_a_text_file(tmp_path):
    from qfit import api
    from qfit.io.csvdata import write_csv
    from fitkit import copy_models

    copy_models(tmp_path)
    dt = 0.05
    u = np.sin(np.arange(101) * dt * 3.0)
    (tmp_path / "u.txt").write_text("".join(f"{float(v)!r}\n" for v in u))
    write_csv(tmp_path / "u.csv", [("u", np.arange(101) * dt, u)])
    text = _driven(u_file="u.txt", u_dt=dt)
    plain = api.simulate(api.load_problem(_write(tmp_path / "a.qfp", text), simulation=True))
    timed = api.simulate(api.load_problem(
        _write(tmp_path / "b.qfp", _driven(u_file="u.csv:u", u_dt=0)), simulation=True))
    np.testing.assert_allclose(timed.trajectory.states, plain.trajectory.states, rtol=1e-13,
                               atol=1e-15)




def _driven(**control) -> str:
    """The driven decay, everything fixed, simulated for 5 s from c = 1."""
    from fitkit import driven_decay_text

    return driven_decay_text(T=5, c0=1, k=0.5, b=2, fix="y", **control)


def test_a_table_that_does_not_cover_the_horizon_says_what_it_covers(tmp_path):
    from qfit import api
    from qfit.io.csvdata import write_csv

    (tmp_path / "data").mkdir()
    times = np.arange(501) * 0.01 + 2.0
    write_csv(tmp_path / "data" / "osc.csv", [("x", times, np.ones(501)),
                                             ("f", times, np.ones(501))])
    with pytest.raises(ProjectError) as info:
        api.load_problem(_write(tmp_path / "p.qfp", csv_text()))
    assert info.value.detail == (f"output 'position': {tmp_path / 'data' / 'osc.csv'} has 501 "
                                 "samples covering 2 .. 7 s, shorter than the horizon 10 s of "
                                 "the timing block")
    assert info.value.line == 14


def test_a_missing_channel_suggests_the_nearest_name(tmp_path):
    from qfit import api
    from qfit.errors import DataError
    from qfit.io.csvdata import write_csv

    (tmp_path / "data").mkdir()
    times = np.arange(1001) * 0.01
    write_csv(tmp_path / "data" / "osc.csv", [("xx", times, np.ones(1001)),
                                             ("f", times, np.ones(1001))])
    with pytest.raises(DataError) as info:
        api.load_problem(_write(tmp_path / "p.qfp", csv_text()))
    assert "'x'" in str(info.value) and "did you mean 'xx'?" in str(info.value)


def test_a_table_read_as_one_value_per_line_gets_a_hint(tmp_path):
    from qfit import api
    from qfit.errors import DataError
    from qfit.io.csvdata import write_csv

    (tmp_path / "data").mkdir()
    write_csv(tmp_path / "data" / "x.csv", [("x", np.arange(1001) * 0.01, np.ones(1001))])
    make_data(tmp_path, oscillator_text())
    text = oscillator_text().replace("data/x.txt", "data/x.csv")
    with pytest.raises(DataError) as info:
        api.load_problem(_write(tmp_path / "p.qfp", text))
    assert str(info.value) == (f"{tmp_path / 'data' / 'x.csv'}:1: expected one number per "
                               "line, found 't,x'; to read one channel of a table, name it "
                               "after the file: data/x.csv:CHANNEL")


def test_the_project_knows_every_multi_channel_format():
    from qfit.data.formats import FORMATS
    from qfit.project.types import MULTI_CHANNEL_SUFFIXES, split_source

    assert set(MULTI_CHANNEL_SUFFIXES) == set(FORMATS)
    assert split_source("runs/drive.MF4:n_mot@2") == ("runs/drive.MF4", "n_mot@2")
    assert split_source("C:data.txt") == ("C:data.txt", None)
    assert split_source("drive.csv") == ("drive.csv", None)
    assert split_source("drive.csv:") == ("drive.csv:", None)


# -- the cache, for every format ----------------------------------------------

def _table(folder, fmt):
    """A file of format ``fmt`` with channels 'speed' (on a 1 ms raster from
    0.5 s) and 'odd rate/x' (jittered times), and what it holds."""
    import formatkit

    rng = np.random.default_rng(7)
    n = 2000
    times = 0.5 + np.arange(n) * 0.001
    jittered = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    speed, other = rng.normal(size=n), rng.normal(size=n)
    if fmt == "csv":
        path = formatkit.write_csv(folder / "drive.csv", ["t", "speed"],
                                   zip(times, speed))
        return path, {"speed": (times, speed)}
    if fmt == "mat":
        path = formatkit.write_mat(folder / "drive.mat", {"t": times, "speed": speed})
        return path, {"speed": (times, speed)}
    path = formatkit.write_mdf(folder / "drive.mf4", [
        {"times": times, "channels": {"speed": speed}},
        {"times": jittered, "channels": {"odd rate/x": other}}])
    return path, {"speed": (times, speed), "odd rate/x": (jittered, other)}


@pytest.fixture
def cache_everything(monkeypatch, tmp_path):
    from qfit.data import channels

    monkeypatch.setattr(channels, "CACHE_MIN_BYTES", {"csv": 0, "mat": 0, "mdf": 0})
    monkeypatch.delenv("QFIT_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


@pytest.mark.parametrize("fmt", ["csv", "mat", "mdf"])
def test_every_format_goes_through_the_cache(tmp_path, fmt, cache_everything):
    from qfit.data.channels import ChannelRequest, load_channels

    path, expected = _table(tmp_path, fmt)
    requests = [ChannelRequest(name) for name in expected]
    first = load_channels(path, requests)
    entries = sorted((tmp_path / ".qfit-cache").iterdir())
    assert len(entries) == len(requests)
    assert all(e.name.startswith(f"{path.name}.") and e.suffix == ".h5" for e in entries)
    again = load_channels(path, requests)
    for (name, (times, values)), a, b in zip(expected.items(), first, again):
        assert not a.from_cache and b.from_cache
        for series in (a, b):
            assert np.array_equal(series.values, values), name
            np.testing.assert_allclose(series.times(), times, rtol=0, atol=1e-9)
            assert series.timed and series.channel == name
        assert a.regular == b.regular == (name == "speed")
        assert a.first_index == b.first_index == (500 if name == "speed" else 0)
    # smoothing is an option of the key: a second entry, the raw one stays
    smooth = load_channels(path, [ChannelRequest("speed", smooth=True)])[0]
    assert not smooth.from_cache and len(list((tmp_path / ".qfit-cache").iterdir())) == \
        len(requests) + 1
    if fmt != "mdf":   # asammdf stamps the time of writing into the file
        _table(tmp_path, fmt)   # the same content written again: still cached
        assert load_channels(path, requests)[0].from_cache


def test_a_changed_or_corrupt_table_is_read_again(tmp_path, cache_everything, caplog):
    from qfit.data.channels import ChannelRequest, load_channels
    import formatkit

    path, _ = _table(tmp_path, "csv")
    request = [ChannelRequest("speed")]
    load_channels(path, request)
    formatkit.write_csv(path, ["t", "speed"], [(0.0, 1.0), (1.0, 2.0)])
    changed = load_channels(path, request)[0]
    assert not changed.from_cache and list(changed.values) == [1.0, 2.0]
    entry = next((tmp_path / ".qfit-cache").iterdir())
    entry.write_bytes(entry.read_bytes()[:100])
    with caplog.at_level("WARNING", logger="qfit.data"):
        rebuilt = load_channels(path, request)[0]
    assert not rebuilt.from_cache and list(rebuilt.values) == [1.0, 2.0]
    assert "is corrupt" in caplog.text
    assert load_channels(path, request)[0].from_cache


def test_channels_of_one_file_share_one_hash_and_one_read(tmp_path, cache_everything,
                                                          monkeypatch):
    from qfit.data import cache, channels, formats

    path, expected = _table(tmp_path, "mdf")
    reads, hashes = [], []
    real_read, real_digest = formats.read_channels, cache.start_digest
    monkeypatch.setattr(formats, "read_channels",
                        lambda p, names: reads.append(list(names)) or real_read(p, names))
    monkeypatch.setattr(cache, "start_digest",
                        lambda p: hashes.append(1) or real_digest(p))
    requests = [channels.ChannelRequest(name) for name in expected]
    channels.load_channels(path, requests)
    assert reads == [list(expected)] and len(hashes) == 1
    reads.clear()
    assert all(s.from_cache for s in channels.load_channels(path, requests))
    assert reads == []


def test_a_small_table_bypasses_the_cache(tmp_path, monkeypatch):
    from qfit.data.channels import ChannelRequest, load_channels

    monkeypatch.setenv("QFIT_CACHE_DIR", str(tmp_path / "cache"))
    path, _ = _table(tmp_path, "csv")
    assert path.stat().st_size < 256 * 1024
    for _ in range(2):
        assert not load_channels(path, [ChannelRequest("speed")])[0].from_cache
    assert not (tmp_path / "cache").exists()
