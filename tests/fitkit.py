"""Helpers for fitting and integration tests: write projects, make synthetic
data, fit, load test models, analytic reference values."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


HERE = Path(__file__).parent

#: the dead-zone oscillator project every fitting and result-file test starts from
OSCILLATOR = """\
model = DeadZoneOscillator
timing: 1
  0 {T} {n}
objective: 1
  0 LSQ - 0 1 1 {nstop}
states: 2
  0 x m -5 {x0} 5 inf 1 {fix_x}
  1 v m/s -5 0 5 inf 1 y
params: 3
  0 k 1/s^2 0.1 {k} 100 inf 1 n
  1 c 1/s 0 {c} {c_max} inf 0.1 n
  2 d m 0 {d} 1 inf 0.1 {fix_d}
outputs: 2
  0 position m {data}/x.txt n {dt} {sigma} 0 y
  1 spring_force N {data}/f.txt n {dt} {force_sigma} {force_curvature} n
geometry: 1
  0 -0.1 {delay} 0.1 {fix_delay} -1 {offset} 1 {fix_offset}
"""

TRUTH = dict(T=10, n=10, nstop=0, x0=1, fix_x="n", k=4, c=0.3, c_max=10, d=0.1, fix_d="n",
             dt=0.01, sigma=0.01, delay=0.02, fix_delay="n", offset=0.05, fix_offset="n",
             data="data", force_sigma=1, force_curvature=0)


#: the decay model driven by a control (tests/models/decay.py:DrivenDecay)
DRIVEN_DECAY = """\
model = models/decay.py:DrivenDecay
timing: 1
  0 {T} {T}
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c mol 0 {c0} 5 inf 1 y
params: 2
  0 k 1/s 0.01 {k} 10 inf 1 {fix}
  1 b - 0 {b} 10 inf 1 {fix}
controls: 1
  0 u {u_unit} {u_file} n {u_dt}
outputs: 1
  0 z_c mol z.txt n 0.02 {sigma} 0 y
{geometry}"""

DRIVEN_DEFAULTS = dict(T=4, c0=0, k=1.0, b=1.0, fix="n", u_unit="-", u_file="u.txt",
                       u_dt=0.01, sigma=0.001, geometry="")


#: the built-in Decay model on 10 s, 5 intervals, data c.txt at 10 Hz; ``key``
#: lines (with their newline) go before the timing block
DECAY = """\
model = Decay
{key}timing: 1
  0 10 5
objective: 1
  0 LSQ - 0 1 1 {nstop}
states: 1
  0 c mol 0 1 2 inf 1 n
params: 1
  0 k 1/s 0 0.5 10 inf 1 n
outputs: 1
  0 z_c mol c.txt n 0.1 0.01 0 y
"""


def decay_text(key: str = "", nstop: int = 0) -> str:
    """:data:`DECAY` with ``key`` lines and ``nstop``."""
    return DECAY.format(key=key, nstop=nstop)


def driven_decay_text(**changes) -> str:
    """The driven decay project (:data:`DRIVEN_DECAY`) with ``changes``."""
    values = dict(DRIVEN_DEFAULTS)
    values.update(changes)
    return DRIVEN_DECAY.format(**values)


def oscillator_text(**changes) -> str:
    values = dict(TRUTH)
    values.update(changes)
    return OSCILLATOR.format(**values)


def run_qfit(*args, cwd=None, check=False):
    out = subprocess.run([sys.executable, "-m", "qfit", *map(str, args)], cwd=cwd,
                         capture_output=True, text=True)
    if check and out.returncode != 0:
        raise AssertionError(f"qfit {args} failed ({out.returncode}):\n{out.stdout}\n{out.stderr}")
    return out


def make_data(folder: Path, text: str, noise=0.0, seed=0, name="truth.qfp"):
    """Write the truth project and its synthetic measurements into folder."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(text)
    from qfit.cli import main

    status = main(["simulate", str(folder / name), "--write-measurements",
                   str(data_folder(folder / name)), "--noise", str(noise), "--seed", str(seed),
                   "-q", "-t", "1e-11"])
    assert status == 0
    return folder / name


def data_folder(project_path: Path) -> Path:
    """The one folder the project's output files lie in (what
    ``--write-measurements`` takes to write them where the project reads)."""
    from qfit.project import load_project

    project = load_project(project_path, check_files=False)
    parents = {Path(row.data_file).parent for row in project.outputs}
    assert len(parents) == 1, parents
    return project_path.parent / parents.pop()


def fit_project(path: Path, kkt_tol=1e-6, rtol=1e-8, max_iter=100, restart=None, start="data"):
    from qfit import api

    options = api.FitOptions(kkt_tol=kkt_tol, rtol=rtol, max_iter=max_iter, plot_samples=10,
                             start=start)
    return api.fit(api.load_problem(path), options, restart=restart)


def copy_models(folder: Path):
    shutil.copytree(HERE / "models", folder / "models", dirs_exist_ok=True)


def model_class(file: str, name: str):
    """A model class of tests/models/FILE.py; the module is loaded once and
    registered in sys.modules (where inspect looks for its source file)."""
    import importlib.util

    key = f"_test_models_{file}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, HERE / "models" / f"{file}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return getattr(sys.modules[key], name)


def dead_zone_event_times(k: float, c: float, d: float, v0: float) -> list[float]:
    """The first three switch times of DeadZoneOscillator from x = 0, v = v0:
    leaving the dead zone (friction only), returning after half a damped
    period, leaving it on the other side (analytic)."""
    import numpy as np

    te1 = -np.log(1 - c * d / v0) / c
    wd = np.sqrt(k - c * c / 4)
    te2 = te1 + np.pi / wd
    v2 = -(v0 - c * d) * np.exp(-c * np.pi / (2 * wd))
    te3 = te2 - np.log(1 + 2 * d * c / v2) / c
    return [te1, te2, te3]
