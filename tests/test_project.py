"""Project-file grammar, typed columns, semantic checks and their messages."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fitkit import decay_text

from qfit.errors import ProjectError
from qfit.project import load_project, parse_project
from qfit.project.transform import convert
from qfit.project.write import format_project

FIXTURES = Path(__file__).parent / "fixtures"

MINIMAL = decay_text()


def parse(text, check_files=False):
    return parse_project(text, "p.qfp", check_files=check_files)


def error_of(text, check_files=False) -> ProjectError:
    with pytest.raises(ProjectError) as info:
        parse(text, check_files)
    return info.value


# -- the reconstructed Listing A.2 -------------------------------------------

def test_listing_a2_parses():
    project = load_project(FIXTURES / "listing_a2.qfp", check_files=False)
    assert project.model == "SmallPowertrain"
    assert [len(project.states), len(project.params), len(project.controls),
            len(project.outputs), len(project.geometry)] == [6, 20, 1, 8, 8]
    assert project.states[0].name == "x_w_dmf2" and project.states[5].name == "x_dphi_dmf"
    assert project.states[0].init == 177.1 and project.states[5].min == -0.15
    assert project.params[0].name == "p_i_g" and project.params[0].fix is True
    assert project.params[19].name == "p_J_dmf1" and project.params[19].fix is False
    assert project.controls[0].name == "u_M_mot" and project.controls[0].smooth is False
    assert project.controls[0].sample_time == 0.01
    assert [o.use for o in project.outputs] == [True, False, False, True, True, True, True, True]
    assert project.outputs[0].curvature == 5.0 and project.outputs[0].sigma == 2.0
    assert project.geometry[6].delay_fix is False and project.geometry[6].offset_fix is True
    assert project.geometry[0].delay_fix is True and project.geometry[5].offset_min == -50
    assert project.horizon == 43.0 and project.n_intervals == 43
    assert project.objective.nstop == 200
    grid = project.shooting_grid()
    assert len(grid) == 44 and grid[0] == 0 and grid[20] == 20.0 and grid[-1] == 43.0
    assert all(b > a for a, b in zip(grid, grid[1:]))


def test_listing_a2_names_match_the_small_powertrain_model():
    from qfit.bind import load_model_for

    project = load_project(FIXTURES / "listing_a2.qfp", check_files=False)
    model = load_model_for(project)
    assert set(model.states) == {s.name for s in project.states}
    assert set(model.params) == {p.name for p in project.params}
    assert set(model.outputs) == {o.name for o in project.outputs}


def test_listing_a2_needs_its_data_files():
    err = error_of((FIXTURES / "listing_a2.qfp").read_text(), check_files=True)
    assert "data file of control 'u_M_mot' not found" in err.detail
    assert err.source_line.strip().startswith("0 u_M_mot")
    assert err.col == err.source_line.index("M_mot_calc.txt") + 1


# -- lexical rules ------------------------------------------------------------

def test_comments_blank_lines_tabs_and_crlf():
    text = ("** header comment\r\n\r\n" + MINIMAL.replace("\n", "\r\n")
            .replace("0 c mol", "0\tc\tmol").replace("timing: 1", "timing: 1 * slices")
            + "* trailing comment\r\n\r\n")
    text = text.replace("0 k 1/s 0 0.5 10 inf 1 n", "0 k 1/s 0 0.5 10 inf 1 n ** prior off")
    project = parse(text)
    assert project.states[0].name == "c" and project.states[0].unit == "mol"
    assert project.params[0].fix is False and math.isinf(project.params[0].sigma)


def test_no_trailing_newline_and_glued_colon():
    project = parse(MINIMAL.rstrip("\n").replace("timing: 1", "timing:1"))
    assert project.timing[0].t_end == 10.0


@pytest.mark.parametrize("word,value", [("y", True), ("Y", True), ("yes", True), ("Yes", True),
                                        ("n", False), ("no", False), ("N", False), ("nope", False)])
def test_bool_words(word, value):
    assert convert(word, "bool") is value


@pytest.mark.parametrize("word,value", [("1", 1.0), ("-2.5", -2.5), ("+3", 3.0), (".5", 0.5),
                                        ("1.", 1.0), ("3e-3", 3e-3), ("1E+2", 100.0),
                                        ("-4.5e2", -450.0), ("inf", math.inf),
                                        ("-inf", -math.inf), ("Inf", math.inf)])
def test_double_syntax(word, value):
    assert convert(word, "double") == value


@pytest.mark.parametrize("word", ["1,5", "e3", "1e", "nan", "0x10", "--1", "1.2.3", "abc"])
def test_double_rejects(word):
    with pytest.raises(ValueError):
        convert(word, "double")


@pytest.mark.parametrize("word", ["1.0", "1e3", "x", "+", ""])
def test_int_rejects(word):
    with pytest.raises(ValueError):
        convert(word, "int")


def test_int_accepts_signs():
    assert convert("+7", "int") == 7 and convert("-0", "int") == 0


# -- blocks -------------------------------------------------------------------

def test_cntrls_and_controls_are_the_same_block():
    for signature in ("cntrls", "controls"):
        project = parse(MINIMAL + f"{signature}: 1\n  0 u Nm u.txt n 0.01\n")
        assert project.controls[0].name == "u" and project.controls[0].file == "u.txt"


def test_empty_and_optional_blocks():
    project = parse(MINIMAL + "cntrls: 0\ngeometry: 0\n")
    assert project.controls == ()
    assert project.geometry[0].delay_fix and project.geometry[0].offset_init == 0
    assert parse(MINIMAL).controls == ()


def test_objects_in_any_order():
    text = MINIMAL.replace("states: 1\n  0 c mol 0 1 2 inf 1 n",
                           "states: 2\n  1 d mol 0 1 2 inf 1 y\n  0 c mol 0 1 2 inf 1 n")
    project = parse(text)
    assert [s.name for s in project.states] == ["c", "d"]


def test_geometry_rows_refer_to_outputs_by_number():
    text = MINIMAL.replace("outputs: 1\n  0 z_c mol c.txt n 0.1 0.01 0 y",
                           "outputs: 3\n  0 a - a.txt n 0.1 1 0 y\n  1 b - b.txt n 0.1 1 0 y\n"
                           "  2 c - c.txt n 0.1 1 0 y")
    project = parse(text + "geometry: 1\n  2 -0.1 -0.03 0.1 n -1 0.5 1 n\n")
    assert project.geometry[0].delay_fix and project.geometry[1].offset_fix
    assert project.geometry[2].delay_init == -0.03 and not project.geometry[2].offset_fix


# -- round trip ---------------------------------------------------------------

def test_round_trip_of_listing():
    project = load_project(FIXTURES / "listing_a2.qfp", check_files=False)
    again = parse_project(format_project(project), project.path, check_files=False)
    assert again == project


# -- errors: message, line and column -------------------------------------------

def where(err):
    return err.line, err.col


def test_error_unknown_block_suggests():
    err = error_of(MINIMAL + "geometri: 0\n")
    assert where(err) == (12, 1)
    assert err.detail.startswith("unknown block 'geometri:'; did you mean 'geometry'?")


def test_error_unknown_key_suggests():
    err = error_of(MINIMAL.replace("model = Decay", "modle = Decay"))
    assert where(err) == (1, 1)
    assert err.detail == "unknown key 'modle'; did you mean 'model'? (keys: model, residual_grid, t0, integrator)"


def test_error_missing_model_key():
    err = error_of(MINIMAL.replace("model = Decay\n", ""))
    assert "missing key 'model = ...'" in err.detail


def test_error_missing_required_block():
    err = error_of(MINIMAL.replace("params: 1\n  0 k 1/s 0 0.5 10 inf 1 n\n", ""))
    assert err.detail == "missing required block 'params:'"


def test_error_count_mismatch():
    err = error_of(MINIMAL.replace("states: 1", "states: 2"))
    assert where(err) == (6, 9)
    assert err.detail == ("block 'states:' declares 2 objects but lists 1 (missing number 1)")


def test_error_duplicate_number():
    text = MINIMAL.replace("states: 1\n  0 c mol 0 1 2 inf 1 n",
                           "states: 2\n  0 c mol 0 1 2 inf 1 n\n  0 d mol 0 1 2 inf 1 n")
    err = error_of(text)
    assert where(err) == (8, 3)
    assert err.detail == "state number 0 appears twice in 'states:' (first on line 7)"


def test_error_number_out_of_range():
    err = error_of(MINIMAL.replace("  0 c mol", "  1 c mol"))
    assert where(err) == (7, 3)
    assert err.detail == "state number 1 out of range: 'states: 1' numbers its objects 0 to 0"


def test_error_wrong_type_with_caret():
    err = error_of(MINIMAL.replace("0 k 1/s 0 0.5 10", "0 k 1/s 0 0,5 10"))
    assert where(err) == (9, 13)
    assert err.detail == ("column 'init' of parameter 0 must be a number (C syntax, e.g. 1.5, "
                          "-2e-3, inf), found '0,5'")
    text = str(err)
    assert text.splitlines()[1] == "      0 k 1/s 0 0,5 10 inf 1 n"
    assert text.splitlines()[2] == "    " + " " * 12 + "^^^"


def test_error_bad_bool():
    err = error_of(MINIMAL.replace("inf 1 n\nparams", "inf 1 x\nparams"))
    assert where(err) == (7, 23)
    assert "column 'fix' of state 0 must be a yes/no switch" in err.detail


def test_error_missing_column():
    err = error_of(MINIMAL.replace("0 z_c mol c.txt n 0.1 0.01 0 y", "0 z_c mol c.txt n 0.1 0.01 0"))
    assert where(err) == (11, 31)
    assert err.detail.startswith("output 0 lacks column 'use' (a yes/no switch")


def test_error_extra_column():
    err = error_of(MINIMAL.replace("0 1 2 inf 1 n", "0 1 2 inf 1 n 7"))
    assert where(err) == (7, 25)
    assert err.detail.startswith("unexpected extra column '7'; a 'states:' row is: number name")


def test_error_row_without_number():
    err = error_of(MINIMAL.replace("  0 c mol", "  c mol"))
    assert where(err) == (7, 3)
    assert err.detail == ("expected the object number (an integer) at the start of the line, "
                          "found 'c'")


def test_error_header_with_spaced_colon():
    err = error_of(MINIMAL + "geometry : 0\n")
    assert "a block header has the colon right after the name: 'geometry:'" in err.detail


def test_error_header_with_extra_token():
    err = error_of(MINIMAL + "geometry: 0 1\n")
    assert where(err) == (12, 13)
    assert err.detail.startswith("unexpected '1' after the block header")


def test_error_key_without_value_or_two_values():
    err = error_of(MINIMAL.replace("model = Decay", "model ="))
    assert err.line == 1 and err.detail.startswith("missing value after 'model ='")
    err = error_of(MINIMAL.replace("model = Decay", "model = Decay Other"))
    assert where(err) == (1, 15)
    assert "a key takes one value without whitespace" in err.detail


def test_error_duplicate_block_and_key():
    err = error_of(MINIMAL + "controls: 0\ncntrls: 0\n")
    assert where(err) == (13, 1)
    assert err.detail == "block 'cntrls:' appears twice (first on line 12)"
    err = error_of(MINIMAL + "model = Other\n")
    assert err.detail == "key 'model' is set twice (first on line 1)"


def test_error_row_before_any_block():
    err = error_of("0 a b\n" + MINIMAL)
    assert where(err) == (1, 1) and err.detail.startswith("object row outside of a block")


def test_error_geometry_for_missing_output():
    err = error_of(MINIMAL + "geometry: 1\n  3 0 0 0 y 0 0 0 y\n")
    assert where(err) == (13, 3)
    assert err.detail == ("geometry row 3 refers to output 3, but 'outputs:' has 1 outputs "
                          "(numbered 0 to 0)")


# -- semantic checks ----------------------------------------------------------

@pytest.mark.parametrize("old,new,column,message", [
    ("0 c mol 0 1 2", "0 c mol 0 3 2", "init",
     "initial value of state 'c' lies outside its bounds: 3 is not in [0, 2]"),
    ("0 c mol 0 1 2", "0 c mol 5 1 2", "min", "bounds of state 'c' are empty: min 5 > max 2"),
    ("0 k 1/s 0 0.5 10 inf", "0 k 1/s 0 0.5 10 0", "sigma",
     "sigma of parameter 'k' must be > 0 (inf switches the prior off), found 0"),
    ("0 k 1/s 0 0.5 10 inf 1", "0 k 1/s 0 0.5 10 inf -1", "sca",
     "scale of parameter 'k' must be a finite number > 0, found -1"),
    ("c.txt n 0.1", "c.txt n 0", "sampletime",
     "sample time of output 'z_c' must be a finite number > 0 (0 only for a channel of a file with a time column), found 0"),
    ("0.1 0.01 0 y", "0.1 0.01 -1 y", "f",
     "curvature factor f of output 'z_c' must be >= 0 (0: no weighting), found -1"),
    ("0 10 5", "0 10 0", "#shoot", "time slice 0 needs at least one shooting interval, found 0"),
    ("0 10 5", "0 -1 5", "t_end", "end time of time slice 0 must be a finite number > 0, found -1"),
    ("0 LSQ - 0 1 1 0", "0 LSQ - 0 1 1 -2", "nstop",
     "nstop must be >= 0 (0: one residual per measurement sample), found -2"),
])
def test_semantic_errors_point_at_the_column(old, new, column, message):
    text = MINIMAL.replace(old, new)
    err = error_of(text)
    assert err.detail == message
    line = text.splitlines()[err.line - 1]
    tokens = line.split()
    header = {"init": 4, "min": 3, "sigma": 6, "sca": 7, "sampletime": 5, "f": 7,
              "#shoot": 2, "t_end": 1, "nstop": 6}[column]
    assert line[err.col - 1:].split()[0] == tokens[header]


def test_time_slices_must_increase():
    err = error_of(MINIMAL.replace("timing: 1\n  0 10 5", "timing: 2\n  0 10 5\n  1 10 2"))
    assert where(err) == (4, 5)
    assert err.detail.startswith("end times must increase strictly: time slice 1 ends at 10")


def test_delay_bounds_checked():
    err = error_of(MINIMAL + "geometry: 1\n  0 -0.1 0.2 0.1 n 0 0 0 y\n")
    assert where(err) == (13, 10)
    assert err.detail == ("initial value of delay of output 'z_c' lies outside its bounds: 0.2 "
                          "is not in [-0.1, 0.1]")


def test_duplicate_names():
    text = MINIMAL.replace("states: 1\n  0 c mol 0 1 2 inf 1 n",
                           "states: 2\n  0 c mol 0 1 2 inf 1 n\n  1 c mol 0 1 2 inf 1 n")
    err = error_of(text)
    assert err.detail == "state name 'c' is used twice (first as state 0)"


def test_missing_data_file_relative_to_project(tmp_path):
    (tmp_path / "p.qfp").write_text(MINIMAL)
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "p.qfp")
    assert info.value.detail == (f"data file of output 'z_c' not found: {tmp_path / 'c.txt'} "
                                 "(paths are relative to the project file)")
    (tmp_path / "c.txt").write_text("1\n")
    assert load_project(tmp_path / "p.qfp").outputs[0].file == "c.txt"


def test_unreadable_project_files(tmp_path):
    with pytest.raises(ProjectError, match="project file not found"):
        load_project(tmp_path / "missing.qfp")
    (tmp_path / "bad.qfp").write_bytes(b"model = \xff\n")
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "bad.qfp")
    assert (info.value.line, info.value.col) == (1, 9)
    assert info.value.detail == "the project file is not UTF-8 text"


def test_error_messages_name_the_path():
    err = error_of(MINIMAL.replace("states: 1", "states: x"))
    assert str(err).startswith("p.qfp:6:9: object count of 'states:' must be an integer")


def test_huge_counts_are_errors_not_hangs():
    err = error_of(MINIMAL.replace("states: 1", "states: 3000000000"))
    assert err.detail == "object count 3000000000 of 'states:' is too large (at most 100000)"
    err = error_of(MINIMAL.replace("states: 1", "states: 40"))
    assert err.detail.endswith("(missing numbers 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, ...)")
    err = error_of(MINIMAL.replace("0 10 5", "0 10 100000000"))
    assert err.detail == "100000000 shooting intervals in all is too many (at most 10000)"
    err = error_of(MINIMAL.replace("0 LSQ - 0 1 1 0", "0 LSQ - 0 1 1 100000000"))
    assert err.detail.startswith("nstop 100000000 is too large")


def test_excerpt_is_the_reported_line_despite_form_feeds():
    text = MINIMAL.replace("timing: 1", "timing: 1 * a \f form feed \x85 here")
    err = error_of(text.replace("0 k 1/s 0 0.5 10", "0 k 1/s 0 0,5 10"))
    assert err.line == 9 and err.source_line.strip().startswith("0 k 1/s 0 0,5")


def test_data_path_that_is_a_folder(tmp_path):
    (tmp_path / "c.txt").mkdir()
    (tmp_path / "p.qfp").write_text(MINIMAL)
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "p.qfp")
    assert info.value.detail.startswith("data file of output 'z_c' is a directory, not a data "
                                        "file")


# -- lark keeps the built parser in the user cache folder --------------------

CACHE_FILE = "qfp-parser.lark-cache"


def _fresh_parse(monkeypatch, cache_dir, text=MINIMAL):
    """Parse in a new parser, as a new process would."""
    from qfit.project import parse as parse_module

    monkeypatch.setenv("QFIT_CACHE_DIR", str(cache_dir))
    parse_module._parser.cache_clear()
    try:
        return parse(text)
    finally:
        parse_module._parser.cache_clear()


def test_built_parser_is_cached_and_reused(tmp_path, monkeypatch):
    expected = parse(MINIMAL)
    assert _fresh_parse(monkeypatch, tmp_path / "cache") == expected   # folder created
    entry = tmp_path / "cache" / CACHE_FILE
    assert entry.stat().st_size > 0
    stamp = entry.stat().st_mtime_ns
    assert _fresh_parse(monkeypatch, tmp_path / "cache") == expected
    assert entry.stat().st_mtime_ns == stamp          # loaded, not rebuilt


@pytest.mark.parametrize("damage", ["garbage", "empty", "truncated", "key-then-garbage"])
def test_damaged_parser_cache_is_rebuilt(tmp_path, monkeypatch, capfd, damage):
    expected = _fresh_parse(monkeypatch, tmp_path)
    entry = tmp_path / CACHE_FILE
    good = entry.read_bytes()
    key = good.split(b"\n", 1)[0] + b"\n"
    entry.write_bytes({"garbage": b"not a pickle", "empty": b"",
                       "truncated": good[:len(good) // 2],
                       "key-then-garbage": key + b"not a pickle"}[damage])
    capfd.readouterr()
    assert _fresh_parse(monkeypatch, tmp_path) == expected
    assert entry.read_bytes().startswith(key) and len(entry.read_bytes()) > len(key)
    stamp = entry.stat().st_mtime_ns                  # rewritten, and now loaded:
    assert _fresh_parse(monkeypatch, tmp_path) == expected
    assert entry.stat().st_mtime_ns == stamp
    assert capfd.readouterr() == ("", "")             # silently


def test_errors_are_the_same_with_a_cached_parser(tmp_path, monkeypatch):
    bad = MINIMAL.replace("model = Decay", "model =")
    messages = []
    for _ in range(2):
        with pytest.raises(ProjectError) as info:
            _fresh_parse(monkeypatch, tmp_path, bad)
        messages.append(str(info.value))
    assert (tmp_path / CACHE_FILE).is_file()
    assert messages[0] == messages[1] and "missing value after 'model ='" in messages[0]


@pytest.mark.parametrize("where", ["inside-a-file", "entry-is-a-folder", "no-such-user",
                                   "read-only-folder"])
def test_unusable_cache_never_breaks_parsing(tmp_path, monkeypatch, capfd, where):
    import os

    monkeypatch.chdir(tmp_path)
    if where == "inside-a-file":            # the cache folder would be inside a file
        (tmp_path / "a-file").write_text("")
        folder = tmp_path / "a-file" / "cache"
    elif where == "entry-is-a-folder":      # neither read nor written
        folder = tmp_path / "cache"
        (folder / CACHE_FILE).mkdir(parents=True)
    elif where == "no-such-user":           # '~user' that cannot be expanded
        folder = "~no-such-user-qfit/cache"
    else:
        if os.geteuid() == 0:
            pytest.skip("root ignores directory permissions")
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
    expected = parse(MINIMAL)
    capfd.readouterr()
    try:
        assert _fresh_parse(monkeypatch, folder) == expected
        assert _fresh_parse(monkeypatch, folder) == expected
    finally:
        if where == "read-only-folder":
            folder.chmod(0o755)
    assert capfd.readouterr() == ("", "")
    assert not (tmp_path / "~no-such-user-qfit").exists()


def test_cr_only_line_ends_are_named():
    err = error_of(MINIMAL.replace("\n", "\r"))
    assert (err.line, err.col) == (1, len("model = Decay") + 1)
    assert "lone CR (carriage return)" in str(err) and "LF or CR LF" in str(err)
    # CR LF files still parse (tested above); a stray CR inside a line of an
    # LF file is whitespace, as before
    assert parse(MINIMAL.replace("model = Decay", "model = Decay\r ")).model == "Decay"


# -- long and huge tokens ------------------------------------------------------

def _in_a_child(code: str, timeout: float = 60):
    """Run ``code`` in a fresh interpreter; a quadratic parser would hang it for
    minutes on the megabyte tokens below, so the timeout turns a hang into a
    failure (it measures no speed)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_a_megabyte_number_token_is_rejected_at_its_position():
    out = _in_a_child(f"""
from qfit.errors import ProjectError
from qfit.project import parse_project
text = {MINIMAL!r}.replace("0 k 1/s 0 0.5 10", "0 k 1/s 0 " + "1" * 1_000_000 + "x 10")
try:
    parse_project(text, "p.qfp", check_files=False)
except ProjectError as exc:
    print(str(exc).splitlines()[0])
""")
    assert out.strip() == ("p.qfp:9:13: column 'init' of parameter 0 must be a number (C "
                           "syntax, e.g. 1.5, -2e-3, inf), found '1111111111111111111111111111"
                           "111111111111'...")


@pytest.mark.parametrize("digits", [19, 5000])
def test_huge_integers_are_too_large_not_malformed(digits):
    big = "9" * digits
    error = error_of(MINIMAL.replace("timing: 1", f"timing: {big}"))
    assert (error.line, error.col) == (2, 9)
    assert "object count of 'timing:' is too large (at most 100000)" in error.message
    error = error_of(MINIMAL.replace("  0 10 5", f"  {big} 10 5"))
    assert (error.line, error.col) == (3, 3)
    assert "object number" in error.message and "is too large" in error.message
    error = error_of(MINIMAL.replace("  0 LSQ - 0 1 1 0", f"  0 LSQ - 0 1 1 {big}"))
    assert (error.line, error.col) == (5, 17)
    assert "column 'nstop' of objective 0: the integer" in error.message
    assert "is too large (at most 18 digits)" in error.message
    assert convert("9" * 18, "int") == 10 ** 18 - 1


def test_special_data_files_say_what_they_are(tmp_path):
    import os

    os.mkfifo(tmp_path / "c.txt")
    (tmp_path / "p.qfp").write_text(MINIMAL)
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "p.qfp")
    assert (info.value.line, info.value.col) == (11, 13)
    assert info.value.detail == (f"data file of output 'z_c' is a named pipe (FIFO), not a data "
                                 f"file: {tmp_path / 'c.txt'} (paths are relative to the project "
                                 f"file)")
    (tmp_path / "c.txt").unlink()
    (tmp_path / "c.txt").symlink_to(tmp_path / "gone.txt")
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "p.qfp")
    assert "is a symbolic link to a file that does not exist" in info.value.detail


def test_special_and_oversized_project_files_say_what_they_are(tmp_path):
    import os

    fifo = tmp_path / "pipe.qfp"
    os.mkfifo(fifo)
    (tmp_path / "null.qfp").symlink_to("/dev/null")
    (tmp_path / "dangling.qfp").symlink_to(tmp_path / "gone.qfp")
    big = tmp_path / "big.qfp"
    with open(big, "wb") as handle:
        handle.truncate(64 * 2**20 + 1)
    expected = {
        fifo: "is a named pipe (FIFO), not a project file",
        tmp_path / "null.qfp": "is a device, not a project file",
        tmp_path / "dangling.qfp": f"is a symbolic link to a file that does not exist "
                                   f"({tmp_path / 'gone.qfp'}), not a project file",
        big: "is 67108865 bytes; a project file has at most 64 MiB (is this the right file?)",
        tmp_path / "missing.qfp": "project file not found",
        tmp_path: "is a directory, not a project file",
    }
    for path, message in expected.items():
        with pytest.raises(ProjectError) as info:
            load_project(path)
        assert str(info.value) == f"{path}: {message}"
