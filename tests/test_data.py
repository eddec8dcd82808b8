"""qfit.data: data file format, Gaussian smoothing, the Series type."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from qfit.data import Series, load_series
from qfit.data import reader
from qfit.data.reader import parse_bytes
from qfit.data.smooth import SIGMA, TRUNCATE, gaussian_kernel, gaussian_smooth
from qfit.errors import DataError, QfitError


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("QFIT_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def write(tmp_path, content: bytes | str, name="data.txt"):
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def load(tmp_path, content, **kw):
    return load_series(write(tmp_path, content), 0.5, **kw)


def error_of(tmp_path, content) -> DataError:
    path = write(tmp_path, content)
    with pytest.raises(DataError) as info:
        load_series(path, 1.0)
    assert info.value.path == str(path)
    return info.value


# ---------------------------------------------------------------------------
# Good files
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("text, value", [
    ("1.5", 1.5), ("-2e-3", -2e-3), ("+3", 3.0), (".5", 0.5), ("1.", 1.0),
    ("0", 0.0), ("-0.0", -0.0), ("1E+05", 1e5), ("2.5e-300", 2.5e-300),
    ("5.e3", 5e3), ("+.25E1", 2.5), ("007", 7.0), ("1e-400", 0.0),
    ("1.7976931348623157e308", 1.7976931348623157e308),
])
def test_c_number_syntax(tmp_path, text, value):
    s = load(tmp_path, f"0\n{text}\n")
    assert s.values.tolist() == [0.0, value]


@pytest.mark.parametrize("text", ["nan", "NaN", "NAN", "nAn", "-nan", "+NaN"])
def test_nan_marks_missing_sample(tmp_path, text):
    s = load(tmp_path, f"1\n{text}\n3\n")
    assert s.values[0] == 1 and s.values[2] == 3
    assert math.isnan(s.values[1])
    assert s.missing.tolist() == [False, True, False]


def test_unix_and_windows_line_endings_agree(tmp_path):
    unix = load_series(write(tmp_path, "1\n-2.5\nnan\n4e1\n", "u.txt"), 1.0)
    win = load_series(write(tmp_path, "1\r\n-2.5\r\nnan\r\n4e1\r\n", "w.txt"), 1.0)
    mixed = load_series(write(tmp_path, "1\r\n-2.5\nnan\r\n4e1", "m.txt"), 1.0)
    for s in (unix, win, mixed):
        np.testing.assert_array_equal(s.values, [1.0, -2.5, np.nan, 40.0])


@pytest.mark.parametrize("tail", ["", "\n", "\n\n", "\n  \n\t\n", "\r\n\r\n  \r\n",
                                  "\n\n\n   "])
def test_trailing_blank_lines_are_ignored(tmp_path, tail):
    s = load(tmp_path, "1\n2\n3" + tail)
    assert s.values.tolist() == [1.0, 2.0, 3.0]


def test_spaces_and_tabs_around_numbers(tmp_path):
    s = load(tmp_path, "  1\n2   \n\t3\t\n \t 4 \r\n")
    assert s.values.tolist() == [1.0, 2.0, 3.0, 4.0]


def test_utf8_byte_order_mark_is_ignored(tmp_path):
    s = load(tmp_path, b"\xef\xbb\xbf1\r\n2\r\n")
    assert s.values.tolist() == [1.0, 2.0]


def test_single_value(tmp_path):
    s = load(tmp_path, "42")
    assert s.n_samples == 1 and s.t_end == 0.0 and s.values.tolist() == [42.0]


def test_values_round_trip_exactly(tmp_path):
    rng = np.random.default_rng(3)
    y = rng.standard_normal(5000) * 10.0 ** rng.integers(-300, 300, 5000)
    s = load(tmp_path, "\n".join(map(repr, y.tolist())) + "\n")
    assert s.values.dtype == np.float64
    np.testing.assert_array_equal(s.values, y)


# ---------------------------------------------------------------------------
# Bad files: exact message and line
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("bad, shown", [
    ("abc", "'abc'"), ("1 2", "'1 2'"), ("1\t2", "'1\\t2'"), ("1,5", "'1,5'"),
    ("1_000", "'1_000'"), ("0x1p3", "'0x1p3'"), ("1e", "'1e'"), (".", "'.'"),
    ("e5", "'e5'"), ("--1", "'--1'"), ("1.5f", "'1.5f'"), ("nan(1)", "'nan(1)'"),
    ("1.2.3", "'1.2.3'"), ("+", "'+'"), ("1e+", "'1e+'"), ("nana", "'nana'"),
    ("1;", "'1;'"), ("# comment", "'# comment'"), ("\u00a01", "'\\xa01'"),
    ("\u0661", "'\u0661'"),  # an Arabic-Indic digit: Python's float takes it, C does not
])
def test_any_other_line_is_an_error(tmp_path, bad, shown):
    lines = [str(i) for i in range(20)]
    lines[16] = bad
    err = error_of(tmp_path, "\n".join(lines) + "\n")
    assert err.line == 17
    assert err.detail == f"expected one number per line, found {shown}"
    assert str(err) == f"{err.path}:17: expected one number per line, found {shown}"
    assert isinstance(err, QfitError) and err.exit_status == 2


def test_error_example_from_the_issue(tmp_path):
    lines = ["1.0"] * 30
    lines[16] = "abc"
    err = error_of(tmp_path, "\n".join(lines))
    assert (err.detail, err.line) == ("expected one number per line, found 'abc'", 17)


def test_error_line_numbers_with_crlf(tmp_path):
    err = error_of(tmp_path, "1\r\n2\r\nx y\r\n4\r\n")
    assert err.line == 3 and err.detail == "expected one number per line, found 'x y'"


def test_first_bad_line_is_reported(tmp_path):
    err = error_of(tmp_path, "1\nfoo\nbar\n")
    assert err.line == 2 and "'foo'" in err.detail


@pytest.mark.parametrize("text", ["inf", "-inf", "+inf", "INF", "Infinity", "-infinity"])
def test_infinity_is_an_error(tmp_path, text):
    err = error_of(tmp_path, f"1\n2\n{text}\n")
    assert err.line == 3
    assert err.detail == (f"infinite value {text!r} is not allowed "
                          "(write nan for a missing sample)")


@pytest.mark.parametrize("text", ["1e999", "-1.8e308"])
def test_overflow_is_an_error(tmp_path, text):
    err = error_of(tmp_path, f"1\n{text}\n")
    assert err.line == 2
    assert err.detail == f"number out of range for a double, found {text!r}"


BLANK = ("blank line before the end of the data; only trailing blank lines "
         "are allowed (write nan for a missing sample)")


@pytest.mark.parametrize("content, line", [
    ("1\n\n2\n", 2), ("1\n  \n2\n", 2), ("1\r\n\r\n2\r\n", 2), ("\n1\n2\n", 1),
    ("1\n2\n3\n\t\n4", 4), ("1\n2\n\n\n3\n\n", 3),
])
def test_blank_line_in_the_middle_is_an_error(tmp_path, content, line):
    err = error_of(tmp_path, content)
    assert err.line == line and err.detail == BLANK


def test_blank_line_plus_two_numbers_on_a_line_is_still_an_error(tmp_path):
    # Same count of numbers as lines: a count check alone would miss this.
    err = error_of(tmp_path, "1\n\n2 3\n")
    assert err.line == 2 and err.detail == BLANK


def test_empty_file_is_an_error(tmp_path):
    err = error_of(tmp_path, b"")
    assert err.line is None
    assert err.detail == "the file is empty; expected one number per line"
    assert str(err) == f"{err.path}: the file is empty; expected one number per line"


@pytest.mark.parametrize("content", ["\n", "  \n\n", "\r\n", "   "])
def test_only_blank_lines_is_an_error(tmp_path, content):
    err = error_of(tmp_path, content)
    assert err.line is None
    assert err.detail == "the file contains only blank lines; expected one number per line"


def test_cr_only_line_endings_get_a_hint(tmp_path):
    err = error_of(tmp_path, "1\r2\r3\r")
    assert err.line == 1
    assert err.detail == ("expected one number per line, found '1\\r2\\r3' (lines "
                          "separated by CR only? use UNIX or Windows line endings)")


def test_long_bad_line_is_shortened(tmp_path):
    err = error_of(tmp_path, "1\n" + "x" * 500 + "\n")
    assert err.detail == f"expected one number per line, found {'x' * 40!r}..."


def test_binary_garbage_is_an_error(tmp_path):
    err = error_of(tmp_path, b"1\n\xff\xfe\x00\n")
    assert err.line == 2 and err.detail.startswith("expected one number per line, found ")


def test_missing_file(tmp_path):
    path = tmp_path / "nope.txt"
    with pytest.raises(DataError) as info:
        load_series(path, 1.0)
    assert info.value.path == str(path) and info.value.line is None
    assert info.value.detail.startswith("cannot read data file: No such file or directory")


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(DataError, match="is a directory"):
        load_series(tmp_path, 1.0)


def test_bad_file_leaves_no_cache(tmp_path):
    error_of(tmp_path, "1\nx\n")
    assert not (tmp_path / ".qfit-cache").exists() or not any((tmp_path / ".qfit-cache").iterdir())


# The fast path (float() per line) and the validating slow path must accept
# exactly the same language and produce the same values.
_PIECES = ["1", "0", "9", ".", "e", "E", "+", "-", " ", "\t", "\r", "nan", "NaN",
           "12", "3.5", "e-3", "inf", "_", "x", ","]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.sampled_from(_PIECES), max_size=4).map("".join),
                min_size=1, max_size=6))
def test_fast_and_slow_paths_agree(lines):
    data = "\n".join(lines).encode()
    body = data.rstrip(b" \t\r\n")
    if not body:
        return
    split = body.split(b"\n")
    fast = (reader._fast_convert(split, None)
            if not body.translate(None, reader._ALPHABET) else None)
    try:
        slow = reader._validate(split, "f")
    except DataError:
        slow = None
    if fast is None:
        assert slow is None, f"slow path accepts what the fast path rejects: {lines!r}"
    else:
        assert slow is not None, f"fast path accepts what the slow path rejects: {lines!r}"
        np.testing.assert_array_equal(fast, slow)


def test_progress_during_parse():
    seen = []
    data = ("1.0\n" * (reader._CHUNK * 2 + 5)).encode()
    values = parse_bytes(data, "f", seen.append)
    assert values.shape == (reader._CHUNK * 2 + 5,)
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) == 3


# ---------------------------------------------------------------------------
# Smoothing
# ---------------------------------------------------------------------------

def test_kernel_formula():
    g = gaussian_kernel(2.0, 4.0)
    k = np.arange(-8, 9)
    expected = np.exp(-k**2 / 8.0)
    np.testing.assert_allclose(g, expected / expected.sum(), rtol=1e-15)
    assert g.shape == (17,) and SIGMA == 2.0 and TRUNCATE == 4.0


def test_impulse_response_is_the_kernel():
    y = np.zeros(101)
    y[50] = 1.0
    out = gaussian_smooth(y)
    g = gaussian_kernel()
    np.testing.assert_allclose(out[42:59], g, rtol=1e-12, atol=1e-17)
    assert np.all(out[:42] == 0) and np.all(out[59:] == 0)
    assert out.sum() == pytest.approx(1.0, rel=1e-14)


def test_impulse_at_the_edge_is_renormalized():
    # Outside samples count as missing: out_i = g_i / sum_{j in series} g_{i-j}.
    n = 30
    y = np.zeros(n)
    y[0] = 1.0
    out = gaussian_smooth(y)
    g = gaussian_kernel()  # g[8 + k] is g_k
    for i in range(9):
        den = sum(g[8 + i - j] for j in range(n) if abs(i - j) <= 8)
        assert out[i] == pytest.approx(g[8 + i] / den, rel=1e-12)


def test_constant_stays_constant_including_edges_and_gaps():
    y = np.full(200, 3.25)
    y[[0, 5, 6, 7, 100, 199]] = np.nan
    out = gaussian_smooth(y)
    finite = ~np.isnan(y)
    np.testing.assert_allclose(out[finite], 3.25, rtol=1e-14)
    assert np.array_equal(np.isnan(out), ~finite)


def test_nan_does_not_spread():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(50)
    y[20] = np.nan
    out = gaussian_smooth(y)
    assert np.isnan(out[20])
    assert np.isfinite(np.delete(out, 20)).all()


def test_missing_samples_are_excluded_not_zeroed():
    y = np.arange(40, dtype=float) * 0 + 10.0
    y[10:13] = np.nan
    out = gaussian_smooth(y)
    # With NaN -> 0 and no renormalisation the neighbours would be pulled down.
    np.testing.assert_allclose(out[9], 10.0, rtol=1e-14)
    np.testing.assert_allclose(out[13], 10.0, rtol=1e-14)


def test_linear_ramp_preserved_in_the_interior():
    y = np.linspace(-1, 5, 300)
    out = gaussian_smooth(y)
    np.testing.assert_allclose(out[8:-8], y[8:-8], rtol=0, atol=1e-12)


def test_isolated_sample_keeps_its_value():
    y = np.full(40, np.nan)
    y[20] = 7.0
    out = gaussian_smooth(y)
    assert out[20] == pytest.approx(7.0, rel=1e-15)
    assert np.isnan(np.delete(out, 20)).all()


def test_all_nan_stays_nan_without_warnings():
    with np.errstate(all="raise"):
        out = gaussian_smooth(np.full(10, np.nan))
    assert np.isnan(out).all()


def test_noise_is_reduced_by_the_documented_factor():
    rng = np.random.default_rng(1)
    y = rng.standard_normal(200_000)
    ratio = y.std() / gaussian_smooth(y).std()
    assert ratio == pytest.approx(math.sqrt(2 * math.sqrt(math.pi) * SIGMA), rel=0.02)


def test_smooth_rejects_bad_input():
    with pytest.raises(ValueError):
        gaussian_smooth(np.zeros((2, 2)))
    with pytest.raises(ValueError):
        gaussian_smooth(np.zeros(3), sigma=0)
    assert gaussian_smooth(np.zeros(0)).shape == (0,)


def test_load_series_smooth_applies_the_filter(tmp_path):
    rng = np.random.default_rng(5)
    y = rng.standard_normal(500)
    y[[3, 250]] = np.nan
    text = "\n".join("nan" if np.isnan(v) else repr(v) for v in y.tolist())
    path = write(tmp_path, text)
    raw = load_series(path, 0.1)
    smooth = load_series(path, 0.1, smooth=True)
    np.testing.assert_array_equal(raw.values, y)
    np.testing.assert_array_equal(smooth.values, gaussian_smooth(y))
    assert smooth.smooth and not raw.smooth
    wide = load_series(path, 0.1, smooth=True, sigma=5.0)
    np.testing.assert_array_equal(wide.values, gaussian_smooth(y, 5.0))


# ---------------------------------------------------------------------------
# Series
# ---------------------------------------------------------------------------

def test_series_fields(tmp_path):
    path = write(tmp_path, "\n".join(str(i) for i in range(11)))
    s = load_series(path, 0.1)
    assert isinstance(s, Series)
    assert s.n_samples == 11
    assert s.sample_time == 0.1
    assert s.t_end == pytest.approx(1.0) and s.t_end == 10 * 0.1
    assert s.path == path
    np.testing.assert_array_equal(s.times(), np.arange(11) * 0.1)
    assert s.times()[7] == 7 * 0.1  # i * sampletime, not accumulated sums
    assert s.from_cache is False


def test_series_is_immutable(tmp_path):
    s = load(tmp_path, "1\n2\n")
    assert s.values.dtype == np.float64 and not s.values.flags.writeable
    with pytest.raises(ValueError):
        s.values[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sample_time = 2.0
    assert "n_samples=2" in repr(s)


@pytest.mark.parametrize("dt", [0, -1.0, float("nan"), float("inf")])
def test_bad_sample_time(tmp_path, dt):
    with pytest.raises(ValueError, match="sample_time"):
        load_series(write(tmp_path, "1\n"), dt)


def test_data_error_str(tmp_path):
    err = DataError("m/x.txt", "expected one number per line, found 'abc'", line=17)
    assert str(err) == "m/x.txt:17: expected one number per line, found 'abc'"


def test_a_megabyte_token_is_rejected_in_linear_time(tmp_path):
    """A long run of digits before a bad byte: the number pattern must not
    backtrack quadratically (a timeout turns a hang into a failure)."""
    import subprocess
    import sys

    path = tmp_path / "long.txt"
    path.write_bytes(b"1.5\n" + b"1" * 1_000_000 + b"x\n2\n")
    code = f"""
from qfit.data.reader import parse_bytes
from qfit.errors import DataError
try:
    parse_bytes(open({str(path)!r}, 'rb').read(), 'long.txt')
except DataError as exc:
    print(exc)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == ("long.txt:2: expected one number per line, found "
                                   "'1111111111111111111111111111111111111111'...")
