"""Regression tests of what the fuzzer (test_fuzz.py) found, one per cause,
each with the exact message and position.  Input class -> symptom -> fix:

1. Control characters (NUL, ESC, C0) inside a token that a message quotes
   (model, names, file names) -> the raw bytes on the terminal ->
   QfitError escapes every unprintable character of its message
   (qfit.errors.printable).
2. A NUL in a data file name -> "internal error: ValueError: embedded null
   byte" (os.stat) -> an error at the file column (qfit.project.validate).
3. A 1 MiB token where a message quotes it in full (a block name, a key,
   an extra column, a header's count, a model, a name, a file name) -> a
   1 MB message -> tokens quoted with errors.shown (40 characters and
   '...'); names over 255 characters and models and file names over 4096
   are errors at their column, checked before any message quotes them.
4. A sample time so large that the samples' times overflow (1e308 s) -> a
   raw numpy "RuntimeWarning: overflow encountered in multiply" from
   qfit/fit/problem.py and "0 .. inf s" in the summary -> an error at the
   sampletime column (qfit.bind).
5. A sample of 1e308 (a finite double, so the data file is valid) in an
   output -> raw numpy RuntimeWarnings ("overflow encountered in reduce"
   in the residual norms, "... in multiply" in qfit/fit/shooting.py) from
   a fit -> an error at the sample's line when |sample / sigma| exceeds
   1e100 (qfit.fit.problem.MAX_SCALED_OBSERVATION), before the curvature
   weights and the residuals are formed.
6. A curvature factor f of 1e308 -> "RuntimeWarning: overflow encountered in
   divide" from the curvature weights -> f > 1e6 is an error at its column;
   likewise an output sigma below 1e-100 (the residuals are divided by it).
7. A fixed delay of -1e308 with nstop > 0 -> "RuntimeWarning: invalid value
   encountered in cast" (grid times beyond int64 cast to sample indices)
   -> the positions are clipped before the cast; such a delay leaves no
   residual, which the fit reports at the output's file column.
8. 10,000 shooting intervals with nstop 100,000 on the samples grid (each
   within its limit) -> "internal error: MemoryError: Unable to allocate
   7.45 GiB" (the grid of nearest samples is built in full) -> the samples
   grid is held to the equidistant grid's limit of 10^7 grid times per
   output, an error at nstop.
"""

from __future__ import annotations

import warnings

import pytest

import fitkit
from qfit.cli import main

L = 1 << 20


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("findings")
    fitkit.make_data(folder, fitkit.oscillator_text(), name="p.qfp")
    return folder


@pytest.fixture
def check(folder, capsys, monkeypatch):
    """``qfit COMMAND case.qfp`` (default: check) on the oscillator with
    ``old`` replaced by ``new`` (and each pair of ``more``): (exit status,
    stderr)."""
    monkeypatch.chdir(folder)

    def run(old: str, new: str, *command: str, more=()):
        text = fitkit.oscillator_text()
        for before, after in ((old, new), *more):
            assert before in text
            text = text.replace(before, after, 1)
        (folder / "case.qfp").write_text(text, encoding="utf-8")
        capsys.readouterr()
        with warnings.catch_warnings():   # a raw warning fails the run (internal error)
            warnings.simplefilter("error", RuntimeWarning)
            status = main([*(command or ["check"]), "case.qfp"])
        return status, capsys.readouterr().err

    return run


# -- 1. control characters are escaped ---------------------------------------

def test_nul_in_the_model_is_escaped(check):
    status, err = check("DeadZoneOscillator", "DeadZoneOscill\0\0\0ator")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:1:9: unknown model 'DeadZoneOscill\\x00\\x00\\x00ator' (did you "
        "mean 'DeadZoneOscillator'?); available models: DeadZoneOscillator, BouncingBall, "
        "SwitchedChain, Powertrain, SmallPowertrain; or give path/to/file.py:ClassName\n"
        "    model = DeadZoneOscill\\x00\\x00\\x00ator\n"
        "            ^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^\n")


def test_a_control_character_in_a_state_name_is_escaped(check):
    status, err = check(" v m/s", " v\x18 m/s")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:6:1: model DeadZoneOscillator: states do not match the model's "
        "states (x, v); missing: v; not in the model: v\\x18 (did you mean v?)\n"
        "    states: 2\n"
        "    ^^^^^^\n")


def test_escape_in_a_file_name_is_escaped(check):
    status, err = check("data/f.txt", "data/f\x1b.txt")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:15:20: data file of output 'spring_force' not found: "
        "data/f\\x1b.txt (paths are relative to the project file)\n"
        "      1 spring_force N data/f\\x1b.txt n 0.01 1 0 n\n"
        "                       ^^^^^^^^^^^^^^\n")


# -- 2. NUL in a data file name ------------------------------------------------

@pytest.mark.parametrize("command", ["check", "simulate"])
def test_nul_in_a_data_file_name_is_an_error_at_its_column(check, command):
    status, err = check("data/f.txt", "data/f\0.txt", command)
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:15:20: the file name of output 'spring_force' contains a NUL "
        "character: 'data/f\\x00.txt'\n"
        "      1 spring_force N data/f\\x00.txt n 0.01 1 0 n\n"
        "                       ^^^^^^^^^^^^^^\n")


# -- 3. 1 MiB tokens are quoted cut ---------------------------------------------

_CUT = "'" + "{0}" * 40 + "'..."


@pytest.mark.parametrize("old, new, first_line", [
    ("timing:", "s" * L + ":",
     "case.qfp:2:1: unknown block " + _CUT.format("s") + " (blocks: timing, objective, states, "
     "params, cntrls, controls, outputs, geometry, experiments)"),
    ("model = DeadZoneOscillator", "k" * L + " =\nmodel = DeadZoneOscillator",
     f"case.qfp:1:{L + 3}: missing value after " + _CUT.format("k") + "; write 'key = value'"),
    ("states: 2", "states: 2 " + "1" * L,
     "case.qfp:6:11: unexpected " + _CUT.format("1") + " after the block header; a header is "
     "'name: count', e.g. 'states: 6'"),
    ("1 5 inf 1 n", "1 5 inf 1 n " + "z" * L,
     "case.qfp:7:24: unexpected extra column " + _CUT.format("z") + "; a 'states:' row is: "
     "number name unit min init max sigma sca fix"),
    ("DeadZoneOscillator", "9" * L + "x",
     f"case.qfp:1:9: the model is {L + 1} characters long (at most 4096): " + _CUT.format("9")),
    (" position ", " p" + "-" * L + " ",
     f"case.qfp:14:5: the name of output 0 is {L + 1} characters long (at most 255): 'p"
     + "-" * 39 + "'..."),
    (" k 1/s", " " + "a" * L + " 1/s",
     f"case.qfp:10:5: the name of parameter 0 is {L} characters long (at most 255): "
     + _CUT.format("a")),
    ("data/f.txt", "a" * L,
     f"case.qfp:15:20: the file name of output 'spring_force' is {L} characters long (at most "
     "4096): " + _CUT.format("a")),
])
def test_a_long_token_is_quoted_cut(check, old, new, first_line):
    status, err = check(old, new)
    assert status == 2
    assert err.splitlines()[0] == "qfit: error: " + first_line
    assert len(err.splitlines()) == 3 and len(err) < 800   # the excerpt is cut too


def test_a_name_of_255_characters_is_still_a_name(check):
    status, err = check(" k 1/s", " " + "a" * 255 + " 1/s")
    assert status == 2
    assert err.startswith("qfit: error: case.qfp:9:1: model DeadZoneOscillator: params do not "
                          "match the model's params (k, c, d); missing: k; not in the model: "
                          + "a" * 255 + "\n")


# -- 4. sample times that overflow ----------------------------------------------

def test_a_sample_time_whose_samples_overflow_is_an_error_at_its_column(check):
    status, err = check("data/x.txt n 0.01", "data/x.txt n 1e308")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:14:29: output 'position': 1001 samples at 1e+308 s end beyond "
        "the largest number; the sample time is too large\n"
        "      0 position m data/x.txt n 1e308 0.01 0 y\n"
        "                                ^^^^^\n")


def test_a_large_sample_time_that_does_not_overflow_is_accepted(check):
    status, err = check("data/x.txt n 0.01", "data/x.txt n 1e300")
    assert (status, err) == (0, "")


# -- 5. samples whose residuals overflow ------------------------------------------

def _bad_data(folder, source: str, line: int, value: str) -> None:
    lines = (folder / "data" / source).read_text().splitlines()
    lines[line - 1] = value
    (folder / "data" / "bad.txt").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("command", [["check"], ["-i", "2", "-o", "out"]])
def test_a_sample_of_1e308_is_an_error_at_its_line(folder, check, command):
    _bad_data(folder, "x.txt", 436, "-1e308")
    status, err = check("data/x.txt", "data/bad.txt", *command)
    assert status == 2
    assert err == ("qfit: error: data/bad.txt:436: sample -1e+308 of output 'position' is more "
                   "than 1e+100 times its sigma 0.01: its residuals would overflow (check the "
                   "sample, and the sigma in the project)\n")


def test_an_unfitted_output_is_held_to_the_same_limit(folder, check):
    """spring_force has use = n: its residuals are only reported, and their
    norms overflowed."""
    _bad_data(folder, "f.txt", 370, "1e308")
    status, err = check("data/f.txt", "data/bad.txt", "-i", "2", "-o", "out")
    assert status == 2
    assert err.startswith("qfit: error: data/bad.txt:370: sample 1e+308 of output "
                          "'spring_force' is more than 1e+100 times its sigma 1: ")


def test_a_sample_of_1e100_sigmas_is_still_a_sample(folder, check):
    _bad_data(folder, "x.txt", 436, "1e98")
    status, err = check("data/x.txt", "data/bad.txt")
    assert (status, err) == (0, "")


# -- 6. curvature factors and sigmas that overflow the residuals ---------------------

def test_a_huge_curvature_factor_is_an_error_at_its_column(check):
    status, err = check("0.01 0.01 0 y", "0.01 0.01 1e308 y")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:14:39: curvature factor f of output 'position' is too large: "
        "1e+308 (at most 1e+06; the seed uses 5)\n"
        "      0 position m data/x.txt n 0.01 0.01 1e308 y\n"
        "                                          ^^^^^\n")


def test_a_tiny_output_sigma_is_an_error_at_its_column(check):
    status, err = check("0.01 0.01 0 y", "0.01 5e-324 0 y")
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:14:34: sigma of output 'position' is too small: 4.94066e-324 "
        "(at least 1e-100; the residuals are divided by it and would overflow)\n"
        "      0 position m data/x.txt n 0.01 5e-324 0 y\n"
        "                                     ^^^^^^\n")


def test_the_limits_themselves_are_accepted(check):
    assert check("0.01 0.01 0 y", "0.01 1 1e6 y") == (0, "")


# -- 7. delays beyond the int64 sample indices ------------------------------------

FAR_DELAY = ("0 -0.1 0.02 0.1 n", "0 -1e308 -1e308 -1e308 y")
NSTOP = ("0 LSQ - 0 1 1 0", "0 LSQ - 0 1 1 10")


def test_a_far_delay_on_the_grid_is_checked_without_warnings(check):
    assert check(*FAR_DELAY, more=[NSTOP]) == (0, "")


def test_a_far_delay_leaves_no_residual(check):
    status, err = check(*FAR_DELAY, "-i", "2", "-o", "out", more=[NSTOP])
    assert status == 2
    assert err.startswith("qfit: error: case.qfp:14:16: output 'position' has no measured "
                          "sample inside the horizon for every allowed delay")


# -- 8. a samples grid too large to build ------------------------------------------

def test_a_samples_grid_of_a_billion_times_is_an_error_at_nstop(check):
    status, err = check("  0 10 10\n", "  0 10 10000\n", more=[("0 1 1 0", "0 1 1 100000")])
    assert status == 2
    assert err == (
        "qfit: error: case.qfp:5:17: nstop 100000 over 10000 shooting intervals takes "
        "1000000000 grid times per output (at most 10000000); lower nstop, or write 0 to take "
        "every sample\n"
        "      0 LSQ - 0 1 1 100000\n"
        "                    ^^^^^^\n")


def test_a_samples_grid_at_the_limit_is_accepted(check):
    assert check("  0 10 10\n", "  0 10 10000\n", more=[("0 1 1 0", "0 1 1 1000")]) == (0, "")
