"""Benchmark: the cost of a joint fit of E drives against a fit of one of them.

Makes ``--drives`` synthetic drives of the demo car (measurements/make_drive.py,
each a variant of its coast-down drive: ``--seconds`` long, its own start
speed (40 to 48 km/h), noise seed and sensor lags, in 2nd gear), one project per
drive (as projects/coast.qfp, initial states as read off its data), and
joint projects of the first 1, 2, 4, 8 drives with the car's parameters
shared.  It times, in one run and in this process (the data cache warm):

* the fit of drive 1 alone (``qfit drive1.qfp``),
* the joint fits of 1, 2, 4 and 8 drives,

and prints wall time, iterations and the ratio to the single fit, beside
the ratio E (what E separate fits would cost).  Target (issue 16): 8 drives
jointly <= 3x the single fit.

Run: OMP_NUM_THREADS=1 python benchmarks/bench_joint.py [--drives 1,2,4,8] [--seconds 20]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MEASUREMENTS = ROOT / "measurements"


def make_drive_module():
    spec = importlib.util.spec_from_file_location("make_drive", MEASUREMENTS / "make_drive.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def drive_variant(md, index: int, seconds: float):
    """Drive ``index``: the coast-down of the demo, shifted in speed and lags.  (Its
    3rd-gear variants from 50 km/h are harder: one of them does not converge
    alone from the demo's coarse parameter guesses, and a joint fit is as
    hard as its hardest drive.)"""
    base = md.COAST
    scale = seconds / base.duration
    phases = tuple((start * scale, length * scale, level, overrun * scale)
                   for start, length, level, overrun in base.phases)
    return base._replace(
        name=f"drive{index + 1}", folder=f"drive{index + 1}", duration=seconds,
        v0=11.0 + 0.3 * index, phases=phases,
        delays={**base.delays, "z_v_wh": -0.030 - 0.002 * index,
                "z_v_car": -0.002 - 0.0005 * index},
        seed=base.seed + 100 * (index + 1))


def drive_project(root: Path, drive) -> Path:
    """The fit project of one drive: projects/coast.qfp with its data, its
    horizon, its gear, and initial states as read off its data (the speeds
    to 4 digits, the torsions 0), within +-15 %."""
    template = (ROOT / "projects" / "coast.qfp").read_text()
    from qfit import api

    truth = api.load_project(root / drive.folder / "drive_truth.qfp", check_files=False)
    text = template.replace("../measurements/coast/", f"{drive.folder}/")
    text = text.replace("   0  20.0   20", f"   0  {drive.duration!r}   {int(drive.duration)}")
    text = text.replace("2.3      2.3      2.3      inf     2.3",
                        f"{drive.gear}      {drive.gear}      {drive.gear}      inf     1")
    lines = text.splitlines()
    for state in truth.states:
        at = next(i for i, line in enumerate(lines) if f" {state.name} " in line
                  and line.split()[0].isdigit() and len(line.split()) == 9)
        parts = lines[at].split()
        value = float(f"{state.init:.4g}") if abs(state.init) > 0.1 else 0.0
        spread = max(abs(state.init) * 0.15, 0.15)
        parts[3:6] = [f"{state.init - spread:.6g}", f"{value:.6g}", f"{state.init + spread:.6g}"]
        parts[7] = f"{max(abs(state.init), 0.1):.3g}"
        lines[at] = "    " + " ".join(parts)
    path = root / f"{drive.name}.qfp"
    path.write_text("\n".join(lines) + "\n")
    return path


def joint_project(root: Path, drives) -> Path:
    shared = (ROOT / "projects" / "two_drives.qfp").read_text()
    params = shared[shared.index("params:"):]
    rows = "\n".join(f"   {i} {d.name} {d.name}.qfp" for i, d in enumerate(drives))
    path = root / f"joint{len(drives)}.qfp"
    path.write_text(f"model = SmallPowertrain\nexperiments: {len(drives)}\n{rows}\n{params}")
    return path


def timed_fit(path: Path):
    from qfit import api

    problem = api.load_problem(path)
    started = time.perf_counter()
    result = api.fit(problem, api.FitOptions(plot_samples=2))
    return time.perf_counter() - started, result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--drives", default="1,2,4,8", help="joint sizes (default 1,2,4,8)")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each drive")
    args = parser.parse_args(argv)
    sizes = [int(n) for n in args.drives.split(",")]
    md = make_drive_module()
    with tempfile.TemporaryDirectory(prefix="qfit-bench-joint-") as folder:
        root = Path(folder)
        drives = [drive_variant(md, i, args.seconds) for i in range(max(sizes))]
        paths = []
        for drive in drives:
            md.generate(root / drive.folder, drive=drive)
            paths.append(drive_project(root, drive))
        timed_fit(paths[0])   # warms the data cache and the imports
        single, single_result = timed_fit(paths[0])
        print(f"{len(drives)} drives of {args.seconds:g} s, one fit of drive 1 alone: "
              f"{single:.2f} s, {single_result.iterations} iterations, "
              f"{single_result.status}")
        print("| drives | wall s | iterations | status | wall / single | separate fits |")
        print("|---|---|---|---|---|---|")
        for n in sizes:
            seconds, result = timed_fit(joint_project(root, drives[:n]))
            print(f"| {n} | {seconds:.2f} | {result.iterations} | {result.status} | "
                  f"{seconds / single:.2f} | {n} |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
