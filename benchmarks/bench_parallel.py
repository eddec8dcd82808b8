"""Benchmark: many independent fits through qfit.parallel, serially, with 2
local worker processes and on a Dask LocalCluster of 2 worker processes.

Two workloads, each a list of fits of one shipped project
(:class:`qfit.parallel.ProblemShipment`) from other start values
(``api.StartPoint(values=...)``):

* small: the dead-zone oscillator of tests/fitkit.py (synthetic data, 1 %
  noise), 64 starts from a Latin hypercube (scipy.stats.qmc) over k (log),
  c and d;
* demo: projects/small_powertrain.qfp, 16 starts with every free
  parameter's initial value times a log-uniform factor in [1/1.3, 1.3]
  (clipped into its bounds), at most ``--demo-iter`` iterations each.

For every executor it prints the wall time of the map, the sum of the
tasks' own times (measured inside the task, the first build of the problem
on each worker included), the speed-up over the serial run, and the
overhead per task, (wall x workers - sum of task times) / tasks: shipping,
pickling, scheduling and idle workers at the end.  The workers are started
and have imported qfit before the clock starts (their start-up is printed
apart).  Targets: >= 1.7x with 2 workers on the demo tasks, overhead
<= 50 ms per task.

Run: OMP_NUM_THREADS=1 python benchmarks/bench_parallel.py [--small N] [--demo N]
     [--demo-iter N] [--empty N] [--skip-dask]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "projects" / "small_powertrain.qfp"


def timed_fit(payload):
    """(objective, converged, seconds) of one fit from ``values``."""
    from qfit import api

    shipment, values, max_iter = payload
    started = time.perf_counter()
    problem = shipment.problem()
    result = api.fit(problem, api.FitOptions(max_iter=max_iter),
                     start=api.StartPoint(values=values))
    return result.objective, result.converged, time.perf_counter() - started


def nothing(payload):
    return None


def warm_up(_):
    import qfit.api  # noqa: F401 - the import is the warm-up

    return None


def oscillator_project(folder: Path) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    from fitkit import make_data, oscillator_text

    return make_data(folder, oscillator_text(), noise=0.01)


def small_starts(count: int, seed: int = 1) -> list[dict]:
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=3, seed=seed).random(count)
    k = np.exp(np.log(1.0) + unit[:, 0] * (np.log(16.0) - np.log(1.0)))
    c = 0.05 + unit[:, 1] * (1.5 - 0.05)
    d = 0.02 + unit[:, 2] * (0.3 - 0.02)
    return [{"k": float(a), "c": float(b), "d": float(e)} for a, b, e in zip(k, c, d)]


def demo_starts(count: int, seed: int = 2) -> list[dict]:
    from qfit import api

    problem = api.load_problem(DEMO)
    rng = np.random.default_rng(seed)
    params = [u for u in problem.estimated if u.kind == "param"]
    starts = []
    for _ in range(count):
        factors = np.exp(rng.uniform(np.log(1 / 1.3), np.log(1.3), len(params)))
        starts.append({u.label: float(np.clip(u.init * f, u.lower, u.upper))
                       for u, f in zip(params, factors)})
    return starts


def run(pool, payloads) -> tuple[float, list]:
    started = time.perf_counter()
    outcomes = pool.map(timed_fit, payloads)
    return time.perf_counter() - started, outcomes


def started_pool(make):
    started = time.perf_counter()
    pool = make()
    pool.map(warm_up, list(range(pool.workers)))
    return pool, time.perf_counter() - started


def measure(name: str, shipment, starts: list[dict], max_iter: int, pools) -> None:
    from qfit.parallel import TaskFailure

    payloads = [(shipment, values, max_iter) for values in starts]
    print(f"\n{name}: {len(payloads)} fits, shipment {shipment.size / 1e3:.0f} kB, "
          f"at most {max_iter} iterations each")
    print(f"{'executor':24s} {'start-up':>9s} {'wall':>8s} {'sum tasks':>10s} "
          f"{'mean task':>10s} {'speed-up':>9s} {'overhead/task':>14s}  converged")
    serial_wall, reference = None, None
    for label, make in pools:
        pool, startup = started_pool(make)
        try:
            wall, outcomes = run(pool, payloads)
        finally:
            pool.close()
        failed = [o for o in outcomes if isinstance(o, TaskFailure)]
        if failed:
            print(f"{label}: {len(failed)} failed, first: {failed[0].message}")
            continue
        total = sum(o[2] for o in outcomes)
        serial_wall = serial_wall or wall
        overhead = (wall * pool.workers - total) / len(outcomes)
        same = "" if reference is None or [o[:2] for o in outcomes] == reference else "  DIFFER"
        reference = reference or [o[:2] for o in outcomes]
        print(f"{label:24s} {startup:8.2f}s {wall:7.2f}s {total:9.2f}s "
              f"{total / len(outcomes) * 1e3:8.0f}ms {serial_wall / wall:8.2f}x "
              f"{overhead * 1e3:11.1f} ms  {sum(o[1] for o in outcomes)}/{len(outcomes)}{same}")


def measure_empty(count: int, shipment, pools) -> None:
    """Wall time per task of tasks that do nothing, alone and carrying ``shipment``:
    the executor's own cost (scheduling, pickling, transfer)."""
    print(f"\nempty tasks: {count} each; per task, and tasks per second")
    for label, make in pools:
        pool, _ = started_pool(make)
        try:
            cells = []
            for payload in (None, shipment):
                started = time.perf_counter()
                pool.map(nothing, [payload] * count)
                wall = time.perf_counter() - started
                cells.append(f"{wall / count * 1e3:7.2f} ms ({count / wall:6.0f}/s)")
        finally:
            pool.close()
        print(f"{label:24s} empty {cells[0]}   with a {shipment.size / 1e3:.0f} kB shipment "
              f"{cells[1]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=64, help="oscillator fits (default 64)")
    parser.add_argument("--demo", type=int, default=16, help="demo fits (default 16)")
    parser.add_argument("--demo-iter", type=int, default=3,
                        help="iteration limit of a demo fit (default 3)")
    parser.add_argument("--empty", type=int, default=0,
                        help="also time N empty tasks, alone and carrying the demo's files")
    parser.add_argument("--skip-dask", action="store_true")
    args = parser.parse_args()
    from qfit.parallel import ProblemShipment, executor

    pools = [("serial (-j 1)", lambda: executor(1)), ("2 processes (-j 2)", lambda: executor(2))]
    cluster = None
    if not args.skip_dask:
        from dask.distributed import LocalCluster

        cluster = LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                               dashboard_address=None)
        pools.append(("Dask LocalCluster, 2", lambda: executor(scheduler=cluster.scheduler_address)))
    try:
        with tempfile.TemporaryDirectory() as folder:
            small = ProblemShipment.from_project(oscillator_project(Path(folder)))
        if args.small:
            measure("oscillator", small, small_starts(args.small), 30, pools)
        if args.empty:
            measure_empty(args.empty, ProblemShipment.from_project(DEMO), pools)
        if args.demo:
            measure("demo (small_powertrain)", ProblemShipment.from_project(DEMO),
                    demo_starts(args.demo), args.demo_iter, pools)
    finally:
        if cluster is not None:
            cluster.close()


if __name__ == "__main__":
    main()
