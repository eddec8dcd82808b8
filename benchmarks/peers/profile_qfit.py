"""Where qfit's time goes on a peer problem (default: large), by pyinstrument.

    pip install pyinstrument      # a tool for you, not a dependency of qfit
    python benchmarks/peers/profile_qfit.py [small|large|twomass|powertrain] [--html out.html]

Runs the CLI in-process (``qfit -q -o TMP project.qfp``, the data cache
warmed first), samples the stack every 0.5 ms and attributes every sample to
one category by the innermost qfit frame on its stack (so numpy time counts
for the qfit function that called numpy):

integration        qfit.integrate stepping (solve loop, RKF stages, controls,
                   sensitivity directions) and the model's rhs
dense output       Solution.outputs/states (locate, prepare, evaluate the
                   (4.57) interpolant and its sensitivities) and building it
residual assembly  qfit.fit.shooting around the integrator (residual times,
                   sorting, Jacobian rows, splitting per interval)
condensing         qfit.fit.condensing
subproblem         qfit.fit.gauss_newton (bounded LSQ, line search, merit)
statistics         qfit.fit.stats
results            driver's trajectory/norms, writers (qfit.io)
start-up           imports, parsing, binding, data loading, problem layout

Prints the categories with percentages, the top functions by own time,
per-call counts of the integrator (evaluate / linearize), and a table of the
integrator calls by kind (the start's one trajectory over the horizon, the
m shooting intervals with or without sensitivity directions): calls, time,
steps per trajectory, and the time per batched step (all trajectories of a
call advance together, so a call costs about its longest trajectory's steps
times the cost of one batched step), and the dense-output evaluations.
"""

from __future__ import annotations

import os

# as run.py: one BLAS thread (before numpy is imported)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

DENSE = {"_build_dense", "_locate", "_prepare", "_eval", "states", "outputs", "_outputs_chunk"}


def classify(stack):
    """Category of one sample from its stack (outermost first)."""
    frames = []
    for ident in stack:
        parts = ident.split("\x00")
        func, path = parts[0], parts[1] if len(parts) > 1 else ""
        frames.append((func, path.replace("\\", "/")))
    if any("_find_and_load" in f or f == "<module>" and "qfit" in p for f, p in frames[1:3]):
        pass
    for func, path in reversed(frames):
        if "/models/" in path and path.endswith(".py") and "benchmarks" in path:
            return "integration (model rhs/output)"
        if "/qfit/" not in path:
            if "importlib" in path or func == "_find_and_load":
                return "start-up"
            continue
        sub = path.split("/qfit/", 1)[1]
        if sub.startswith("integrate/"):
            if sub == "integrate/dense.py" and func in DENSE:
                return "dense output"
            return "integration"
        if sub.startswith("models/"):
            return "integration (model rhs/output)"
        if sub in ("fit/start.py", "fit/simulation.py"):
            return "integration"
        if sub == "fit/shooting.py":
            return "residual assembly"
        if sub == "fit/condensing.py":
            return "condensing"
        if sub in ("fit/gauss_newton.py", "fit/descent.py", "fit/linesearch.py",
                   "fit/termination.py"):
            return "subproblem / line search"
        if sub == "fit/stats.py":
            return "statistics"
        if sub == "fit/driver.py" and func in ("_trajectory", "_output_norms"):
            return "results (trajectory, norms, writers)"
        if sub.startswith("io/") or sub == "commands/fit.py" and func.startswith("write"):
            return "results (trajectory, norms, writers)"
        if sub.startswith(("project/", "data/", "bind.py", "grammar")) or sub == "fit/problem.py":
            return "start-up"
    return "start-up"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("problem", nargs="?", default="large")
    ap.add_argument("--html")
    args = ap.parse_args(argv)
    from pyinstrument import Profiler

    sys.path.insert(0, str(HERE))

    os.environ["QFIT_CACHE_DIR"] = str(HERE / "data" / ".qfit-cache")
    import run as bench

    project = bench.PROBLEMS[args.problem]["project"]
    if bench.PROBLEMS[args.problem]["data"]:
        bench.PROBLEMS[args.problem]["data"]()
    out = tempfile.mkdtemp(prefix="qfit-profile-")
    bench.run(bench.qfit_command() + ["check", str(project)])

    # count integrator calls
    import qfit.fit.shooting as shooting

    counts = collections.Counter()
    for name in ("evaluate", "linearize"):
        original = getattr(shooting.Shooting, name)

        def wrapped(self, *a, _o=original, _n=name, **k):
            counts[_n] += 1
            t0 = time.perf_counter()
            r = _o(self, *a, **k)
            counts[_n + "_s"] += time.perf_counter() - t0
            return r
        setattr(shooting.Shooting, name, wrapped)

    calls = record_integrator_calls()

    from qfit.cli import main as qfit_main

    profiler = Profiler(interval=0.0005)
    start = time.perf_counter()
    profiler.start()
    status = qfit_main(["-q", "-o", out, str(project)])
    profiler.stop()
    wall = time.perf_counter() - start
    session = profiler.last_session
    cats = collections.Counter()
    own = collections.Counter()
    for stack, t in session.frame_records:
        cats[classify(stack)] += t
        leaf = None
        for ident in reversed(stack):
            parts = ident.split("\x00")
            if len(parts) > 1 and "/qfit/" in parts[1]:
                leaf = f"{parts[1].split('/qfit/', 1)[1]}:{parts[0]}"
                break
        own[leaf or "(outside qfit)"] += t
    total = sum(cats.values())
    print(f"qfit {project.name}: exit {status}, wall {wall:.2f} s in-process (profiled), "
          f"sampled {total:.2f} s")
    print(f"evaluate: {counts['evaluate']} calls, {counts['evaluate_s']:.2f} s; "
          f"linearize: {counts['linearize']} calls, {counts['linearize_s']:.2f} s")
    print("\n| category | s | % |\n|---|---|---|")
    for cat, t in cats.most_common():
        print(f"| {cat} | {t:.2f} | {100 * t / total:.1f} |")
    print("\n| innermost qfit function (own + numpy below it) | s | % |\n|---|---|---|")
    for name, t in own.most_common(15):
        print(f"| {name} | {t:.2f} | {100 * t / total:.1f} |")
    print_integrator_calls(calls)
    if args.html:
        Path(args.html).write_text(profiler.output_html())


def record_integrator_calls():
    """Wrap qfit.integrate.integrate, Solution.outputs and the start's
    initial_nodes to record what each call did and how long it took."""
    import numpy as np

    import qfit.fit.start as start
    import qfit.integrate as integ
    from qfit.integrate.dense import Solution

    calls = collections.defaultdict(list)
    original = integ.integrate

    def integrate(model, t0, *a, sensitivities=False, **k):
        t_start = time.perf_counter()
        sol = original(model, t0, *a, sensitivities=sensitivities, **k)
        wall = time.perf_counter() - t_start
        n = len(t0)
        kind = ("horizon, 1 trajectory" if n == 1 else f"{n} intervals") + \
            (f", {sol.Gx_end.shape[1] + sol.Gp_end.shape[1]} directions" if sensitivities else "")
        steps = sol.steps_per_trajectory
        calls[kind].append((wall, float(steps.mean()), int(steps.max()), sol.n_attempts / n))
        return sol
    integ.integrate = integrate

    outputs = Solution.outputs

    def timed_outputs(self, t, traj, sensitivities=False, time_derivative=False, **k):
        t_start = time.perf_counter()
        r = outputs(self, t, traj, sensitivities=sensitivities, time_derivative=time_derivative, **k)
        kind = "dense output" + (" + sensitivities" if sensitivities else "") + \
            (" + d/dt" if time_derivative else "")
        calls[kind].append((time.perf_counter() - t_start, np.size(t)))
        return r
    Solution.outputs = timed_outputs

    initial = start.initial_nodes

    def initial_nodes(*a, **k):
        t_start = time.perf_counter()
        r = initial(*a, **k)
        calls["start nodes (initial_nodes)"].append((time.perf_counter() - t_start,))
        return r
    start.initial_nodes = initial_nodes
    return calls


def print_integrator_calls(calls):
    import numpy as np

    print("\n| integrator call | calls | s | ms/call | steps/trajectory (max) | attempts/trajectory "
          "| µs per batched step |\n|---|---|---|---|---|---|---|")
    for kind, rows in calls.items():
        if kind.startswith(("dense", "start")):
            continue
        walls, mean_steps, max_steps, attempts = (np.array(c, float) for c in zip(*rows))
        print(f"| {kind} | {len(rows)} | {walls.sum():.2f} | {1e3 * walls.mean():.1f} | "
              f"{mean_steps.mean():.0f} ({max_steps.max():.0f}) | {attempts.mean():.0f} | "
              f"{1e6 * walls.sum() / max_steps.sum():.0f} |")
    for kind, rows in calls.items():
        if kind.startswith("dense"):
            walls, points = (np.array(c, float) for c in zip(*rows))
            print(f"| {kind} | {len(rows)} | {walls.sum():.2f} | {1e3 * walls.mean():.1f} | "
                  f"{points.mean():.0f} points per call | | |")
        elif kind.startswith("start"):
            print(f"| {kind} | {len(rows)} | {rows[0][0]:.2f} | {1e3 * rows[0][0]:.0f} | | | |")


if __name__ == "__main__":
    main()
