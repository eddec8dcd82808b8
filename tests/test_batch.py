"""qfit batch: the result files of 'qfit PROJECT', make-like skipping, a
failing project reported beside the others, Ctrl-C keeps what finished."""

from __future__ import annotations

import shutil
import sys

import pytest

from fitkit import make_data, oscillator_text
from qfit.cli import main

KINDS = ("m", "yaml", "plot", "residuals", "restart.json")


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    """A folder with the oscillator's measurements (data/x.txt, data/f.txt)."""
    return make_data(tmp_path_factory.mktemp("measured"), oscillator_text(), noise=0.01).parent


@pytest.fixture
def projects(tmp_path, measured, monkeypatch):
    """a.qfp and b.qfp (other start values) on the same measurements, in tmp_path."""
    shutil.copytree(measured / "data", tmp_path / "data")
    (tmp_path / "a.qfp").write_text(oscillator_text())
    (tmp_path / "b.qfp").write_text(oscillator_text(k=2, c=1))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def batch(capsys, *args):
    status = main(["batch", *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_results_are_those_of_the_fit_and_a_rerun_skips_them(projects, capsys):
    status, out, _ = batch(capsys, "-j", "2", "a.qfp", "b.qfp")
    assert status == 0
    lines = out.splitlines()
    assert lines[0].startswith("a.qfp: fitted, converged, objective ")
    assert lines[1].startswith("b.qfp: fitted, converged, objective ")
    assert lines[2] == "2 projects: 2 fitted, 0 up to date, 0 failed"
    assert main(["-q", "-o", "ref", "a.qfp"]) == 0
    for kind in KINDS:
        assert (projects / f"a.{kind}").read_bytes() == (projects / "ref" / f"a.{kind}").read_bytes()
    stamps = {kind: (projects / f"b.{kind}").stat().st_mtime_ns for kind in KINDS}

    (projects / "a.qfp").touch()   # a changed input: a is fitted again, b is not
    status, out, _ = batch(capsys, "-j", "1", "a.qfp", "b.qfp", "a.qfp")
    assert status == 0
    assert out.splitlines()[1:] == ["b.qfp: up to date",
                                    "2 projects: 1 fitted, 1 up to date, 0 failed"]
    assert stamps == {kind: (projects / f"b.{kind}").stat().st_mtime_ns for kind in KINDS}


def test_a_failing_project_is_reported_and_the_others_fitted(projects, capsys):
    (projects / "bad.qfp").write_text(oscillator_text(data="nowhere"))
    (projects / "slow.qfp").write_text(oscillator_text(k=2, c=1))
    status, out, err = batch(capsys, "-j", "1", "-o", "out", "bad.qfp", "a.qfp", "slow.qfp",
                             "-i", "1")
    lines = out.splitlines()
    assert lines[0] == ("bad.qfp: failed: bad.qfp:14:16: data file of output 'position' not "
                        "found: nowhere/x.txt (paths are relative to the project file)")
    assert lines[1].startswith("a.qfp: fitted, not converged (")
    assert lines[3] == "3 projects: 2 fitted, 0 up to date, 1 failed"
    assert status == 2   # bad input is worse than not converged
    assert (projects / "out" / "slow.yaml").is_file() and not (projects / "bad.m").exists()


def test_not_converged_is_status_3(projects, capsys):
    status, out, _ = batch(capsys, "-j", "1", "a.qfp", "-i", "1")
    assert status == 3
    assert "a.qfp: fitted, not converged (" in out


def test_interrupted_batch_keeps_what_finished(projects, capsys, monkeypatch):
    from qfit.parallel.progress import TaskProgress

    counted = TaskProgress.task_done

    def interrupt(self, objective=None):
        raise KeyboardInterrupt
    monkeypatch.setattr(TaskProgress, "task_done", interrupt)
    status, out, err = batch(capsys, "-j", "1", "a.qfp", "b.qfp")
    assert status == 130 and err.endswith("qfit: interrupted\n")
    assert out.splitlines()[-1] == "2 projects: 1 fitted, 0 up to date, 0 failed, 1 not run"
    assert (projects / "a.m").is_file() and not (projects / "b.m").exists()
    monkeypatch.setattr(TaskProgress, "task_done", counted)
    status, out, _ = batch(capsys, "-j", "1", "a.qfp", "b.qfp")
    assert status == 0
    assert out.splitlines()[0] == "a.qfp: up to date"
    assert out.splitlines()[1].startswith("b.qfp: fitted, converged")


def test_two_projects_that_would_write_the_same_files(projects, capsys):
    (projects / "sub").mkdir()
    shutil.copy(projects / "a.qfp", projects / "sub" / "a.qfp")
    status, _, err = batch(capsys, "-o", "out", "a.qfp", "sub/a.qfp")
    assert status == 2
    assert err == ("qfit: error: a.qfp and sub/a.qfp would write the same result files (a.m in "
                   "one folder); rename one or fit them in separate runs\n")


def test_scheduler_without_dask(projects, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    status, _, err = batch(capsys, "--scheduler", "tcp://127.0.0.1:8786", "a.qfp")
    assert status == 2
    assert err == ("qfit: error: --scheduler needs the optional package dask.distributed: "
                   "pip install 'qfit[dask]'\n")


def test_jobs_must_be_positive(projects, capsys):
    with pytest.raises(SystemExit) as caught:
        main(["batch", "-j", "0", "a.qfp"])
    assert caught.value.code == 2
    assert "argument -j/--jobs: must be >= 1, got 0" in capsys.readouterr().err
