"""qfit.io.csvdata: one CSV table of channels with their own sample times."""

from __future__ import annotations

import csv
import io
import math
import os

import numpy as np
import pytest

from qfit.io.csvdata import format_csv, write_csv


def read_table(text: str):
    rows = list(csv.reader(io.StringIO(text, newline="")))
    return rows[0], rows[1:]


def test_exact_text_of_a_small_table():
    text = format_csv([("n_mot", [0.0, 0.5, 1.0], [800.0, 812.25, math.nan]),
                       ("M_cs", [0.0, 0.25, 0.5, 0.75], [1e-05, -0.0, 3.0, 0.1 + 0.2])])
    assert text == ("t,n_mot,M_cs\n"
                    "0.0,800.0,1e-05\n"
                    "0.25,,-0.0\n"
                    "0.5,812.25,3.0\n"
                    "0.75,,0.30000000000000004\n"
                    "1.0,nan,\n")


def test_a_channel_without_samples_is_an_empty_column():
    assert format_csv([("a", [], [])]) == "t,a\n"
    assert format_csv([("a", [0.5], [2.0]), ("b", [], [])]) == "t,a,b\n0.5,2.0,\n"


@pytest.mark.parametrize("fine_dt, coarse_dt", [(0.001, 0.01), (0.0001, 0.01)])
def test_two_rates_share_the_rows_of_the_finest(fine_dt, coarse_dt):
    ratio = int(round(coarse_dt / fine_dt))
    n_coarse = 2001
    t_fine = np.arange((n_coarse - 1) * ratio + 1) * fine_dt
    t_coarse = np.arange(n_coarse) * coarse_dt
    if fine_dt == 0.0001:   # the case the tolerance is for: the same instants, other floats
        assert (t_fine[::ratio] != t_coarse).sum() > 100
    fine = np.sin(t_fine)
    coarse = np.cos(t_coarse)
    header, rows = read_table(format_csv([("slow", t_coarse, coarse), ("fast", t_fine, fine)]))
    assert header == ["t", "slow", "fast"]
    assert len(rows) == t_fine.size
    assert [float(r[0]) for r in rows] == t_fine.tolist()           # the finest channel's times
    assert [float(r[2]) for r in rows] == fine.tolist()
    assert [float(r[1]) for r in rows[::ratio]] == coarse.tolist()
    assert all(r[1] == "" for i, r in enumerate(rows) if i % ratio)


def test_rows_are_the_sorted_union_of_unrelated_times():
    header, rows = read_table(format_csv([("a", [0.0, 0.3, 0.7], [1.0, 2.0, 3.0]),
                                          ("b", [0.1, 0.3, 0.9], [4.0, 5.0, 6.0])]))
    assert rows == [["0.0", "1.0", ""], ["0.1", "", "4.0"], ["0.3", "2.0", "5.0"],
                    ["0.7", "3.0", ""], ["0.9", "", "6.0"]]


def test_round_trip_through_the_csv_module_gives_the_exact_floats(tmp_path):
    rng = np.random.default_rng(7)
    t_a = np.cumsum(rng.uniform(1e-3, 2e-3, 500)) + 12.0
    t_b = 12.0 + np.arange(80) * 0.0123
    a = rng.normal(0.0, 1.0, t_a.size) * 10.0 ** rng.integers(-300, 300, t_a.size)
    a[::7] = math.nan
    a[3] = math.inf
    a[4] = -0.0
    b = rng.uniform(-1e5, 1e5, t_b.size)
    path = write_csv(tmp_path / "drive.csv", [("a", t_a, a), ("b", t_b, b)])
    assert path == tmp_path / "drive.csv"
    assert os.listdir(tmp_path) == ["drive.csv"]               # no temporary file left
    raw = path.read_bytes()
    assert b"\r" not in raw and raw.endswith(b"\n")
    header, rows = read_table(raw.decode())
    assert header == ["t", "a", "b"]
    read = {name: ([], []) for name in header[1:]}
    for row in rows:
        for name, field in zip(header[1:], row[1:]):
            if field:
                read[name][0].append(float(row[0]))
                read[name][1].append(float(field))
    for name, t, v in (("a", t_a, a), ("b", t_b, b)):
        assert np.array_equal(read[name][0], t)
        got = np.array(read[name][1])
        assert np.array_equal(got.view(np.int64), v.view(np.int64)), name   # bit-identical


@pytest.mark.parametrize("name, message", [
    ("a,b", "contains ','"), ('say "x"', "contains '\"'"), ("x'", "contains \"'\""),
    ("two\nlines", "contains '\\n'"), ("cr\r", "contains '\\r'"), ("a;b", "contains ';'"),
    ("a\tb", "contains '\\t'"), ("", "non-empty"), (" n", "white space"),
    ("t", "reserved for the time column"), ("time", "reserved for the time column"),
])
def test_bad_names_are_refused(name, message):
    with pytest.raises(ValueError, match="CSV channel name") as info:
        format_csv([(name, [0.0], [1.0])])
    assert message in str(info.value)


def test_bad_columns_are_refused():
    with pytest.raises(ValueError, match="'a' appears twice"):
        format_csv([("a", [0.0], [1.0]), ("a", [0.0], [2.0])])
    with pytest.raises(ValueError, match="'a': 2 times but 3 values"):
        format_csv([("a", [0.0, 1.0], [1.0, 2.0, 3.0])])
    with pytest.raises(ValueError, match=r"'a': time 0\.5 of sample 2 does not follow 0\.5"):
        format_csv([("a", [0.0, 0.5, 0.5], [1.0, 2.0, 3.0])])
    with pytest.raises(ValueError, match="'a': its times must be finite"):
        format_csv([("a", [0.0, math.nan], [1.0, 2.0])])
    with pytest.raises(ValueError, match="no channels"):
        format_csv([])
