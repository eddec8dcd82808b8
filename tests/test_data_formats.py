"""qfit.data.formats: multi-channel CSV/TSV, MATLAB and MDF files -> channels
with sample times, and a one-line error for every kind of bad file."""

from __future__ import annotations

import csv
import re
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from formatkit import Cell, Struct, write_csv, write_mat, write_mat73, write_mdf, write_text
from qfit.data.formats import Channel, channel_names, format_of, read_channels
from qfit.data.formats import csvtable
from qfit.errors import DataError


def error_of(path, names) -> str:
    """The message of the DataError reading ``names`` from ``path`` raises,
    without the path prefix (checked here)."""
    with pytest.raises(DataError) as info:
        read_channels(path, names)
    message = str(info.value)
    assert "\n" not in message
    assert info.value.path == str(path)
    prefix = str(path) if info.value.line is None else f"{path}:{info.value.line}"
    assert message.startswith(prefix + ": ")
    return message[len(str(path)):]


def assert_channel(channel: Channel, values, times) -> None:
    assert channel.values.dtype == np.float64 and channel.values.ndim == 1
    np.testing.assert_array_equal(channel.values, np.asarray(values, dtype=float))
    if times is None:
        assert channel.times is None
    else:
        assert channel.times.dtype == np.float64 and not channel.times.flags.writeable
        np.testing.assert_array_equal(channel.times, np.asarray(times, dtype=float))


# ---------------------------------------------------------------------------
# format by suffix

@pytest.mark.parametrize("name, kind", [
    ("drive.csv", "csv"), ("DRIVE.CSV", "csv"), ("a/b.tsv", "csv"), ("x.Mat", "mat"),
    ("r.mf4", "mdf"), ("r.MF4", "mdf"), ("r.mdf", "mdf"), ("r.mf3", "mdf"),
    ("prey.txt", None), ("inca.dat", None), ("noext", None), ("x.csv.gz", None)])
def test_format_by_suffix(name, kind):
    assert format_of(name) == kind


def test_unknown_suffix_is_an_error(tmp_path):
    path = write_text(tmp_path / "x.txt", "1\n")
    assert error_of(path, ["a"]) == (": is not a multi-channel measurement file: the name must "
                                     "end in one of .csv, .tsv, .mat, .mf4, .mdf, .mf3")


def test_missing_file_and_directory(tmp_path):
    assert error_of(tmp_path / "none.csv", ["a"]) == (
        ": cannot read measurement file: No such file or directory (check the file name in "
        "the project file)")
    folder = tmp_path / "d.mat"
    folder.mkdir()
    assert error_of(folder, ["a"]) == ": is a directory, expected a measurement file"


# ---------------------------------------------------------------------------
# CSV / TSV

def test_csv_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.001, 0.1, 50))
    data = rng.standard_normal((50, 3)) * 10.0 ** rng.integers(-200, 200, (50, 3))
    path = write_csv(tmp_path / "d.csv", ["time", "a", "b", "c"],
                     [[t, *row] for t, row in zip(times, data)])
    channels = read_channels(path, ["c", "a"])
    assert list(channels) == ["c", "a"]
    assert_channel(channels["a"], data[:, 0], times)
    assert_channel(channels["c"], data[:, 2], times)
    assert channels["a"].times is channels["c"].times
    assert channels["a"].values.flags.writeable and channels["a"].values.flags.c_contiguous
    assert channel_names(path) == ["time", "a", "b", "c"]


@pytest.mark.parametrize("delimiter", [",", ";", "\t"])
@pytest.mark.parametrize("quoting", [csv.QUOTE_MINIMAL, csv.QUOTE_ALL])
@pytest.mark.parametrize("ending", ["\n", "\r\n"])
def test_csv_dialects(tmp_path, delimiter, quoting, ending):
    path = write_csv(tmp_path / "d.tsv", ["t", "x", "y"],
                     [[0.0, 1.5, ""], [0.25, "nan", -2.0], [0.5, "NaN", 1e-300]],
                     delimiter=delimiter, quoting=quoting, lineterminator=ending, bom=True)
    channels = read_channels(path, ["x", "y"])
    assert_channel(channels["x"], [1.5, np.nan, np.nan], [0, 0.25, 0.5])
    assert_channel(channels["y"], [np.nan, -2.0, 1e-300], [0, 0.25, 0.5])


def test_whitespace_separated_table(tmp_path):
    path = write_text(tmp_path / "w.csv", '  t  "engine speed"   v\n 0   1  2 \n1\t3\t  4\n\n \n')
    channels = read_channels(path, ["engine speed", "v"])
    assert_channel(channels["engine speed"], [1, 3], [0, 1])
    assert_channel(channels["v"], [2, 4], [0, 1])


def test_delimiter_is_the_most_frequent_outside_quotes(tmp_path):
    path = write_text(tmp_path / "s.csv", 't;"a,b,c";d\n0;1;2\n1;3;4\n')
    assert channel_names(path) == ["t", "a,b,c", "d"]
    assert_channel(read_channels(path, ["a,b,c"])["a,b,c"], [1, 3], [0, 1])


@pytest.mark.parametrize("header, time_column", [
    ("x,Time,time,t", "t"), ("x,Time,time", "time"), ("x,y,Time", "Time"), ("x,y,z", "x")])
def test_time_column(tmp_path, header, time_column):
    names = header.split(",")
    column = names.index(time_column)
    rows = [[float(10 * r + c) if c == column else float(r * 100 + c) for c in range(len(names))]
            for r in range(3)]
    path = write_csv(tmp_path / "t.csv", names, rows)
    other = next(n for n in names if n != time_column)
    channels = read_channels(path, [other, time_column])
    times = [10.0 * r + column for r in range(3)]
    assert_channel(channels[time_column], times, times)
    assert_channel(channels[other], [r * 100 + names.index(other) for r in range(3)], times)


def test_only_requested_columns_are_converted(tmp_path):
    rows = [[0.0, 1.0, "hello", 2.0], [1.0, 3.0, "a, b", 4.0]]
    many = ["t", "x", "note", "y"] + [f"c{i}" for i in range(6)]
    plain = write_csv(tmp_path / "p.csv", many, [row + [0.0] * 6 for row in rows])
    quoted = write_csv(tmp_path / "q.csv", ["t", "x", "note", "y"], rows, quoting=csv.QUOTE_ALL)
    for path in (plain, quoted):
        channels = read_channels(path, ["y"])
        assert_channel(channels["y"], [2, 4], [0, 1])


def test_trailing_delimiter_and_trailing_blank_lines(tmp_path):
    path = write_text(tmp_path / "e.csv", "t,a,\n0,1,\n1,2,\n\n  \n")
    assert channel_names(path) == ["t", "a"]
    assert_channel(read_channels(path, ["a"])["a"], [1, 2], [0, 1])


def test_last_field_empty_on_last_line_is_kept(tmp_path):
    path = write_text(tmp_path / "e.tsv", "t\ta\tb\n0\t1\t\n1\t2\t\t\n")
    assert error_of(path, ["a"]) == (
        ":3: the row has 4 fields but the header has 3 (fields separated by '\\t')")
    path = write_text(tmp_path / "f.tsv", "t\ta\tb\n0\t1\t\n1\t\t")
    assert_channel(read_channels(path, ["b"])["b"], [np.nan, np.nan], [0, 1])


@pytest.mark.parametrize("text, names, message", [
    ("", ["a"], ": the file is empty; expected a header row of channel names and rows of "
                "numbers"),
    ("t,a\n", ["a"], ":2: no data rows after the header"),
    ("\n0,1\n", ["a"], ":1: the first line is blank; expected a header row of channel names"),
    ("0,1.5,2\n1,2,3\n", ["a"], ":1: the first line holds numbers, not channel names; the file "
                               "needs a header row of channel names (first line: '0,1.5,2')"),
    ("t,a,b,a\n0,1,2,3\n", ["a"], ":1: channel name 'a' appears twice in the header: columns 2 "
                                  "and 4"),
    ("t,a\n0,1\n1,2,3\n", ["a"], ":3: the row has 3 fields but the header has 2 (fields "
                                 "separated by ',')"),
    ("t;a;b\n0;1;2\n1;2\n", ["a"], ":3: the row has 2 fields but the header has 3 (fields "
                                   "separated by ';')"),
    ("t a\n0 1\n1 2 3\n", ["a"], ":3: the row has 3 fields but the header has 2 (fields "
                                 "separated by spaces and tabs)"),
    ("t,a\n0,1\n\n1,2\n", ["a"], ":3: blank line in the data; only trailing blank lines are "
                                 "allowed"),
    ("t,a\n0,1\n1,abc\n", ["a"], ":3: column 'a': expected a number, found 'abc'"),
    ('t,a\n0,1\n1,"x"\n', ["a"], ":3: column 'a': expected a number, found 'x'"),
    ("t;a\n0;1,5\n", ["a"], ":2: column 'a': expected a number, found '1,5' (decimal comma? "
                            "write 1.5, not 1,5)"),
    ("t,a\n0,1_000\n", ["a"], ":2: column 'a': expected a number, found '1_000'"),
    ("t,a\n0,-Inf\n", ["a"], ":2: column 'a': infinite value '-Inf' is not allowed (write nan "
                             "or leave the field empty for a missing value)"),
    ("t,a\n0,1e999\n", ["a"], ":2: column 'a': number out of range for a double, found "
                              "'1e999'"),
    ("t,a\n0,1\n0.5,2\n0.5,3\n", ["a"], ":4: time column 't' is not increasing: 0.5 after 0.5 "
                                        "(times must increase strictly)"),
    ("t,a\n0,1\n2,2\n1,3\n", ["a"], ":4: time column 't' is not increasing: 1.0 after 2.0 "
                                    "(times must increase strictly)"),
    ("t,a\n0,1\n,2\n", ["a"], ":3: time column 't' is empty or nan; every row needs a time"),
    ("t,a\n0,1\nNaN,2\n", ["a"], ":3: time column 't' is empty or nan; every row needs a time"),
    ("x,a\n0,1\nq,2\n", ["a"], ":3: time column 'x': expected a number, found 'q'"),
    ("t,a\n0,1\r1,2\n", ["a"], ":2: carriage return (CR) inside a line; lines separated by CR "
                               "only? use UNIX or Windows line endings"),
    ("t,speed,v\n0,1,2\n", ["sped"], ": no channel 'sped' in the file; did you mean 'speed'?"),
    ("t,a,b,c,d,e,f,g,h\n" + ",".join("0" * 9) + "\n", ["zz"],
     ": no channel 'zz' in the file; its channels are 't', 'a', 'b', 'c', 'd', 'e' and 3 more"),
    (b"t,\xff\n0,1\n", ["a"], ":1: the header is not UTF-8 text; expected a row of channel names"),
])
def test_csv_errors(tmp_path, text, names, message):
    assert error_of(write_text(tmp_path / "bad.csv", text), names) == message


@pytest.mark.parametrize("rows, line, found", [
    ("0,1,2,3,4\n1,2,3\n", 3, 3), ("0,1,2,3,4,5\n1,2,3\n", 2, 6),
    ("0,1,2,3,4\n1,2,3,4,5,6,7\n2,1,2\n", 3, 7)])
def test_ragged_rows_of_a_wide_table(tmp_path, rows, line, found):
    """Few columns asked for: numpy converts only those, qfit counts the fields."""
    path = write_text(tmp_path / "w.csv", "t,a,b,c,d\n" + rows)
    assert error_of(path, ["a"]) == (f":{line}: the row has {found} fields but the header has "
                                     "5 (fields separated by ',')")


def test_first_bad_line_is_reported(tmp_path):
    path = write_text(tmp_path / "b.csv", "t,a,b\n0,1,2\n1,2,y\n2,x,3\n3,4\n")
    assert error_of(path, ["a", "b"]) == ":3: column 'b': expected a number, found 'y'"
    assert error_of(path, ["a"]) == ":4: column 'a': expected a number, found 'x'"


def test_long_bad_field_is_cut(tmp_path):
    path = write_text(tmp_path / "b.csv", "t,a\n0," + "9" * 30 + "x" * 100 + "\n")
    assert error_of(path, ["a"]) == (
        ":2: column 'a': expected a number, found '999999999999999999999999999999xxxxxxxxxx'...")


def test_bad_line_far_into_a_file(tmp_path):
    rows = "".join(f"{i},{i * 0.5}\n" for i in range(3 * csvtable._CHUNK))
    path = write_text(tmp_path / "long.csv", "t,a\n" + rows + "99999,1.0.0\n")
    assert error_of(path, ["a"]) == (f":{3 * csvtable._CHUNK + 2}: column 'a': expected a "
                                     "number, found '1.0.0'")


@pytest.mark.parametrize("body, delimiter, width", [
    (b"0,1,2\n1,,3\n2,4,", ",", 3), (b'"0","1",""\r\n"1","","3"', ",", 3),
    (b"0;1;2;3;4;5\n1;;;;;", ";", 6), (b"0\t1\n1\tnan", "\t", 2), (b" 0  1\n1 2", None, 2)])
def test_common_files_take_the_fast_path(body, delimiter, width):
    layout = csvtable._Layout(list("tabcdefgh"[:width]), delimiter, 0)
    table = csvtable._fast_parse(body, layout, [0, 1])
    assert table is not None
    np.testing.assert_array_equal(table, csvtable._validate(body, layout, [0, 1], "f.csv"))


# The fast path (numpy's parser) may refuse what the slow path accepts (it
# then just costs time), but whatever it accepts the slow path must accept
# with the same values.
_FIELDS = ["1", "-2.5", "3e2", ".5", "nan", "NAN", "", " ", '"', '""', '"7"', ",", ";", "x",
           "inf", "1e999", "\t", "\r", "_", "\v", "+", "e", "0x1"]


@settings(max_examples=500, deadline=None)
@given(st.sampled_from([",", ";", "\t", " "]), st.sampled_from([3, 5]),
       st.lists(st.lists(st.lists(st.sampled_from(_FIELDS), max_size=3).map("".join),
                         min_size=1, max_size=6), min_size=1, max_size=5))
def test_fast_path_accepts_only_what_the_slow_path_accepts(delimiter, width, rows):
    header = ("," if delimiter == " " else delimiter).join("tabcd"[:width])
    header = header.replace(",", " ") if delimiter == " " else header
    data = (header + "\n" + "\n".join(delimiter.join(row) for row in rows)).encode()
    try:
        layout, body = csvtable._split_header(data, "f.csv")
        content = body.rstrip(b" \t\v\f\r\n")
        if not content:
            return
        end = body.find(b"\n", len(content))
        body = (body if end < 0 else body[:end]).removesuffix(b"\r")
    except DataError:
        return
    wanted = [0, 2]
    fast = csvtable._fast_parse(body, layout, wanted)
    if fast is None:
        return
    try:
        slow = csvtable._validate(body, layout, wanted, "f.csv")
    except DataError as error:
        raise AssertionError(f"fast path accepts what the slow path rejects ({error}): "
                             f"{data!r}") from None
    np.testing.assert_array_equal(fast, slow)


# ---------------------------------------------------------------------------
# MATLAB

def test_mat_v5_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.01, 1, 20))
    speed = rng.standard_normal(20)
    path = write_mat(tmp_path / "d.mat", {
        "t": t[:, None], "speed": speed[None, :], "gear": np.arange(20, dtype=np.int16),
        "on": (np.arange(20) % 2).astype(bool), "single": speed.astype(np.float32),
        "time": np.arange(5.0), "slow": np.arange(5.0) * 3, "alone": np.arange(7.0),
        "table": np.ones((2, 3))})
    channels = read_channels(path, ["speed", "gear", "on", "single", "slow", "alone"])
    assert_channel(channels["speed"], speed, t)
    assert_channel(channels["gear"], np.arange(20), t)
    assert_channel(channels["on"], np.arange(20) % 2, t)
    assert_channel(channels["single"], speed.astype(np.float32), t)
    assert_channel(channels["slow"], np.arange(5.0) * 3, np.arange(5.0))   # 't' is too long
    assert_channel(channels["alone"], np.arange(7.0), None)
    assert channels["speed"].times is channels["gear"].times
    assert channel_names(path) == ["t", "speed", "gear", "on", "single", "time", "slow", "alone"]


def test_mat_v4_and_compressed_v7(tmp_path):
    for name, options in (("v4.mat", {"format": "4"}), ("v7.mat", {"do_compression": True})):
        path = write_mat(tmp_path / name, {"a": np.array([1.0, np.nan, 3.0]),
                                           "t": np.array([0.0, 0.5, 1.0])}, **options)
        assert_channel(read_channels(path, ["a"])["a"], [1, np.nan, 3], [0, 0.5, 1])


def test_mat_v73_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    values = rng.standard_normal(30)
    t = np.linspace(0, 3, 30)
    path = write_mat73(tmp_path / "d.mat", {
        "time": t[:, None], "x": values[None, :], "n": np.arange(30, dtype=np.uint32)[:, None],
        "flag": np.array([[True, False] * 15]), "other": np.arange(4.0)[:, None]})
    channels = read_channels(path, ["x", "n", "flag", "other"])
    assert_channel(channels["x"], values, t)
    assert_channel(channels["n"], np.arange(30), t)
    assert_channel(channels["flag"], [1, 0] * 15, t)
    assert_channel(channels["other"], np.arange(4.0), None)
    assert channel_names(path) == ["flag", "n", "other", "time", "x"]     # HDF5: by name


def _mat_variables():
    return {"t": np.arange(3.0), "m": np.ones((2, 3)), "cube": np.ones((2, 2, 2)),
            "c": np.array([1 + 2j, 3, 4]), "e": np.zeros((0, 3))}


@pytest.mark.parametrize("writer", ["v5", "v7.3"])
@pytest.mark.parametrize("name, message", [
    ("m", "variable 'm' is a 2x3 double matrix, not a real numeric vector"),
    ("cube", "variable 'cube' is a 2x2x2 double array, not a real numeric vector"),
    ("c", "variable 'c' is complex (1x3{cls}), not a real numeric vector"),
    ("e", "variable 'e' is empty (0x3 double), not a real numeric vector"),
    ("tt", "no variable 'tt' in the file; did you mean 't'?"),
])
def test_mat_variables_that_are_no_vectors(tmp_path, writer, name, message):
    variables = _mat_variables()
    if writer == "v5":
        path = write_mat(tmp_path / "v.mat", variables)
        message = message.format(cls="")        # a v5 directory does not tell complexity
    else:
        path = write_mat73(tmp_path / "v.mat", {k: np.atleast_2d(v) if v.ndim == 1 else v
                                                for k, v in variables.items()})
        message = message.format(cls=" double")
    assert error_of(path, [name]) == ": " + message


@pytest.mark.parametrize("writer", ["v5", "v7.3"])
def test_mat_struct_cell_char(tmp_path, writer):
    if writer == "v5":
        path = write_mat(tmp_path / "s.mat", {"s": {"f": 1.0},
                                              "c": np.array([1, "x"], dtype=object),
                                              "text": "hello", "t": np.arange(3.0)})
        expected = {"s": "a 1x1 struct", "c": "a 1x2 cell array", "text": "a char array"}
    else:
        path = write_mat73(tmp_path / "s.mat", {"s": Struct(f=np.ones((1, 1))),
                                                "c": Cell([np.ones((1, 1)), "x"]),
                                                "text": "hello", "t": np.arange(3.0)[None, :]})
        expected = {"s": "a struct", "c": "a 1x2 cell array", "text": "a 1x5 char array"}
    for name, what in expected.items():
        assert error_of(path, [name]) == (f": variable '{name}' is {what}, not a real numeric "
                                          "vector")
    assert channel_names(path) == ["t"]


def test_mat_sparse(tmp_path):
    from scipy.sparse import csc_matrix

    path = write_mat(tmp_path / "sp.mat", {"sp": csc_matrix(np.eye(3))})
    assert error_of(path, ["sp"]) == (": variable 'sp' is a 3x3 sparse matrix, not a real "
                                      "numeric vector")


@pytest.mark.parametrize("t, message", [
    ([0, 1, 1, 2], "time variable 't' is not increasing at t(3): 1.0 after 1.0 (times must "
                   "increase strictly)"),
    ([0, 1, np.nan, 2], "time variable 't' has no finite time at t(3) (found nan)"),
    ([0, 1, 2, np.inf], "time variable 't' has no finite time at t(4) (found inf)"),
])
def test_mat_bad_time(tmp_path, t, message):
    path = write_mat(tmp_path / "t.mat", {"t": np.array(t, dtype=float), "a": np.arange(4.0)})
    assert error_of(path, ["a"]) == ": " + message
    path = write_mat73(tmp_path / "t73.mat", {"t": np.array([t], dtype=float),
                                              "a": np.arange(4.0)[None, :]})
    assert error_of(path, ["a"]) == ": " + message


def test_mat_damaged(tmp_path):
    whole = write_mat(tmp_path / "whole.mat", {"a": np.arange(1000.0), "t": np.arange(1000.0)})
    data = whole.read_bytes()
    cut = write_text(tmp_path / "cut.mat", data[:300])
    assert re.fullmatch(r": cannot read the MATLAB file \(.+\); is it a complete, undamaged "
                        r"\.mat file\?", error_of(cut, ["a"]))
    text = write_text(tmp_path / "text.mat", "time,a\n0,1\n")
    assert re.fullmatch(r": cannot read the MATLAB file \(.+\); is it a complete, undamaged "
                        r"\.mat file\?", error_of(text, ["a"]))
    whole73 = write_mat73(tmp_path / "whole73.mat", {"a": np.arange(1000.0)[None, :]})
    data73 = whole73.read_bytes()
    assert error_of(write_text(tmp_path / "head.mat", data73[:512]), ["a"]) == (
        ": cannot read the MATLAB 7.3 file: its HDF5 part is missing (damaged or truncated?)")
    assert re.fullmatch(r": cannot read the MATLAB 7\.3 \(HDF5\) file \(.+\); is it complete "
                        r"and undamaged\?",
                        error_of(write_text(tmp_path / "half.mat", data73[:len(data73) // 2]),
                                 ["a"]))


# ---------------------------------------------------------------------------
# MDF

def _drive_groups():
    return [
        {"times": [0.0, 0.1, 0.2, 0.3], "acq_name": "engine", "source": "ECU1",
         "channels": {"n_mot": [800.0, 810.5, 820.25, -1e-300],
                      "shared": [1.0, 2.0, 3.0, 4.0],
                      "raw": {"samples": np.array([10, 20, 30, 40], dtype=np.int16),
                              "conversion": {"a": 0.5, "b": -1.0}, "unit": "rpm"}}},
        {"times": [0.0, 0.5, 1.5], "acq_name": "gearbox",
         "channels": {"shared": [7.0, 8.0, 9.0], "gear": np.array([1, 2, 3], dtype=np.uint8)}},
        {"times": [1.0, 2.0], "channels": {"shared": [5.0, 6.0]}},
    ]


@pytest.mark.parametrize("version, suffix", [("4.10", "mf4"), ("3.30", "mdf")])
def test_mdf_round_trip(tmp_path, version, suffix):
    path = write_mdf(tmp_path / f"drive.{suffix}", _drive_groups(), version=version)
    channels = read_channels(path, ["gear", "n_mot", "raw", "shared@2"])
    assert_channel(channels["n_mot"], [800.0, 810.5, 820.25, -1e-300], [0, 0.1, 0.2, 0.3])
    assert_channel(channels["raw"], [4.0, 9.0, 14.0, 19.0], [0, 0.1, 0.2, 0.3])
    assert_channel(channels["gear"], [1, 2, 3], [0, 0.5, 1.5])
    assert_channel(channels["shared@2"], [5, 6], [1, 2])
    assert channels["n_mot"].times is channels["raw"].times
    assert channel_names(path) == ["n_mot", "shared", "raw", "gear"]


def test_mdf_invalid_samples_are_missing(tmp_path):
    path = write_mdf(tmp_path / "inv.mf4", [{"times": [0, 1, 2], "channels": {
        "x": {"samples": np.array([1.0, 2.0, 3.0]),
              "invalidation_bits": np.array([False, True, False])}}}])
    assert_channel(read_channels(path, ["x"])["x"], [1, np.nan, 3], [0, 1, 2])


def test_mdf_reads_all_channels_with_one_select(tmp_path, monkeypatch):
    import asammdf

    path = write_mdf(tmp_path / "drive.mf4", _drive_groups())
    calls = []
    select = asammdf.MDF.select

    def counting(self, channels, *args, **options):
        calls.append(list(channels))
        return select(self, channels, *args, **options)

    monkeypatch.setattr(asammdf.MDF, "select", counting)
    read_channels(path, ["n_mot", "gear", "raw", "shared@1"])
    assert calls == [[(None, 0, 1), (None, 1, 2), (None, 0, 3), (None, 1, 1)]]


@pytest.mark.parametrize("names, message", [
    (["shared"], "channel 'shared' is in 3 groups: group 0 (acquisition 'engine', source "
                 "'ECU1', 4 samples), group 1 (acquisition 'gearbox', 3 samples), group 2 "
                 "(2 samples); write 'shared@2' to take the one in group 2"),
    (["shared@7"], "group 7 holds no channel 'shared'; it is in group 0 (acquisition 'engine', "
                   "source 'ECU1', 4 samples), group 1 (acquisition 'gearbox', 3 samples), "
                   "group 2 (2 samples)"),
    (["n_mto"], "no channel 'n_mto' in the file; did you mean 'n_mot'?"),
    (["zzz"], "no channel 'zzz' in the file; its channels are 'n_mot', 'shared', 'raw', 'gear'"),
    (["time"], "no channel 'time' in the file (that is the name of a master channel, the time "
               "of its group); its channels are 'n_mot', 'shared', 'raw', 'gear'"),
])
def test_mdf_names(tmp_path, names, message):
    path = write_mdf(tmp_path / "drive.mf4", _drive_groups())
    assert error_of(path, names) == ": " + message


def test_mdf_bad_channels(tmp_path):
    path = write_mdf(tmp_path / "bad.mf4", [
        {"times": [0, 1, 1, 2], "channels": {"x": [1.0, 2.0, 3.0, 4.0]}},
        {"times": [0, 1], "channels": {"name": {"samples": np.array([b"ab", b"cd"]),
                                                "encoding": "latin-1"}}}])
    assert error_of(path, ["x"]) == (": channel 'x' (group 0): time is not increasing at sample "
                                     "2 (counting from 0): 1.0 after 1.0 (times must increase "
                                     "strictly)")
    assert error_of(path, ["name"]) == (": channel 'name' (group 1) holds text, not numbers "
                                        "(data type |S2, first sample 'ab')")


def test_mdf_not_an_mdf_file(tmp_path):
    assert error_of(write_text(tmp_path / "empty.mf4", ""), ["a"]) == (
        ": the file is empty; expected an MDF recording")
    assert error_of(write_text(tmp_path / "x.mf4", "time,a\n0,1\n"), ["a"]) == (
        ": is not an MDF file: it does not start with the MDF identification 'MDF     ' "
        "(found 'time,a\\n0')")


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.5, 0.999])
def test_mdf_damaged(tmp_path, capfd, fraction):
    whole = write_mdf(tmp_path / "whole.mf4", [{"times": np.arange(2000) * 0.01, "channels": {
        f"c{i}": np.sin(np.arange(2000) + i) for i in range(5)}}])
    data = whole.read_bytes()
    cut = write_text(tmp_path / "cut.mf4", data[:max(int(len(data) * fraction), 9)])
    capfd.readouterr()
    assert re.fullmatch(r": cannot read the MDF file \(.+\); is it complete and undamaged\?",
                        error_of(cut, ["c1"]))
    import gc

    gc.collect()
    assert capfd.readouterr() == ("", "")     # asammdf's logs and failing __del__ stay quiet


def test_mdf_without_asammdf(tmp_path, monkeypatch):
    path = write_mdf(tmp_path / "drive.mf4", _drive_groups())
    monkeypatch.setitem(sys.modules, "asammdf", None)      # import asammdf raises ImportError
    assert error_of(path, ["n_mot"]) == (": reading MDF files needs the optional package "
                                         "asammdf: pip install 'qfit[mdf]'")
