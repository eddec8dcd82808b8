"""The problem families of the robustness benchmark (issue 12, item 7).

Each family is a .qfp project that both tools fit, a truth project (the true
values; for the synthetic families also the project ``qfit simulate`` makes
the data from) and, where needed, how its data are made.  Unknowns whose
truth is not positive (the dead-zone oscillator's initial velocity, delays,
offsets) start uniformly in ``uniform[label]``; every other free unknown
starts log-uniformly in [1/3, 3] x its truth (starts.py).
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PEERS = ROOT / "benchmarks" / "peers"
DATA = HERE / "data"


@dataclass(frozen=True)
class Family:
    name: str
    what: str
    project: Path
    truth: Path
    model_key: str                      # the scipy peer's model key
    make_data: Callable[[], None] | None = None
    data_ready: Callable[[], bool] = lambda: True
    uniform: dict[str, tuple[float, float]] = field(default_factory=dict)


def qfit_command() -> list[str]:
    """The console script next to this interpreter, else python -m qfit."""
    script = Path(sys.executable).parent / "qfit"
    return [str(script)] if script.exists() else [sys.executable, "-m", "qfit"]


def simulate_data(name: str, noise: float, seed: int, env: dict):
    """Synthetic measurements of family ``name`` from its truth project: the
    files named in its outputs block (data/NAME/...), Gaussian noise of
    ``noise`` x each signal's peak-to-peak range, integrated at 1e-11."""
    out = DATA / name
    out.mkdir(parents=True, exist_ok=True)
    cmd = qfit_command() + ["simulate", str(HERE / f"{name}_truth.qfp"), "-o", str(out),
                            "--write-measurements", str(out), "--noise", str(noise),
                            "--seed", str(seed), "-q", "-t", "1e-11"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"making the data of {name} failed:\n{done.stdout}{done.stderr}")


def outputs_exist(project: Path) -> Callable[[], bool]:
    """Whether every data file named in ``project`` exists (so the data are
    made once and stay fixed: a change of qfit's simulate must not silently
    invalidate the cached runs of the other tool)."""
    def check() -> bool:
        from qfit.project import load_project

        p = load_project(project, check_files=False)
        return all(p.resolve(row.file).exists() for row in (*p.outputs, *p.controls))
    return check


def twomass_data():
    """The two-mass oscillator's data belong to the peer benchmark (its run.py
    makes them into benchmarks/peers/data/)."""
    import importlib.util

    # loaded by path: this folder has a run.py of its own
    loader = importlib.util.spec_from_file_location("peers_run", PEERS / "run.py")
    peers_run = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(peers_run)
    if "twomass" not in peers_run.PROBLEMS:
        raise SystemExit("benchmarks/peers/run.py has no 'twomass' problem (yet)")
    peers_run.PROBLEMS["twomass"]["data"]()


def _synthetic(name, what, model_key, noise, seed, uniform=None) -> Family:
    project = HERE / f"{name}.qfp"
    return Family(name=name, what=what, project=project, truth=HERE / f"{name}_truth.qfp",
                  model_key=model_key, uniform=uniform or {},
                  make_data=lambda env: simulate_data(name, noise, seed, env),
                  data_ready=outputs_exist(project))


FAMILIES: dict[str, Family] = {f.name: f for f in (
    _synthetic("gasoil", "kinetics, sparse data: COPS gasoil, 2 states, k1..k3; 2 x 21 samples, "
               "1 % noise", "gasoil", 0.01, 11),
    _synthetic("lotka", "Lotka-Volterra, free initial states; 2 x 101 samples, 2 % noise",
               "lotka", 0.02, 12),
    _synthetic("pinene", "mildly stiff chemistry: COPS alpha-pinene, 5 states, p1..p5; "
               "5 x 21 samples, 1 % noise", "pinene", 0.01, 13),
    Family(name="twomass", what="dense driven two-mass oscillator (issue 12 item 1; "
           "benchmarks/peers/twomass.qfp)", project=PEERS / "twomass.qfp",
           truth=PEERS / "twomass_truth.qfp", model_key="twomass",
           make_data=lambda env: twomass_data(), data_ready=outputs_exist(PEERS / "twomass.qfp"),
           uniform={"delay(z_v2)": (-0.05, 0.05)}),
    _synthetic("deadzone", "oscillator with a play (DeadZoneOscillator, 2 switches); "
               "1501 samples, 1 % noise", "deadzone", 0.01, 15,
               uniform={"v": (-0.5, 0.5)}),
    Family(name="powertrain", what="SmallPowertrain on the demo drive "
           "(projects/small_powertrain.qfp, 21 unknowns, 77 switches)",
           project=ROOT / "projects" / "small_powertrain.qfp",
           truth=ROOT / "measurements" / "drive_truth.qfp", model_key="powertrain",
           uniform={"delay(z_v_car)": (-0.1, 0.1), "delay(z_v_wh)": (-0.1, 0.1)}),
)}
