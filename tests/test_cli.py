"""The command line as users run it: switches, exit statuses, messages,
result files (deterministic, atomic, loadable in Octave and gnuplot)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fitkit import copy_models, make_data, oscillator_text, run_qfit

#: sigma of the position as the data's noise has it (0.001 of its range), so no warning
START = dict(k=3.5, c=0.4, sigma=0.002)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A folder with data, a fit project and one converged fit's results."""
    folder = tmp_path_factory.mktemp("cli")
    make_data(folder, oscillator_text(), noise=0.001, seed=1)
    (folder / "fit.qfp").write_text(oscillator_text(**START))
    out = run_qfit(folder / "fit.qfp", "-R", check=True)
    return folder, out


def test_fit_prints_iterations_estimates_and_norms(fitted):
    folder, out = fitted
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["it", "objective", "infeas.", "step", "norm", "alpha", "active"]
    assert lines[1].split()[0] == "0"
    assert "converged: the next Gauss-Newton step would move the estimate" in out.stdout
    table = out.stdout[out.stdout.index("unknown"):]
    assert any(line.startswith("k ") for line in table.splitlines())
    assert "delay(position)" in table and "offset(position)" in table
    assert "weighted l1" in out.stdout and "spring_force" in out.stdout  # -R
    assert out.stderr == ""
    for suffix in (".m", ".plot", ".restart.json"):
        assert (folder / f"fit{suffix}").is_file()


def test_strict_turns_warnings_into_exit_4(fitted, tmp_path):
    """Sigmas 5x the noise: converged, with a variance-factor warning on
    stderr and in both result files; --strict makes that exit 4."""
    folder, _ = fitted
    (tmp_path / "wide.qfp").write_text(oscillator_text(**{**START, "sigma": 0.01},
                                                       data=str(folder / "data")))
    plain = run_qfit(tmp_path / "wide.qfp", "-o", tmp_path / "plain")
    assert plain.returncode == 0
    warning = [line for line in plain.stderr.splitlines() if line.startswith("qfit: warning: ")]
    assert len(warning) == 1 and warning[0].startswith("qfit: warning: variance factor 0.0")
    assert warning[0].endswith(" outside [0.1, 10]: the sigmas do not describe the residuals "
                               "(the standard deviations are scaled by it)")
    strict = run_qfit(tmp_path / "wide.qfp", "--strict", "-q", "-o", tmp_path / "strict")
    # -q silences the console, but warnings that fail the run are its errors
    assert strict.returncode == 4 and strict.stdout == "" and strict.stderr == warning[0] + "\n"
    import yaml

    summary = yaml.safe_load((tmp_path / "strict" / "wide.yaml").read_text())
    assert summary["converged"] is True
    assert summary["warnings"] == [warning[0][len("qfit: warning: "):]]
    text = (tmp_path / "strict" / "wide.m").read_text()
    assert "qfit.warnings = {'variance factor 0.0" in text
    quiet_ok = run_qfit(folder / "fit.qfp", "--strict", "-q", "-o", tmp_path / "ok")
    assert quiet_ok.returncode == 0


def test_results_are_byte_identical_across_runs(fitted, tmp_path):
    folder, _ = fitted
    run_qfit(folder / "fit.qfp", "-q", "-o", tmp_path, check=True)
    for suffix in (".m", ".plot"):
        assert (tmp_path / f"fit{suffix}").read_bytes() == (folder / f"fit{suffix}").read_bytes()
    text = (folder / "fit.m").read_text()
    assert str(folder) not in text and str(folder) not in (folder / "fit.plot").read_text()


def test_quiet_prints_nothing(fitted, tmp_path):
    folder, _ = fitted
    out = run_qfit(folder / "fit.qfp", "-q", "-o", tmp_path)
    assert out.returncode == 0 and out.stdout == "" and out.stderr == ""


def test_verbose_adds_the_termination_measure_columns(fitted, tmp_path):
    folder, _ = fitted
    out = run_qfit(folder / "fit.qfp", "-v", "-o", tmp_path, check=True)
    header, first = out.stdout.splitlines()[:2]
    assert header.split()[-4:] == ["measure", "merit", "wt.", "failed"]
    assert len(first.split()) == 9


def test_iteration_limit_gives_exit_3_and_marked_results(fitted, tmp_path):
    folder, _ = fitted
    out = run_qfit(folder / "fit.qfp", "-i", "1", "-q", "-o", tmp_path)
    assert out.returncode == 3
    assert "not converged: the iteration limit was reached" in out.stderr
    text = (tmp_path / "fit.m").read_text()
    assert "qfit.converged = false;" in text and "qfit.iterations = 1;" in text


def test_warm_start_switches(fitted, tmp_path):
    folder, _ = fitted
    for flag in ("-c", "-w"):
        out = run_qfit(folder / "fit.qfp", flag, check=True)
        iterations = [line for line in out.stdout.splitlines()[1:] if line[:4].strip().isdigit()]
        assert len(iterations) <= 2, out.stdout  # iteration 0 and at most one step
    assert "qfit.options.warm_start = true;" in (folder / "fit.m").read_text()
    out = run_qfit(folder / "fit.qfp", "-c", "-o", tmp_path)
    assert out.returncode == 2
    assert "no restart file to continue from" in out.stderr


def test_tolerance_and_levenberg_switches_are_used(fitted, tmp_path):
    folder, _ = fitted
    run_qfit(folder / "fit.qfp", "-q", "-a", "1e-4", "-t", "1e-6", "-l", "0.5", "-o", tmp_path,
             check=True)
    text = (tmp_path / "fit.m").read_text()
    assert "qfit.options.kkt_tol = 0.0001;" in text
    assert "qfit.options.integrator_tol = 1e-06;" in text
    assert "qfit.options.levenberg = 0.5;" in text


@pytest.mark.parametrize("args,message", [
    (["-a", "0"], "qfit: error: -a (KKT tolerance) must be > 0, got 0"),
    (["-t", "2"], "qfit: error: -t (integrator tolerance) must lie in [1e-14, 0.01], got 2"),
    (["-t", "1e-300"], "qfit: error: -t (integrator tolerance) must lie in [1e-14, 0.01], "
                       "got 1e-300"),
    (["-i", "-1"], "qfit: error: -i (maximum iterations) must be >= 0, got -1"),
    (["-l", "-1"], "qfit: error: -l (Levenberg-Marquardt factor) must be >= 0, got -1"),
    (["-i", "x"], "argument -i/--max-iter: invalid int value: 'x'"),
])
def test_bad_options_exit_2(fitted, args, message):
    folder, _ = fitted
    out = run_qfit(folder / "fit.qfp", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_force_rebuilds_the_cache(tmp_path):
    from qfit.data import load_series
    from qfit.data.series import CACHE_MIN_BYTES

    make_data(tmp_path, oscillator_text(), noise=0.001, seed=1)
    data = tmp_path / "data" / "x.txt"
    lines = data.read_text().splitlines()
    # samples past the horizon are unused; they make the file big enough to be cached
    lines += lines[-1:] * (CACHE_MIN_BYTES // len(lines[-1]) + 1)
    data.write_text("\n".join(lines) + "\n")
    (tmp_path / "fit.qfp").write_text(oscillator_text(**START))
    run_qfit("check", tmp_path / "fit.qfp", "-q", check=True)
    entry = tmp_path / "data" / ".qfit-cache" / "x.txt.raw.h5"
    assert load_series(data, 0.01).from_cache
    before = entry.stat().st_mtime_ns
    run_qfit(tmp_path / "fit.qfp", "-q", "-o", tmp_path / "cached", check=True)
    assert entry.stat().st_mtime_ns == before
    run_qfit(tmp_path / "fit.qfp", "-F", "-q", "-o", tmp_path / "forced", check=True)
    assert entry.stat().st_mtime_ns != before
    assert ((tmp_path / "forced" / "fit.yaml").read_text()
            == (tmp_path / "cached" / "fit.yaml").read_text())


def test_project_error_shows_position_and_caret(tmp_path):
    (tmp_path / "bad.qfp").write_text(oscillator_text().replace("0 k 1/s^2 0.1 4", "0 k 1/s^2 0.1 x4"))
    out = run_qfit(tmp_path / "bad.qfp")
    assert out.returncode == 2
    lines = out.stderr.splitlines()
    assert lines[0] == (f"qfit: error: {tmp_path / 'bad.qfp'}:10:17: column 'init' of parameter 0 "
                        f"must be a number (C syntax, e.g. 1.5, -2e-3, inf), found 'x4'")
    assert lines[1] == "      0 k 1/s^2 0.1 x4 100 inf 1 n"
    assert lines[2] == "    " + " " * 16 + "^^"
    assert "Traceback" not in out.stderr


def test_unknown_model_lists_available_ones(tmp_path):
    make_data(tmp_path, oscillator_text())
    (tmp_path / "p.qfp").write_text(oscillator_text().replace("DeadZoneOscillator", "DeadZoneOsc"))
    out = run_qfit("check", tmp_path / "p.qfp")
    assert out.returncode == 2
    assert f"{tmp_path / 'p.qfp'}:1:9:" in out.stderr
    assert "DeadZoneOscillator" in out.stderr


def test_name_mismatch_with_model(tmp_path):
    make_data(tmp_path, oscillator_text())
    (tmp_path / "p.qfp").write_text(oscillator_text().replace(" 2 d m ", " 2 dd m "))
    out = run_qfit("check", tmp_path / "p.qfp")
    assert out.returncode == 2
    assert f"{tmp_path / 'p.qfp'}:9:1:" in out.stderr
    assert "missing: d; not in the model: dd (did you mean d?)" in out.stderr


def test_check_summary_and_short_data(tmp_path):
    make_data(tmp_path, oscillator_text())
    out = run_qfit("check", tmp_path / "truth.qfp", check=True)
    assert "model    DeadZoneOscillator (2 states, 3 params, 0 controls, 2 outputs, 2 switches)" \
        in out.stdout
    assert "horizon  0 .. 10 s in 1 time slice, 10 shooting intervals" in out.stdout
    assert "params   3 free, 0 fixed" in out.stdout
    assert "delays   1 free, 1 fixed" in out.stdout
    assert "data/x.txt: 1001 samples at 0.01 s, 0 .. 10 s (horizon 10 s)" in out.stdout
    lines = (tmp_path / "data" / "x.txt").read_text().splitlines()
    (tmp_path / "data" / "x.txt").write_text("\n".join(lines[:500]) + "\n")
    out = run_qfit("check", tmp_path / "truth.qfp")
    assert out.returncode == 2
    assert ("truth.qfp:14:16: output 'position': " in out.stderr)   # at the project's line
    assert ("data/x.txt has 500 samples at 0.01 s, covering 0 .. 4.99 s, shorter "
            "than the horizon 10 s of the timing block") in out.stderr


def test_an_exception_in_a_model_is_reported_at_the_model_line(tmp_path):
    copy_models(tmp_path)
    (tmp_path / "z.txt").write_text("1\n" * 11)
    (tmp_path / "p.qfp").write_text("""\
model = models/decay.py:Broken
timing: 1
  0 1 1
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - 0 1 2 inf 1 n
params: 1
  0 k - 0 1 2 inf 1 n
outputs: 1
  0 z_c - z.txt n 0.1 1 0 y
""")
    out = run_qfit(tmp_path / "p.qfp")
    assert out.returncode == 2
    first, where = out.stderr.splitlines()
    assert first == "qfit: error: the model code raised RuntimeError: deliberately broken model"
    assert where.startswith(f"  {tmp_path / 'models' / 'decay.py'}:")
    assert "Traceback" not in out.stderr


def test_internal_failure_exits_1_without_traceback(tmp_path, monkeypatch, capsys):
    """A failure inside qfit itself (here: a threshold of the fit's checks
    made unusable) is an internal error, exit 1, with the hint to rerun with
    --debug."""
    from qfit.cli import main
    from qfit.fit import checks

    make_data(tmp_path, oscillator_text(), noise=0.001, seed=1)
    monkeypatch.setattr(checks, "MIN_Q", "a string")
    assert main([str(tmp_path / "truth.qfp"), "-q"]) == 1
    assert capsys.readouterr().err == (
        "qfit: internal error: TypeError: '<' not supported between instances of 'float' and "
        "'str'\nqfit: run again with --debug for a traceback to report\n")
    assert "Traceback" in run_qfit(tmp_path / "p.qfp", "--debug").stderr


def test_missing_project_and_usage():
    out = run_qfit("does-not-exist.qfp")
    assert out.returncode == 2
    assert out.stderr.strip() == "qfit: error: does-not-exist.qfp: project file not found"
    out = run_qfit("--version")
    assert out.returncode == 0 and out.stdout.startswith("qfit ")
    assert run_qfit().returncode == 2


def test_command_word_may_follow_options(fitted):
    folder, _ = fitted
    assert run_qfit("-q", "check", folder / "fit.qfp").returncode == 0


@pytest.mark.slow
def test_killed_runs_never_leave_partial_results(fitted, tmp_path):
    """SIGKILL at several moments: each result file is absent or complete."""
    folder, _ = fitted
    complete = tmp_path / "complete"
    run_qfit(folder / "fit.qfp", "-q", "-o", complete, check=True)
    reference = (complete / "fit.m").read_bytes()
    for delay in (0.3, 0.8, 1.2, 1.6, 2.0):
        out_dir = tmp_path / f"kill{delay}"
        proc = subprocess.Popen([sys.executable, "-m", "qfit", str(folder / "fit.qfp"), "-q",
                                 "-o", str(out_dir)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        m = out_dir / "fit.m"
        if m.exists():
            assert m.read_bytes() == reference
        plot = out_dir / "fit.plot"
        if plot.exists():
            assert plot.read_bytes() == (complete / "fit.plot").read_bytes()


@pytest.mark.skipif(shutil.which("octave") is None, reason="octave not installed")
def test_m_file_loads_in_octave(fitted):
    folder, _ = fitted
    script = ("source('fit.m'); printf('%.12g %d %d\\n', qfit.params.k.value, qfit.converged, "
              "numel(qfit.covariance_names)); A = load('fit.plot'); printf('%d %d\\n', size(A));")
    out = subprocess.run(["octave", "--no-gui", "--quiet", "--no-window-system", "--eval", script],
                         cwd=folder, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    k_line, size_line = out.stdout.split("\n")[:2]
    k, converged, n_cov = k_line.split()
    text = (folder / "fit.m").read_text()
    assert f"qfit.params.k.value = {float(k)!r}"[:28] in text
    assert converged == "1" and int(n_cov) == 6
    rows = len([l for l in (folder / "fit.plot").read_text().splitlines() if not l.startswith("#")])
    assert size_line.split() == [str(rows), str(1 + 2 + 2 + 2)]


@pytest.mark.skipif(shutil.which("gnuplot") is None, reason="gnuplot not installed")
def test_plot_file_loads_in_gnuplot(fitted):
    folder, _ = fitted
    out = subprocess.run(["gnuplot", "-e", "stats 'fit.plot' using 1:2 nooutput; "
                          "print STATS_records, STATS_max_x"], cwd=folder, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    records, max_x = out.stderr.split()[-2:] if not out.stdout.strip() else out.stdout.split()
    data = np.loadtxt(folder / "fit.plot")
    assert int(records) == data.shape[0] and float(max_x) == pytest.approx(10.0)


@pytest.mark.skipif(shutil.which("octave") is None or shutil.which("gnuplot") is None,
                    reason="octave or gnuplot not installed")
def test_residual_file_loads_in_octave_and_gnuplot(fitted):
    """Both programs read the residual file as the documented commands do
    (docs/results.md); the sums of squares agree with the norms in the .yaml."""
    import yaml

    folder, _ = fitted
    norms = yaml.safe_load((folder / "fit.yaml").read_text())["outputs"]
    script = ("r = load('fit.residuals'); w = r(r(:,1) == 0, 4); "
              "printf('%d %d %.15g\\n', size(r, 2), numel(w), sqrt(sum(w .^ 2)));")
    out = subprocess.run(["octave", "--no-gui", "--quiet", "--no-window-system", "--eval", script],
                         cwd=folder, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    columns, n, l2 = out.stdout.split()
    assert (int(columns), int(n)) == (4, norms["position"]["n"])
    assert float(l2) == pytest.approx(norms["position"]["weighted_l2"], rel=1e-9)
    out = subprocess.run(["gnuplot", "-e", "stats 'fit.residuals' using ($1 == 1 ? $4 : 1/0) "
                          "nooutput; print STATS_records"], cwd=folder, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int((out.stdout or out.stderr).split()[-1]) == norms["spring_force"]["n"]


def test_restart_files_are_checked(fitted, tmp_path):
    """A warm start takes fixed initial states from the project, refuses a
    restart file of another project and reports a damaged one (exit 2)."""
    import json

    folder, _ = fitted
    work = tmp_path / "w"
    shutil.copytree(folder, work)
    run_qfit(work / "fit.qfp", "-q", check=True)
    (work / "other.qfp").write_text((work / "fit.qfp").read_text())
    shutil.copy(work / "fit.restart.json", work / "other.restart.json")
    out = run_qfit(work / "other.qfp", "-c")
    assert out.returncode == 2 and "belongs to project 'fit.qfp', not 'other.qfp'" in out.stderr

    data = json.loads((work / "fit.restart.json").read_text())
    data["nodes"][3][0] = float("nan")
    (work / "fit.restart.json").write_text(json.dumps(data))
    out = run_qfit(work / "fit.qfp", "-c")
    assert out.returncode == 2 and "is damaged (values that are not finite)" in out.stderr

    run_qfit(work / "fit.qfp", "-q", check=True)
    (work / "fit.qfp").write_text(oscillator_text(**START).replace(
        "  1 v m/s -5 0 5 inf 1 y", "  1 v m/s -5 0.7 5 inf 1 y"))
    run_qfit(work / "fit.qfp", "-c", "-q", "-i", "0")
    assert "qfit.states.v.value = 0.7;" in (work / "fit.m").read_text()


@pytest.mark.parametrize("args,message", [
    (["-l", "inf"], "-l (Levenberg-Marquardt factor) must be >= 0, got inf"),
    (["--window", "0:inf"], "window 0:inf: T0 and T1 must be finite"),
])
def test_infinite_option_values_exit_2(fitted, args, message):
    folder, _ = fitted
    out = run_qfit(folder / "fit.qfp", *args)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr


def test_output_dir_that_is_a_file_fails_before_fitting(fitted, tmp_path):
    folder, _ = fitted
    (tmp_path / "afile").write_text("")
    out = run_qfit(folder / "fit.qfp", "-o", tmp_path / "afile")
    assert out.returncode == 2
    assert out.stderr.strip() == f"qfit: error: -o {tmp_path / 'afile'}: exists and is not a folder"
    assert out.stdout == ""


def test_unwritable_output_paths_exit_2(tmp_path):
    make_data(tmp_path, oscillator_text())
    (tmp_path / "afile").write_text("")
    out = run_qfit("simulate", tmp_path / "truth.qfp", "-o", tmp_path / "afile")
    assert out.returncode == 2 and out.stderr.startswith(f"qfit: error: {tmp_path / 'afile'}")
    assert "Traceback" not in out.stderr and "internal error" not in out.stderr


@pytest.mark.parametrize("command", ["fit", "simulate", "eig", "plot", "deps"])
def test_an_empty_output_folder_is_refused(command, capsys):
    from qfit.cli import main

    with pytest.raises(SystemExit) as info:
        main([command, "p.qfp", "-o", ""])
    assert info.value.code == 2
    assert capsys.readouterr().err.endswith(
        "qfit: error: argument -o/--output-dir: the folder name is empty\n")


# -- the command word and the shared options ----------------------------------

@pytest.mark.parametrize("argv, expected", [
    (["p.qfp"], ["fit", "p.qfp"]),
    (["-i", "5", "p.qfp"], ["fit", "-i", "5", "p.qfp"]),
    (["fit", "-q", "p.qfp"], ["fit", "-q", "p.qfp"]),
    (["-q", "check", "p.qfp"], ["check", "-q", "p.qfp"]),
    (["-qv", "--debug", "-F", "eig", "p.qfp"], ["eig", "-qv", "--debug", "-F", "p.qfp"]),
    (["-o", "check", "p.qfp"], ["fit", "-o", "check", "p.qfp"]),   # a value, not the command
    (["p.qfp", "-o", "plot"], ["fit", "p.qfp", "-o", "plot"]),
    (["--", "check"], ["fit", "--", "check"]),
    (["diff", "a.yaml", "b.yaml"], ["diff", "a.yaml", "b.yaml"]),
])
def test_command_word_comes_first_and_fit_is_the_default(argv, expected):
    from qfit.cli import with_command

    assert with_command(argv) == expected


def test_an_option_with_a_value_before_the_command_word_is_explained(capsys):
    from qfit.cli import main

    assert main(["-t", "1e-6", "simulate", "p.qfp"]) == 2
    assert capsys.readouterr().err == (
        "qfit: error: options other than -q, -v, --debug and -F go after the command word: "
        "qfit simulate -t 1e-6 p.qfp\n")
    from qfit.cli import unknown_command

    assert unknown_command(["-o", "check", "p.qfp"]) is None    # -o's value: a fit
    assert unknown_command(["-i", "5", "p.qfp"]) is None


def test_an_option_value_spelt_like_a_command_stays_a_value():
    from qfit.cli import build_parser, with_command

    args = build_parser(("fit",)).parse_args(with_command(["-q", "-o", "check", "p.qfp"]))
    assert (args.command, args.project, args.output_dir, args.quiet) == ("fit", "p.qfp",
                                                                         "check", True)


@pytest.mark.parametrize("argv, suggestion", [
    (["chek", "p.qfp"], "check"), (["-q", "fitt", "p.qfp"], "fit"), (["plots"], "plot"),
])
def test_misspelt_command_is_named_with_a_suggestion(argv, suggestion, capsys, tmp_path,
                                                     monkeypatch):
    from qfit.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    word = next(w for w in argv if not w.startswith("-"))
    assert capsys.readouterr().err == (
        f"qfit: error: unknown command '{word}' (did you mean '{suggestion}'?); the commands "
        f"are fit, check, simulate, plot, diff, deps, eig, init, batch, multistart, profile\n")


def test_project_files_are_not_taken_for_misspelt_commands(capsys, tmp_path, monkeypatch):
    from qfit.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["chek.qfp"]) == 2
    assert capsys.readouterr().err == "qfit: error: chek.qfp: project file not found\n"
    (tmp_path / "chek").write_text("")           # an existing file is the project
    assert main(["chek"]) == 2
    assert "unknown command" not in capsys.readouterr().err


def _help(capsys, *argv) -> str:
    from qfit.cli import main

    with pytest.raises(SystemExit) as info:
        main([*argv, "-h"])
    assert info.value.code == 0
    return capsys.readouterr().out


def test_each_command_help_states_its_own_exit_status(capsys):
    from qfit.cli import COMMANDS

    takes_force = {"fit", "check", "simulate", "eig", "multistart", "profile"}   # the commands that load data
    for name in COMMANDS:
        text = _help(capsys, name)
        assert (" -F, --force " in text) == (name in takes_force), name
        assert ("not converged" in text) == (name in ("fit", "batch")), name
        assert ("QFIT_CACHE_DIR" in text) == (name != "diff"), name
        if name not in ("fit", "diff", "batch"):
            assert "exit status: 0 success, 2 bad input (project, data, model or option)" in text
    assert "exit status: 0 converged, 3 not converged" in _help(capsys, "fit")
    assert ("exit status: 0 the files agree, 1 something differs (or an internal failure),\n"
            "2 a file cannot be read or an option is bad.") in _help(capsys, "diff")
    top = _help(capsys)
    assert "diff exits\nwith 1 when the files differ" in top and "QFIT_CACHE_DIR" in top


def test_shared_options_mean_the_same_in_every_command():
    from qfit.cli import build_parser

    parser = build_parser()
    for name in ("fit", "simulate", "eig"):
        args = parser.parse_args([name, "p.qfp", "-t", "1e-6", "-o", "out", "-q", "-F"])
        assert (args.tol, args.output_dir, args.quiet, args.force) == (1e-6, "out", True, True)
        assert parser.parse_args([name, "p.qfp"]).tol == 1e-8
    args = parser.parse_args(["deps", "p.qfp", "-o", "out", "-v"])
    assert (args.output_dir, args.verbose) == ("out", True)


def test_diff_takes_no_force_option(capsys):
    from qfit.cli import main

    for argv in (["diff", "-F", "a.yaml", "b.yaml"], ["-F", "diff", "a.yaml", "b.yaml"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "qfit: error: unrecognized arguments: -F" in capsys.readouterr().err


@pytest.mark.parametrize("command", [[], ["check"]])
def test_a_reader_that_leaves_early_loses_nothing(fitted, tmp_path, command):
    """``qfit p.qfp | head -1``: the fit goes on, writes every result file and
    exits with the status it earned; no traceback, no 'internal error'."""
    folder, _ = fitted
    out = tmp_path / "out"
    extra = ["-o", str(out)] if not command else []
    child = subprocess.Popen([sys.executable, "-m", "qfit", *command, *extra,
                              str(folder / "fit.qfp")], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE)
    child.stdout.readline()
    child.stdout.close()            # the reader goes away after the first line
    err = child.stderr.read().decode()
    assert child.wait(timeout=120) == 0 and err == ""
    if not command:
        assert sorted(p.name for p in out.iterdir()) == [
            "fit.m", "fit.plot", "fit.residuals", "fit.restart.json", "fit.yaml"]
        run_qfit("-q", "-o", tmp_path / "whole", folder / "fit.qfp", check=True)
        for name in ("fit.m", "fit.yaml", "fit.plot", "fit.residuals", "fit.restart.json"):
            assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


@pytest.mark.parametrize("closed", [1, 2])
def test_a_closed_console_at_start_loses_nothing(fitted, tmp_path, closed):
    """``qfit p.qfp >&-`` (or ``2>&-``): Python starts without that stream; the
    fit still writes every result file and exits with its own status."""
    import os

    folder, _ = fitted
    child = subprocess.run([sys.executable, "-m", "qfit", "-o", str(tmp_path / "out"),
                            str(folder / "fit.qfp")], preexec_fn=lambda: os.close(closed),
                           stdout=subprocess.DEVNULL if closed == 2 else None,
                           stderr=subprocess.PIPE if closed == 1 else None, timeout=120)
    assert child.returncode == 0
    if closed == 1:
        assert child.stderr == b""
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "fit.m", "fit.plot", "fit.residuals", "fit.restart.json", "fit.yaml"]


BAD_MODELS = '''\
import numpy as np
from qfit import Model


class Short(Model):
    states = ("c", "d")
    params = ("k",)
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        return [-p[0] * x[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class Raises(Short):
    def rhs(self, t, x, p, u):
        if np.any(x[0] < 2):
            raise ValueError("c below 2")
        return [-p[0] * x[0], x[1]]


class Undefined(Short):
    def rhs(self, t, x, p, u):
        return [np.sqrt(-p[0]) * x[0], x[1]]
'''

BAD_PROJECT = """\
model = models/bad.py:{model}
timing: 1
  0 0.5 2
objective: 1
  0 LSQ - 0 1 1 0
states: 2
  0 c - 0 1 2 inf 1 y
  1 d - 0 1 2 inf 1 y
params: 1
  0 k - 0.1 1 10 inf 1 n
outputs: 1
  0 z_c - c.txt n 0.1 0.01 0 y
geometry: 1
  0 0 0 0 y 0 0 0 y
"""


@pytest.mark.parametrize("command", [["check"], []])
def test_errors_in_the_model_code_point_at_the_model(tmp_path, command):
    """A wrong rhs shape, an exception in the model's own code and a model
    that is not finite at the start: exit 2 from check and fit alike, the
    message names the model (and the user's line), no 'internal error'."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "bad.py").write_text(BAD_MODELS)
    (tmp_path / "c.txt").write_text("1\n0.9\n0.8\n0.7\n0.6\n0.5\n")
    expected = {
        "Short": ("qfit: error: model Short: rhs() returned 1 row, expected 2 (one per state: "
                  "c, d); models/bad.py:10 in Short.rhs\n"),
        "Raises": ("qfit: error: the model code raised ValueError: c below 2\n  "
                   + str(tmp_path / "models" / "bad.py")
                   + ':20 in rhs: raise ValueError("c below 2")\n'),
        "Undefined": ("qfit: error: model Undefined: rhs() is not finite at the start "
                      "(t = 0, the initial values) in c\n"),
    }
    for model, message in expected.items():
        (tmp_path / f"{model}.qfp").write_text(BAD_PROJECT.format(model=model))
        out = run_qfit(*command, tmp_path / f"{model}.qfp", "-q", cwd=tmp_path)
        assert (out.returncode, out.stderr) == (2, message), model
