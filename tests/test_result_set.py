"""A fit's result files form one set (qfit.io.resultset): every file carries
the set's run id, a mixed set is refused by plot, diff, -c and eig
--from-fit with one message and is out of date for make, old files without
an id still read, and temporary files of killed runs are removed.  The kill
campaign sends SIGKILL to real fits at seeded random moments, over the whole
run and inside the writing phase, and counts the sets it leaves."""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from qfit.atomic import TEMP_NAME, PendingFile, remove_orphans
from qfit.cli import main
from qfit.io import resultset
from qfit.io.paths import result_paths
from qfit.io.runid import KINDS, MixedResultsError, check_result_set, read_run_id, run_id
from resultkit import write_project

#: two fits of the same project whose five files all differ
VARIANTS = {"A": ("-t", "1e-8"), "B": ("-t", "1e-7")}
MIXED = "the result files come from different fits"


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    folder = tmp_path_factory.mktemp("set")
    write_project(folder, "osc")
    shutil.rmtree(folder / "sim")
    return folder


@pytest.fixture
def project(template, tmp_path):
    shutil.copytree(template, tmp_path, dirs_exist_ok=True)
    return tmp_path / "osc.qfp"


@pytest.fixture(scope="module")
def cached_template(tmp_path_factory):
    """The project with data files large enough to be cached (qfit.data.series.CACHE_MIN_BYTES)."""
    from fitkit import oscillator_text
    from resultkit import SMALL

    folder = tmp_path_factory.mktemp("cached")
    path = folder / "osc.qfp"
    path.write_text(oscillator_text(**SMALL, k=4, c=0.3, dt=2.5e-4))
    assert main(["simulate", "-q", str(path), "--write-measurements", str(folder / "data"), "--noise",
                 "0.001", "--seed", "1", "-o", str(folder / "sim")]) == 0
    shutil.rmtree(folder / "sim")
    path.write_text(oscillator_text(**SMALL, k=4.3, c=0.27, dt=2.5e-4))
    return folder


@pytest.fixture
def cached_project(cached_template, tmp_path):
    shutil.copytree(cached_template, tmp_path, dirs_exist_ok=True)
    return tmp_path / "osc.qfp"


def _fit(project, *options) -> int:
    return main(["-q", *options, str(project)])


def _paths(project) -> dict[str, Path]:
    return result_paths(project, None)


def _ids(project) -> dict[str, str | None]:
    return {kind: read_run_id(kind, path) for kind, path in _paths(project).items()}


_ID_LINE = re.compile(r"^(qfit\.run_id = '[0-9a-f]+';|run_id: \S+| \"run_id\": \"[0-9a-f]+\",|"
                      r"# run_id: [0-9a-f]+)\n", re.M)


def _without_id(text: str) -> str:
    stripped, n = _ID_LINE.subn("", text, count=1)
    assert n == 1
    return stripped


def _strip_ids(project) -> None:
    """Make the files look like an earlier version's: no run id lines."""
    for path in _paths(project).values():
        path.write_text(_without_id(path.read_text()))


# ----------------------------------------------------------------------------- the run id

def test_every_file_carries_the_digest_of_its_set_and_a_refit_is_byte_identical(project):
    assert _fit(project) == 0
    paths = _paths(project)
    first = {kind: path.read_bytes() for kind, path in paths.items()}
    (ident,) = set(_ids(project).values())
    assert re.fullmatch(r"[0-9a-f]{16}", ident)
    assert run_id({kind: _without_id(first[kind].decode()) for kind in KINDS}) == ident

    import yaml

    from qfit.io.summary import read_summary

    assert yaml.safe_load(first["yaml"])["run_id"] == ident
    assert read_summary(paths["m"])["run_id"] == ident
    assert json.loads(first["restart"])["run_id"] == ident

    assert _fit(project) == 0
    assert {kind: path.read_bytes() for kind, path in paths.items()} == first
    assert not [p for p in project.parent.iterdir() if p.name.endswith(".tmp")]


def test_a_mixed_set_is_refused_with_one_message(project, capsys):
    paths = _paths(project)
    assert _fit(project, *VARIANTS["A"]) == 0
    old_yaml = paths["yaml"].read_bytes()
    id_a = read_run_id("yaml", paths["yaml"])
    assert _fit(project, *VARIANTS["B"]) == 0
    id_b = read_run_id("yaml", paths["yaml"])
    paths["yaml"].write_bytes(old_yaml)
    capsys.readouterr()
    head = (f"qfit: error: {project.parent}/osc.*: {MIXED} (osc.yaml from run {id_a}; osc.m, "
            f"osc.plot, osc.residuals and osc.restart.json from run {id_b}), as when a fit is "
            f"killed while it replaces them; ")
    for command, advice in ((["plot", str(project)], f"run 'qfit {project}' again"),
                            (["-q", "-c", str(project)], "run the fit again without -c/-w"),
                            (["diff", str(paths["m"]), str(paths["m"])], "run that fit again"),
                            (["eig", "-q", "--from-fit", str(project)],
                             f"run 'qfit {project}' again to rewrite it, or drop --from-fit")):
        assert main(command) == 2, command
        assert capsys.readouterr().err == head + advice + "\n"
    assert not any(p.suffix == ".png" for p in project.parent.iterdir())

    assert _fit(project) == 0 and _fit(project, "-c") == 0   # a whole new set reads again


def test_result_files_without_a_run_id_still_read(project, capsys):
    from qfit.io.restart import read_restart
    from qfit.io.summary import read_summary

    assert _fit(project) == 0
    paths = _paths(project)
    with_id = {kind: path.read_text() for kind, path in paths.items()}
    _strip_ids(project)
    assert set(_ids(project).values()) == {None}
    check_result_set(paths, "")
    assert "run_id" not in read_summary(paths["yaml"]) and "run_id" not in read_summary(paths["m"])
    assert "run_id" not in read_restart(paths["restart"])
    reference = project.parent / "reference.yaml"
    reference.write_text(with_id["yaml"])
    assert main(["diff", str(paths["yaml"]), str(reference)]) == 0
    assert main(["diff", str(paths["m"]), str(reference)]) == 0

    paths["plot"].write_text(with_id["plot"])   # one file of a newer fit among old ones
    with pytest.raises(MixedResultsError, match=r"\(osc\.yaml, osc\.m, osc\.residuals and "
                       r"osc\.restart\.json without a run id; osc\.plot from run [0-9a-f]{16}\)"):
        check_result_set(paths, "")
    paths["plot"].write_text(_without_id(with_id["plot"]))
    capsys.readouterr()
    assert _fit(project, "-c") == 0   # continues from the old restart file, writes a new set
    assert len(set(_ids(project).values())) == 1 and None not in _ids(project).values()


def test_a_damaged_file_is_left_to_its_own_reader(project, capsys):
    assert _fit(project) == 0
    _paths(project)["restart"].write_text("{not json")
    capsys.readouterr()
    assert _fit(project, "-c") == 2
    err = capsys.readouterr().err
    assert "the restart file is damaged" in err and MIXED not in err


# ----------------------------------------------------------------------------- interrupted writes

class _Killed(BaseException):
    pass


@pytest.fixture(scope="module")
def two_results(template):
    """(labels, FitResult of variant A, of variant B) of the template project."""
    from qfit import api

    problem = api.load_problem(api.load_project(template / "osc.qfp"))
    results = [api.fit(problem, api.FitOptions(rtol=float(VARIANTS[v][1]))) for v in "AB"]
    return problem.labels, results[0], results[1]


def _interrupted_write(monkeypatch, result, labels, paths, renames: int) -> None:
    """write_result_set stopped after ``renames`` renames (5: before the final touches)."""
    done = []
    commit = PendingFile.commit

    def counted(self):
        if len(done) == renames:
            raise _Killed
        done.append(self.path)
        return commit(self)

    set_mtime = resultset._set_mtime

    def no_touch(path, ns):
        if ns:
            raise _Killed
        set_mtime(path, ns)

    monkeypatch.setattr(PendingFile, "commit", counted)
    monkeypatch.setattr(resultset, "_set_mtime", no_touch)
    with pytest.raises(_Killed):
        resultset.write_result_set(result, labels, paths)
    monkeypatch.undo()


@pytest.mark.parametrize("renames", range(6))
def test_an_interrupted_set_is_detected_and_out_of_date(project, two_results, monkeypatch,
                                                        renames):
    labels, result_a, result_b = two_results
    paths = _paths(project)
    resultset.write_result_set(result_a, labels, paths)
    id_a = read_run_id("yaml", paths["yaml"])
    _interrupted_write(monkeypatch, result_b, labels, paths, renames)
    ids = _ids(project)
    id_b = ids[KINDS[renames - 1]] if renames else None
    assert [ids[kind] for kind in KINDS] == [id_b] * renames + [id_a] * (5 - renames)
    if 0 < renames < 5:
        with pytest.raises(MixedResultsError):
            check_result_set(paths, "")
    else:
        check_result_set(paths, "")
    # every file is older than every input: whichever one make checks, it refits
    assert [paths[kind].stat().st_mtime_ns for kind in KINDS] == [0] * 5
    assert not [p for p in project.parent.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_make_refits_an_interrupted_set(tmp_path, template, two_results, monkeypatch):
    docs = Path(__file__).resolve().parents[1] / "docs"
    shutil.copytree(template, tmp_path, dirs_exist_ok=True)
    shutil.copy(docs.parent / "qfit" / "examples" / "Makefile", tmp_path / "Makefile")
    env = dict(os.environ, PYTHONPATH=str(docs.parent) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    env.pop("MAKEFLAGS", None)

    def make(*args):
        return subprocess.run(["make", "--no-print-directory", f"QFIT={sys.executable} -m qfit",
                               *args], cwd=tmp_path, capture_output=True, text=True, env=env,
                              timeout=300)

    assert make().returncode == 0
    assert make("-q").returncode == 0
    labels, _, result_b = two_results
    paths = result_paths(tmp_path / "osc.qfp", str(tmp_path / "results"))
    _interrupted_write(monkeypatch, result_b, labels, paths, 2)
    with pytest.raises(MixedResultsError):
        check_result_set(paths, "")
    assert make("-q").returncode == 1   # out of date
    done = make()
    assert done.returncode == 0 and "-o results osc.qfp" in done.stdout
    check_result_set(paths, "")
    assert make("-q").returncode == 0


# ----------------------------------------------------------------------------- orphans

def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _aged(path: Path, seconds: float) -> Path:
    then = time.time() - seconds
    os.utime(path, (then, then))
    return path


def test_remove_orphans_removes_only_unlocked_qfit_temporaries(tmp_path):
    dead = tmp_path / f".p.yaml.qfit{_dead_pid()}.abcd_123.tmp"
    dead.write_text("killed")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from qfit.atomic import PendingFile; "
         f"p = PendingFile({str(tmp_path / 'p.m')!r}); print(p.tmp, flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    held = Path(holder.stdout.readline().strip())
    ours = PendingFile(tmp_path / "p.plot")
    legacy_old = tmp_path / ".p.yaml.x1y2z3w4.tmp"     # an earlier version's, 2 h old
    foreign_old = tmp_path / ".notes.txt.x1y2z3w4.tmp"  # looks like one, but not our file
    others = [tmp_path / "notes.tmp", tmp_path / ".p.yaml.qfit12.tmp",
              tmp_path / ".p.m.x1y2z3w5.tmp"]           # the last: an earlier version's, new
    for path in (legacy_old, foreign_old, *others):
        path.touch()
    _aged(foreign_old, 7200)
    _aged(legacy_old, 7200)
    try:
        removed = remove_orphans(tmp_path, legacy_targets={"p.yaml", "p.m"}.__contains__)
        assert sorted(removed) == sorted([dead, legacy_old])
    finally:
        holder.kill()
        holder.wait()
    assert not dead.exists() and not legacy_old.exists()
    assert held.exists() and Path(ours.tmp).exists() and foreign_old.exists()
    assert all(p.exists() for p in others)
    assert remove_orphans(tmp_path) == [held]   # its process is gone now
    ours.discard()


def test_a_fit_removes_orphans_in_its_output_folder_and_the_data_cache(cached_project):
    project = cached_project
    assert _fit(project) == 0
    cache = project.parent / "data" / ".qfit-cache"
    entries = sorted(p.name for p in cache.iterdir())
    assert entries and all(name.endswith(".h5") for name in entries)
    pid = _dead_pid()
    orphans = [project.parent / f".osc.yaml.qfit{pid}.abcdefgh.tmp",
               project.parent / f".sim.plot.qfit{pid}.abcdefgh.tmp",
               cache / f".{entries[0]}.qfit{pid}.abcdefgh.tmp"]
    for path in orphans:
        path.write_text("left by a killed run")
    assert _fit(project, "--force") == 0   # --force rewrites the cache
    assert not any(path.exists() for path in orphans)
    assert sorted(p.name for p in cache.iterdir()) == entries


# ----------------------------------------------------------------------------- the kill campaign

#: where the kills land: a uniform moment of the whole run; a few ms after the
#: first cache temporary file appears (a cold cache, -F); within the writing of
#: the result files (from their first temporary file on); just after the last
#: temporary file (the .yaml's) appears, when the renames follow
MOMENTS = ("whole run", "cache write", "file writing", "renaming")


class Campaign:
    """SIGKILL fits of one project at seeded random moments and classify the
    result set each kill leaves: all files of the old fit, all of the new
    one, or a mix, which must be detected: refused by ``qfit plot`` and
    ``-c`` and older than the project file (make refits it).  Consecutive
    kills alternate between two fits (VARIANTS) whose files all differ."""

    def __init__(self, folder: Path, seed: int, capsys):
        self.folder, self.rng, self.capsys = folder, random.Random(seed), capsys
        self.project = folder / "osc.qfp"
        self.paths = _paths(self.project)
        self.cache = folder / "data" / ".qfit-cache"
        self.env = dict(os.environ, OMP_NUM_THREADS="1")
        self.counts = {moment: Counter() for moment in MOMENTS}
        self.orphans: set[str] = set()
        self.refs = {variant: self._calibrate(variant) for variant in VARIANTS}
        assert all(self.refs["A"][kind] != self.refs["B"][kind] for kind in KINDS)

    def _start(self, variant: str, force: bool = False):
        command = [sys.executable, "-m", "qfit", "-q", *(["-F"] if force else []),
                   *VARIANTS[variant], "osc.qfp"]
        return subprocess.Popen(command, cwd=self.folder, env=self.env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    @staticmethod
    def _temp_of(proc, folder: Path, target: str) -> bool:
        """Whether ``folder`` holds a temporary file of ``proc`` for a name
        starting with ``target``."""
        for entry in os.scandir(folder):
            match = TEMP_NAME.match(entry.name)
            if match and int(match["pid"]) == proc.pid and match["target"].startswith(target):
                return True
        return False

    def _calibrate(self, variant: str) -> dict[str, bytes]:
        """Fit to the end; note how long the run and its writing phase take."""
        yaml_before = self.paths["yaml"].stat().st_ino if self.paths["yaml"].exists() else None
        start = time.perf_counter()
        proc = self._start(variant)
        first_temp = replaced = None
        while proc.poll() is None:
            now = time.perf_counter()
            if first_temp is None and self._temp_of(proc, self.folder, "osc."):
                first_temp = now
            if replaced is None and self.paths["yaml"].exists() and \
                    self.paths["yaml"].stat().st_ino != yaml_before:
                replaced = now
            time.sleep(0.0002)
        assert proc.returncode == 0
        self.duration = time.perf_counter() - start
        self.write_phase = max((replaced or 0) - (first_temp or 0), 0.002)
        return {kind: path.read_bytes() for kind, path in self.paths.items()}

    def _wait_for_temp(self, proc, folder: Path, target: str) -> None:
        while proc.poll() is None and not self._temp_of(proc, folder, target):
            time.sleep(0.0001)

    def kill_once(self, i: int) -> None:
        old, new = ("A", "B") if i % 2 == 0 else ("B", "A")
        for kind, path in self.paths.items():
            path.write_bytes(self.refs[old][kind])
        moment = MOMENTS[i % len(MOMENTS)]
        start = time.perf_counter()
        proc = self._start(new, force=moment == "cache write")
        if moment == "whole run":
            delay = start + self.rng.uniform(0.0, 1.1 * self.duration) - time.perf_counter()
        elif moment == "cache write":
            self._wait_for_temp(proc, self.cache, "")
            delay = self.rng.uniform(0.0, 0.003)
        elif moment == "file writing":
            self._wait_for_temp(proc, self.folder, "osc.")
            delay = self.rng.uniform(0.0, 1.2 * self.write_phase)
        else:
            self._wait_for_temp(proc, self.folder, "osc.yaml")
            delay = self.rng.uniform(0.0, 0.001)
        time.sleep(max(delay, 0.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        self.orphans |= {f"{folder.name}/{entry.name}" for folder in (self.folder, self.cache)
                         for entry in os.scandir(folder) if TEMP_NAME.match(entry.name)}
        self.counts[moment][self._classify(old, new)] += 1

    def _classify(self, old: str, new: str) -> str:
        origin = {}
        for kind, path in self.paths.items():
            data = path.read_bytes()
            origin[kind] = next((v for v in (old, new) if self.refs[v][kind] == data), None)
        if None in origin.values():
            return "damaged"
        if len(set(origin.values())) > 1:
            return "mixed, detected" if self._detected() else "mixed, UNDETECTED"
        try:
            check_result_set(self.paths, "")
        except MixedResultsError:
            return "false alarm"
        return "old" if origin["yaml"] == old else "new"

    def _detected(self) -> bool:
        self.capsys.readouterr()
        refused = [main(command) == 2 and MIXED in self.capsys.readouterr().err
                   for command in (["plot", str(self.project)],
                                   ["-q", "-c", str(self.project)])]
        project_time = self.project.stat().st_mtime_ns
        stale = all(path.stat().st_mtime_ns < project_time for path in self.paths.values())
        return all(refused) and stale

    def finish(self) -> list[str]:
        """One fit to the end with the cache rebuilt; the temporary files left."""
        proc = self._start("A", force=True)
        proc.wait()
        assert proc.returncode == 0
        check_result_set(self.paths, "")
        return [entry.name for folder in (self.folder, self.cache)
                for entry in os.scandir(folder) if entry.name.endswith(".tmp")]

    def report(self) -> str:
        total = sum(self.counts.values(), Counter())
        lines = [f"{sum(total.values())} kills: {dict(total)}; {len(self.orphans)} orphaned "
                 f"temporary files seen after kills"]
        lines += [f"  {moment}: {dict(count)}" for moment, count in self.counts.items()]
        return "\n".join(lines)


def _campaign(project, capsys, kills: int, seed: int) -> Counter:
    campaign = Campaign(project.parent, seed, capsys)
    for i in range(kills):
        campaign.kill_once(i)
    left = campaign.finish()
    report = campaign.report()
    print(report)   # shown with -s (or -rP)
    total = sum(campaign.counts.values(), Counter())
    assert set(total) <= {"old", "new", "mixed, detected"}, report
    assert sum(total.values()) == kills, report
    assert left == [], report
    return total


def test_killed_fits_leave_no_undetected_mix(cached_project, capsys):
    _campaign(cached_project, capsys, kills=5, seed=14)


@pytest.mark.slow
def test_fifty_killed_fits_leave_no_undetected_mix(cached_project, capsys):
    _campaign(cached_project, capsys, kills=50, seed=6)
