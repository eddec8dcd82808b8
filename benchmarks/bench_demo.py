"""Benchmark: the demo fit ``qfit -R projects/small_powertrain.qfp`` end to end.

Runs the CLI as a subprocess (results into a temporary folder, so the
project folder is left alone) and timestamps every line it prints: the
iteration table's rows arrive one per Gauss-Newton iteration, so the gaps
between them are the time per iteration (integration with sensitivities,
residuals, condensing, line search).  Reports

* total wall time of the command (start-up, data loading through the cache,
  initial forward simulation, iterations, statistics, result files),
* time to the first table row (start-up + initial nodes + first
  linearisation),
* time per iteration (mean, min, max of the gaps between rows),
* the fit's final status line.

The target is at most 60 s in total on the 2-core development machine.
``--profile FILE`` additionally runs the same fit in-process under cProfile
and prints the 25 most expensive functions (cumulative) to show where the
time goes.

Run: python benchmarks/bench_demo.py [project] [--repeats N] [--profile FILE]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PROJECT = ROOT / "projects" / "small_powertrain.qfp"


def run_once(project: Path, extra=()) -> dict:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "qfit", "-R", "-o", out, *extra, str(project)]
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                cwd=ROOT, bufsize=1)
        rows, lines = [], []
        for line in proc.stdout:
            now = time.perf_counter() - start
            lines.append(line.rstrip("\n"))
            words = line.split()
            if len(words) == 6 and words[0].isdigit():
                rows.append((int(words[0]), now))
        status = proc.wait()
        total = time.perf_counter() - start
    gaps = [b[1] - a[1] for a, b in zip(rows, rows[1:])]
    message = next((ln for ln in lines if ln.startswith(("converged", "not converged"))), "?")
    return {"status": status, "total": total, "iterations": rows[-1][0] if rows else 0,
            "first_row": rows[0][1] if rows else float("nan"), "gaps": gaps,
            "message": message, "output": lines}


def profile(project: Path, path: str) -> None:
    import cProfile
    import pstats

    from qfit import cli

    with tempfile.TemporaryDirectory() as out:
        profiler = cProfile.Profile()
        profiler.enable()
        cli.main(["-q", "-o", out, str(project)])
        profiler.disable()
    profiler.dump_stats(path)
    pstats.Stats(path).sort_stats("cumulative").print_stats(25)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("project", nargs="?", default=str(DEFAULT_PROJECT))
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--profile", metavar="FILE", help="also profile one fit in-process")
    parser.add_argument("--show", action="store_true", help="print the fit's output")
    args = parser.parse_args(argv)
    project = Path(args.project).resolve()
    results = []
    for _ in range(args.repeats):
        r = run_once(project)
        results.append(r)
        if args.show:
            print("\n".join(r["output"]))
        gaps = r["gaps"]
        per = (f"{statistics.mean(gaps):.2f} s (min {min(gaps):.2f}, max {max(gaps):.2f})"
               if gaps else "n/a")
        print(f"{project.name}: exit {r['status']}, {r['iterations']} iterations, "
              f"total {r['total']:.1f} s, first row after {r['first_row']:.1f} s, "
              f"per iteration {per}\n  {r['message']}")
    if args.repeats > 1:
        print(f"best total {min(r['total'] for r in results):.1f} s of {args.repeats}")
    if args.profile:
        profile(project, args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
