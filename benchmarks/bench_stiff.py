"""Benchmark: qfit's stiff integrators against scipy and SUNDIALS (issue 17).

Three measurements in one run, printed as ratios side by side:

1. Work-precision on the problems of benchmarks/stiff/problems.py
   (Robertson, a stiff two-mass driveline, the index-1 pendulum in ODE
   form): for every tool and tolerance (rtol = 1e-3 .. 1e-9, atol = rtol
   times the problem's scale) the error at the output times against a
   tight reference (scipy Radau at rtol 1e-13, checked against CVODE at
   1e-12), the rhs evaluations per trajectory (every column the model
   evaluates, Jacobian differences included) and the wall time per
   trajectory.  Tools: qfit ``rkf45``, ``rodas``, ``auto`` (single
   trajectory for the error and the evaluations; 30 trajectories with
   parameters scattered by a few percent in one call for the batched wall
   time), scipy ``solve_ivp`` Radau, BDF, LSODA, SUNDIALS CVODE (BDF, dense,
   difference-quotient Jacobian) via scikit-sundae, and IDA on the
   pendulum's DAE form.
2. The targets of the issue on the stiff problems: (a) qfit's evaluations
   at equal error within 2x of CVODE's (CVODE's log evaluations
   interpolated at qfit's errors, linearly in log-log); (b) batched over 30
   trajectories, qfit's wall time per trajectory at least 20x below one
   scipy Radau solve at the same tolerance.
3. The full Powertrain fit (benchmarks/stiff/powertrain_data.py: synthetic
   data of the full model on the demo drive): ``qfit --integrator auto``
   against ``--integrator rkf45``, both as CLI processes in this run, their
   wall times, iterations and the largest difference of the estimates in
   standard deviations (target: auto >= 5x faster at the same estimates).
   The drive is cut to its first 8 s (one tip-in and tip-out) by default:
   on the whole 37 s drive both fits stall at the same wrong local optimum
   from the demo project's start (line search failed after 28 iterations,
   objective 15750 against 14750 at the truth), so no "same estimates" can
   be compared there; ``--fit-duration 37`` runs it anyway.

A ratio that misses its target is printed as a miss.  ``--figures`` writes
docs/figures/stiff_<problem>.png (error vs evaluations and vs wall time),
``--markdown FILE`` the tables.  Run with OMP_NUM_THREADS=1.

Run: python benchmarks/bench_stiff.py [--problems robertson,driveline,pendulum]
     [--methods rkf45,rodas,auto] [--tolerances 1e-3,...] [--batch 30]
     [--no-fit] [--fit-duration 8] [--fit-iterations N] [--figures] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE / "stiff"))

import peers  # noqa: E402
import problems  # noqa: E402

STIFF = ("robertson", "driveline")
COLUMNS_TARGET = 2.0     # qfit's evaluations / CVODE's at equal error, at most
BATCH_TARGET = 20.0      # one Radau solve / qfit's time per trajectory, at least
FIT_TARGET = 5.0         # rkf45 fit time / auto fit time, at least


def best_of(repeats, run, budget=2.0):
    """The run with the smallest wall time of up to ``repeats``, repeated
    only while they took less than ``budget`` seconds in all (everything but
    the time is the same every time: deterministic)."""
    start = time.perf_counter()
    runs = [run()]
    while len(runs) < repeats and time.perf_counter() - start < budget:
        runs.append(run())
    return min(runs, key=lambda r: r.seconds)


def sweep(problem, methods, tolerances, batch, repeats):
    """{tool: [Run per tolerance]} plus the qfit batched runs as
    ``<tool>-x<batch>``."""
    runs = {}
    variants = [(m, False) for m in methods]
    if problem.dae_model is not None:
        variants += [(m, True) for m in methods if m == "rodas"]
    for tol in tolerances:
        for method, dae in variants:
            one = best_of(repeats, lambda: peers.run_qfit(problem, tol, method, dae=dae))
            many = best_of(repeats, lambda: peers.run_qfit(problem, tol, method, n=batch, dae=dae))
            runs.setdefault(one.tool, []).append(one)
            runs.setdefault(f"{one.tool}-x{batch}", []).append(many)
        for name, run in peers.PEERS.items():
            runs.setdefault(name, []).append(best_of(repeats, lambda: run(problem, tol)))
        if problem.dae_model is not None:
            runs.setdefault("ida", []).append(best_of(repeats, lambda: peers.run_ida(problem, tol)))
    return runs


def check_reference(problem):
    ref = peers.reference(problem)
    other = peers.run_cvode(problem, 1e-12).states
    return ref, peers.error(other, ref)


def at_equal_error(qfit_runs, peer_runs, errors, cost="columns"):
    """[(qfit error, qfit cost / the peer's cost at that error)] for qfit's
    points inside the peer's error range; the peer's log cost interpolated
    linearly in log error.  ``cost``: "columns" or "seconds"."""
    pe = np.log([errors[id(r)] for r in peer_runs])
    pc = np.log([getattr(r, cost) for r in peer_runs])
    order = np.argsort(pe)
    pe, pc = pe[order], pc[order]
    out = []
    for r in qfit_runs:
        e = math.log(errors[id(r)])
        if pe[0] <= e <= pe[-1]:
            out.append((errors[id(r)], getattr(r, cost) / math.exp(np.interp(e, pe, pc))))
    return out


def print_sweep(problem, runs, errors, lines):
    """One table per problem: a row per tool, a column per rtol, each cell
    the error, the rhs evaluations and the wall ms per trajectory."""
    tols = sorted({r.rtol for series in runs.values() for r in series}, reverse=True)
    lines.append(f"\n### {problem.name}\n")
    lines.append("Each cell: error / rhs evaluations / wall ms per trajectory.\n")
    lines.append("| tool | " + " | ".join(f"rtol {t:.0e}" for t in tols) + " |")
    lines.append("|---|" + "---|" * len(tols))
    for tool, series in runs.items():
        cells = {r.rtol: f"{errors[id(r)]:.1e} / {r.columns:.0f} / {1e3 * r.seconds:.3g}"
                 for r in series}
        lines.append(f"| {tool} | " + " | ".join(cells.get(t, "-") for t in tols) + " |")


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def targets(name, runs, errors, batch, lines):
    """The ratios of the issue's targets for one problem (module doc)."""
    cvode = runs["cvode"]
    radau = runs["scipy-Radau"]
    radau_at = {r.rtol: r for r in radau}
    for tool in [t for t in runs if t.startswith("qfit-") and "-x" not in t]:
        pairs = at_equal_error(runs[tool], cvode, errors)
        if pairs:
            worst = max(q for _, q in pairs)
            detail = ", ".join(f"{q:.2f} at {e:.0e}" for e, q in pairs)
            lines.append(f"| {name} | {tool} evaluations / CVODE's at equal error | "
                         f"{detail} | worst {worst:.2f} (<= {COLUMNS_TARGET:g}: "
                         f"{verdict(worst <= COLUMNS_TARGET)}) |")
        else:
            lines.append(f"| {name} | {tool} evaluations / CVODE's | no overlap of error ranges | - |")
        many = runs.get(f"{tool}-x{batch}", [])
        ratios = [(r.rtol, radau_at[r.rtol].seconds / r.seconds) for r in many
                  if r.rtol in radau_at]
        if ratios:
            least = min(q for _, q in ratios)
            detail = ", ".join(f"{q:.2g} at {t:.0e}" for t, q in ratios)
            lines.append(f"| {name} | one Radau solve / {tool} per trajectory (x{batch}), "
                         f"same rtol | {detail} | least {least:.2g} (>= {BATCH_TARGET:g}: "
                         f"{verdict(least >= BATCH_TARGET)}) |")
        equal = at_equal_error(many, radau, errors, cost="seconds")
        if equal:
            detail = ", ".join(f"{1 / q:.2g} at {e:.0e}" for e, q in equal)
            lines.append(f"| {name} | one Radau solve / {tool} per trajectory (x{batch}), "
                         f"equal error | {detail} | (not a target) |")


def figure(problem, runs, errors, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_n, ax_t) = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    base = [t for t in runs if "-x" not in t]
    colors = {t: plt.get_cmap("tab10")(i) for i, t in enumerate(base)}
    for tool, series in runs.items():
        err = [errors[id(r)] for r in series]
        single = tool.split("-x")[0]
        style = dict(color=colors[single], marker="o" if tool.startswith("qfit") else "s",
                     ms=4, ls="--" if tool != single else "-")
        if tool == single:
            ax_n.loglog([r.columns for r in series], err, label=tool, **style)
        ax_t.loglog([r.seconds for r in series], err, **style)
    ax_t.plot([], [], color="k", ls="--", label=f"dashed: qfit batched, {batch_size(runs)} "
              "trajectories in one call, time per trajectory")
    ax_n.set_xlabel("rhs evaluations per trajectory (Jacobian columns included)")
    ax_t.set_xlabel("wall time per trajectory [s]")
    ax_n.set_ylabel("largest relative error at the output times")
    for ax in (ax_n, ax_t):
        ax.grid(True, which="both", alpha=0.3)
    ax_n.legend(fontsize=7, loc="best")
    ax_t.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"work-precision: {problem.name} (tolerance sweep "
                 f"{min(r.rtol for s in runs.values() for r in s):.0e}"
                 f"..{max(r.rtol for s in runs.values() for r in s):.0e})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def batch_size(runs):
    return next((s[0].n_traj for t, s in runs.items() if "-x" in t), 1)


def fit_once(project, integrator, out, iterations):
    cmd = [sys.executable, "-m", "qfit", "-q", "-o", str(out), "--integrator", integrator]
    if iterations:
        cmd += ["-i", str(iterations)]
    start = time.perf_counter()
    proc = subprocess.run(cmd + [str(project)], cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode not in (0, 3, 4):
        raise RuntimeError(f"qfit --integrator {integrator} failed ({proc.returncode}):\n"
                           f"{proc.stderr}")
    import yaml

    doc = yaml.safe_load((Path(out) / (Path(project).stem + ".yaml")).read_text())
    return seconds, doc


def estimates(doc):
    """{label: (value, std)} of the estimated unknowns of a result file."""
    out = {}
    for section, fmt in (("params", "{}"), ("states", "{}"), ("delays", "delay({})"),
                         ("offsets", "offset({})")):
        for name, u in doc.get(section, {}).items():
            if not u["fixed"]:
                out[fmt.format(name)] = (u["value"], u["std"])
    return out


def powertrain_fit(duration, iterations, lines):
    import powertrain_data

    with tempfile.TemporaryDirectory() as tmp:
        made = powertrain_data.make(Path(tmp) / "data", duration=duration)
        project = made["project"]
        subprocess.run([sys.executable, "-m", "qfit", "-q", "check", str(project)], cwd=ROOT,
                       check=True, capture_output=True)  # warm the data cache
        results = {m: fit_once(project, m, Path(tmp) / m, iterations) for m in ("rkf45", "auto")}
    (t_rk, d_rk), (t_auto, d_auto) = results["rkf45"], results["auto"]
    e_rk, e_auto = estimates(d_rk), estimates(d_auto)
    diffs = {k: abs(e_rk[k][0] - e_auto[k][0]) / e_rk[k][1] for k in e_rk
             if k in e_auto and np.isfinite(e_rk[k][1]) and e_rk[k][1] > 0}
    worst = max(diffs, key=diffs.get)
    truth = made["truth"]
    far = {k: abs(e_auto[k][0] - truth[k]) / e_auto[k][1] for k in e_auto
           if k in truth and k.startswith(("p_", "delay")) and e_auto[k][1] > 0}
    ratio = t_rk / t_auto
    for name, (t, d) in results.items():
        steps = (d.get("integrator") or {}).get("steps", {})
        lines.append(f"| powertrain fit, {duration:g} s drive | --integrator {name} | "
                     f"{t:.1f} s, {d['iterations']} iterations "
                     f"({t / max(d['iterations'], 1):.2f} s each), objective "
                     f"{d['objective']:.6e}, {d['status']} | steps {steps} |")
    lines.append(f"| powertrain fit | rkf45 time / auto time | {ratio:.2f} | "
                 f">= {FIT_TARGET:g}: {verdict(ratio >= FIT_TARGET)} |")
    lines.append(f"| powertrain fit | largest estimate difference auto vs rkf45 | "
                 f"{diffs[worst]:.3f} sigma ({worst}) | - |")
    lines.append(f"| powertrain fit | auto: parameters and delays within 3 sigma of the truth | "
                 f"{sum(v <= 3 for v in far.values())} of {len(far)}, worst "
                 f"{max(far.values()):.2f} sigma | - |")


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="robertson,driveline,pendulum",
                    help="comma-separated; empty: only the Powertrain fit")
    ap.add_argument("--methods", default="rkf45,rodas,auto")
    ap.add_argument("--tolerances", default="1e-3,1e-4,1e-5,1e-6,1e-7,1e-8,1e-9")
    ap.add_argument("--batch", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-fit", action="store_true")
    ap.add_argument("--fit-duration", type=float, default=8.0)
    ap.add_argument("--fit-iterations", type=int, default=0, help="-i of both fits (0: qfit's)")
    ap.add_argument("--figures", action="store_true")
    ap.add_argument("--markdown", type=Path)
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    tolerances = [float(t) for t in args.tolerances.split(",")]
    methods = args.methods.split(",")
    tables, target_lines = [], ["| problem | ratio | measured | target |", "|---|---|---|---|"]
    for name in [n for n in args.problems.split(",") if n]:
        problem = problems.PROBLEMS[name]()
        ref, ref_check = check_reference(problem)
        print(f"{name}: reference (Radau 1e-13) vs CVODE 1e-12: {ref_check:.1e}", flush=True)
        runs = sweep(problem, methods, tolerances, args.batch, args.repeats)
        errors = {id(r): peers.error(r.states, ref) for series in runs.values() for r in series}
        print_sweep(problem, runs, errors, tables)
        if name in STIFF:
            targets(name, runs, errors, args.batch, target_lines)
        if args.figures:
            path = ROOT / "docs" / "figures" / f"stiff_{name}.png"
            figure(problem, runs, errors, path)
            print(f"wrote {path}")
    if not args.no_fit:
        powertrain_fit(args.fit_duration, args.fit_iterations, target_lines)
    text = "\n".join(["## Targets", ""] + target_lines + ["", "## Work-precision"] + tables)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
