"""Running one tool from one start as a whole process, and reading its result.

qfit runs as a user runs it, ``qfit START.qfp -o TMP -q [extra args]``; its
exit code, stderr and result ``.yaml`` are kept.  scipy runs scipy_peer.py
(benchmarks/peers/peer_scipy.py with this benchmark's models) on a spec built
by benchmarks/peers/spec.py from the same start project.  Both are timed with
time.perf_counter around subprocess.run; a run over the timeout is killed and
recorded as a timeout.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from families import HERE, PEERS, qfit_command

sys.path.insert(0, str(PEERS))

#: the fit's integrator tolerance for both tools (qfit's default -t)
TOL = 1e-8
TAIL = 3000


def env(cache_dir: Path) -> dict:
    e = dict(os.environ)
    # as in benchmarks/peers/run.py: qfit runs from bytecode, as installed
    e.pop("PYTHONDONTWRITEBYTECODE", None)
    e["QFIT_CACHE_DIR"] = str(cache_dir)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        e[var] = "1"
    return e


def timed(cmd, timeout, environment):
    """(CompletedProcess or None on timeout, wall seconds)."""
    start = time.perf_counter()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, env=environment,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - start
    return done, time.perf_counter() - start


def read_qfit_yaml(path: Path) -> dict:
    import yaml

    data = yaml.safe_load(path.read_text())
    at_bound = [label for label, entry in _entries(data) if entry.get("at_bound")]
    scalars = {k: v for k, v in data.items()
               if isinstance(v, (int, float, str, bool)) or v is None}
    return dict(values={label: entry["value"] for label, entry in _entries(data)},
                iterations=data.get("iterations"),
                objective=data.get("objective"), status=data.get("status"),
                converged=bool(data.get("converged")), warnings=data.get("warnings"),
                at_bound=at_bound, summary=scalars)


def _entries(data):
    """(label, entry) of every free unknown in a qfit result."""
    for group, fmt in (("params", "{}"), ("states", "{}"), ("delays", "delay({})"),
                       ("offsets", "offset({})")):
        for name, entry in (data.get(group) or {}).items():
            if not entry.get("fixed", True):
                yield fmt.format(name), entry


def run_qfit(start: Path, extra_args: list[str], timeout: float, environment) -> dict:
    with tempfile.TemporaryDirectory(prefix="qfit-robust-") as out:
        cmd = qfit_command() + [str(start), "-o", out, "-q", *extra_args]
        done, wall = timed(cmd, timeout, environment)
        if done is None:
            return dict(timeout=True, wall=wall, timeout_limit=timeout)
        record = dict(timeout=False, wall=wall, exit=done.returncode,
                      stderr=done.stderr[-TAIL:], stdout=done.stdout[-TAIL:])
        result = Path(out) / f"{start.stem}.yaml"
        if result.exists():
            record.update(read_qfit_yaml(result))
        return record


def scipy_spec(start: Path, family) -> dict:
    from spec import build_spec
    from qfit.project import load_project

    spec = build_spec(start, family.model_key, TOL)
    project = load_project(start, check_files=False)
    spec["model_source"] = project.model
    spec["model_base"] = str(project.base_dir)
    return spec


def run_scipy(spec: dict, timeout: float, environment) -> dict:
    with tempfile.TemporaryDirectory(prefix="scipy-robust-") as out:
        spec_path = Path(out) / "spec.json"
        spec_path.write_text(json.dumps(spec))
        result = Path(out) / "result.json"
        cmd = [sys.executable, str(HERE / "scipy_peer.py"), str(spec_path), str(result)]
        done, wall = timed(cmd, timeout, environment)
        if done is None:
            return dict(timeout=True, wall=wall, timeout_limit=timeout)
        record = dict(timeout=False, wall=wall, exit=done.returncode, stderr=done.stderr[-TAIL:])
        if done.returncode == 0 and result.exists():
            data = json.loads(result.read_text())
            record.update(values=data["values"], iterations=data["iterations"],
                          nfev=data.get("nfev"), objective=data["objective"],
                          status=data.get("status"), converged=bool(data.get("success")),
                          message=data.get("message"), warnings=None)
        return record


def reference_objective(spec_path: Path, values: dict, environment, timeout=1800.0):
    """The reference evaluator's 1/2|r|^2 at ``values`` (None: the
    integration failed or took longer than ``timeout``)."""
    with tempfile.TemporaryDirectory(prefix="ref-robust-") as out:
        path = Path(out) / "values.json"
        path.write_text(json.dumps(values))
        cmd = [sys.executable, str(HERE / "reference.py"), str(spec_path), str(path)]
        done, _ = timed(cmd, timeout, environment)
    if done is None:
        return None
    if done.returncode != 0:
        raise SystemExit(f"reference evaluation failed:\n{done.stderr[-TAIL:]}")
    return json.loads(done.stdout)["objective"]
