"""Peer benchmark (issue 7): qfit against scipy and CasADi on the same fits.

    python benchmarks/peers/run.py [--problems small,large,twomass,powertrain,joint]
                                   [--repeat 3]
                                   [--tools qfit,scipy,casadi] [--timeout 1800]

For every problem, the same model is fitted to the same data from the same
starting point by

* qfit -- the CLI as a user runs it (``qfit -o TMP project.qfp``), a process;
* scipy -- ``peer_scipy.py``: least_squares over single-shooting solve_ivp;
* casadi -- ``peer_casadi.py``: multiple shooting on qfit's grid, CVODES,
  IPOPT with a Gauss-Newton Hessian (not for the switched powertrain:
  CasADi's integrators cannot integrate across implicit switches).

Every run is timed as a whole process (interpreter start, imports, reading
the data, fitting, writing results) with time.perf_counter around
subprocess.run; the tools take turns (one run of each, then the next
round), and the table shows the median of ``--repeat`` runs (and the
range).  A run that exceeds ``--timeout`` is killed and reported; a tool
whose first run takes longer than ``--single-above`` seconds is not
repeated (said in the table).  Data are made first (deterministic seeds) with
``qfit simulate`` into benchmarks/peers/data/ (ignored by git); qfit's data
cache lives in data/.qfit-cache (QFIT_CACHE_DIR) and is warmed by one
``qfit check`` before timing, as it would be for a user fitting again.

Also measured: start-up (``python -c pass``, ``qfit --version``,
``qfit check small.qfp``).  At the end the tables are printed again as
markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DATA = HERE / "data"
TOL = 1e-8
sys.path.insert(0, str(HERE))


def qfit_command() -> list[str]:
    """The installed console script next to this interpreter (not a pyenv
    shim, which would add its own start-up), else python -m qfit."""
    script = Path(sys.executable).parent / "qfit"
    return [str(script)] if script.exists() else [sys.executable, "-m", "qfit"]


def env() -> dict:
    e = dict(os.environ)
    # Installed packages run from bytecode (pip compiles it at install time);
    # an editable checkout only has it once some run was allowed to write it.
    # This machine sets PYTHONDONTWRITEBYTECODE, which would leave qfit (and
    # only qfit, the one package here not installed into site-packages)
    # compiling ~40 modules from source on every run: ~70 ms, not what a
    # user's installation pays.  The warm-up run writes the bytecode.
    e.pop("PYTHONDONTWRITEBYTECODE", None)
    e["QFIT_CACHE_DIR"] = str(DATA / ".qfit-cache")
    e.setdefault("OMP_NUM_THREADS", "1")
    e.setdefault("OPENBLAS_NUM_THREADS", "1")
    e.setdefault("MKL_NUM_THREADS", "1")
    return e


def run(cmd, timeout=None, check=True):
    start = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=env(), timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - start
    wall = time.perf_counter() - start
    if check and out.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({out.returncode}):\n"
                         f"{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return out, wall


# -- data -------------------------------------------------------------------------
def multisine(path: Path, T=35.0, dt=0.01, seed=7):
    """The large problem's input u: six sines 0.05-0.89 Hz, random phases."""
    rng = np.random.Generator(np.random.PCG64(seed))
    t = np.arange(int(round(T / dt)) + 1) * dt
    freqs = np.array([0.05, 0.13, 0.21, 0.34, 0.55, 0.89])
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    u = sum(np.sin(2 * np.pi * f * t + ph) for f, ph in zip(freqs, phases)) / 2
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{float(v)!r}\n" for v in u))


def drive(path: Path, T=30.0, dt=0.01, seed=11):
    """The twomass problem's input u: tip-in/tip-out ramps (0.3 s) between
    14 random levels at random times, plus six sines 0.17-3.4 Hz."""
    rng = np.random.Generator(np.random.PCG64(seed))
    t = np.arange(int(round(T / dt)) + 1) * dt
    times = np.sort(rng.uniform(0.5, T - 0.5, 14))
    levels = rng.uniform(-1, 1, times.size)
    u = np.zeros_like(t)
    for start, step in zip(times, np.diff(levels, prepend=0.0)):
        u += step * np.clip((t - start) / 0.3, 0, 1)
    freqs = np.array([0.17, 0.41, 0.73, 1.3, 2.1, 3.4])
    phases = rng.uniform(0, 2 * np.pi, freqs.size)
    u += sum(np.sin(2 * np.pi * f * t + ph) for f, ph in zip(freqs, phases)) / 3
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{float(v)!r}\n" for v in u))


def make_data(truth: str, noise: float, seed: int, before=None, folder=None):
    if before:
        before()
    folder = folder or DATA / Path(truth).stem.replace("_truth", "")
    folder.mkdir(parents=True, exist_ok=True)
    run(qfit_command() + ["simulate", str(HERE / truth), "-o", str(DATA),
                          "--write-measurements", str(folder),
                          "--noise", str(noise), "--seed", str(seed), "-q", "-t", "1e-11"])


#: the joint problem's experiments (joint/NAME.qfp): the input each one's
#: u.txt gets, and the seed of its measurement noise
JOINT_EXPERIMENTS = {"sweep": (lambda path: multisine(path, T=12.0, seed=7), 4),
                     "drive": (lambda path: drive(path, T=12.0, seed=11), 5),
                     "kick": (lambda path: multisine(path, T=12.0, seed=5), 6)}


def make_joint_data():
    for name, (make_input, seed) in JOINT_EXPERIMENTS.items():
        folder = DATA / "joint" / name
        make_data(f"joint/{name}_truth.qfp", 0.01, seed, folder=folder,
                  before=lambda: make_input(folder / "u.txt"))


PROBLEMS = {
    "small": dict(project=HERE / "small.qfp", model="consecutive",
                  data=lambda: make_data("small_truth.qfp", 0.02, 1),
                  tools=("qfit", "scipy", "casadi"),
                  truth={"A": 1.0, "k1": 0.8, "k2": 0.3}),
    "large": dict(project=HERE / "large.qfp", model="duffing",
                  data=lambda: make_data("large_truth.qfp", 0.01, 2,
                                         before=lambda: multisine(DATA / "large" / "u.txt")),
                  tools=("qfit", "scipy", "casadi"),
                  truth={"x": 0.5, "v": 0.0, "k": 4.0, "c": 0.3, "a": 1.0, "b": 2.0,
                         "delay(z_x)": -0.03, "offset(z_x)": 0.05}),
    "twomass": dict(project=HERE / "twomass.qfp", model="twomass",
                    data=lambda: make_data("twomass_truth.qfp", 0.01, 3,
                                           before=lambda: drive(DATA / "twomass" / "u.txt")),
                    tools=("qfit", "scipy"),
                    skip={"casadi": "peer_casadi.py integrates in observation time with "
                                    "one delay shared by all outputs; here only v2 has one"},
                    truth={"k1": 40.0, "k2": 120.0, "c": 0.8, "b": 10.0, "F": 3.0, "vs": 0.5,
                           "delay(z_v2)": -0.02, "offset(z_f)": 0.8}),
    "powertrain": dict(project=ROOT / "projects" / "small_powertrain.qfp", model="powertrain",
                       data=None, tools=("qfit", "scipy"), truth={},
                       skip={"casadi": "CasADi's integrators cannot integrate across implicit "
                                       "switches (and smoothing the model would make it a "
                                       "different fit)"}),
    "joint": dict(project=HERE / "joint" / "joint.qfp", model="duffing", data=make_joint_data,
                  tools=("qfit", "scipy"), joint=True,
                  scripts={"scipy": "peer_scipy_joint.py"},
                  skip={"casadi": "peer_casadi.py fits one project"},
                  truth={"k": 4.0, "c": 0.3, "a": 1.0,
                         "x[sweep]": 0.5, "v[sweep]": 0.0, "b[sweep]": 2.0,
                         "delay(z_x)[sweep]": -0.03, "offset(z_x)[sweep]": 0.05,
                         "x[drive]": -0.8, "v[drive]": 0.3, "b[drive]": 1.6,
                         "delay(z_x)[drive]": 0.02, "offset(z_x)[drive]": -0.04,
                         "x[kick]": 0.0, "v[kick]": 1.2, "b[kick]": 2.4,
                         "delay(z_x)[kick]": -0.01, "offset(z_x)[kick]": 0.1}),
}


# -- one fit per tool ----------------------------------------------------------------
def fit_once(tool, problem, spec_path, workdir: Path, timeout):
    project = PROBLEMS[problem]["project"]
    if tool == "qfit":
        out, wall = run(qfit_command() + ["-o", str(workdir), str(project)], timeout=timeout)
        if out is None:
            return wall, None
        import yaml

        data = yaml.safe_load((workdir / f"{project.stem}.yaml").read_text())
        values = {}
        std = {}
        for group, fmt in (("states", "{}"), ("params", "{}"), ("delays", "delay({})"),
                           ("offsets", "offset({})")):
            for name, e in (data.get(group) or {}).items():
                if not e["fixed"]:
                    # a joint fit keys its delays "z_x[one]"; its label is "delay(z_x)[one]"
                    output, bracket, experiment = name.partition("[")
                    label = fmt.format(output) + bracket + experiment
                    values[label] = e["value"]
                    std[label] = e["std"]
        return wall, dict(objective=data["objective"], iterations=data["iterations"],
                          values=values, std=std, success=bool(data["converged"]),
                          status=data["status"])
    script = HERE / PROBLEMS[problem].get("scripts", {}).get(tool, f"peer_{tool}.py")
    result = workdir / f"{tool}.json"
    out, wall = run([sys.executable, str(script), str(spec_path), str(result)], timeout=timeout)
    if out is None:
        return wall, None
    return wall, json.loads(result.read_text())


def bench_problem(problem, tools, repeat, timeout, single_above):
    from spec import build_joint_spec, build_spec, write_spec

    cfg = PROBLEMS[problem]
    project = cfg["project"]
    if not project.exists():
        print(f"[{problem}] skipped: {project.relative_to(ROOT)} does not exist (yet)")
        return None
    if cfg["data"]:
        print(f"[{problem}] making data ...", flush=True)
        cfg["data"]()
    out, _ = run(qfit_command() + ["check", str(project)], check=False)
    if out.returncode != 0:
        print(f"[{problem}] skipped: qfit check failed:\n{out.stdout}{out.stderr}")
        return None
    work = Path(tempfile.mkdtemp(prefix=f"qfit-peers-{problem}-"))
    make_spec = build_joint_spec if cfg.get("joint") else build_spec
    spec_path = write_spec(make_spec(project, cfg["model"], TOL), work / "spec.json")
    rows = {}
    active = []
    for tool in tools:
        if tool not in cfg["tools"]:
            why = cfg.get("skip", {}).get(tool, "not applicable")
            rows[tool] = dict(skipped=why)
            print(f"[{problem}] {tool}: skipped ({why})")
            continue
        rows[tool] = dict(walls=[], result=None)
        active.append(tool)
    # Round robin (qfit, scipy, casadi, qfit, ...): a drift in the load of
    # this shared machine then hits every tool alike.
    for i in range(repeat):
        for tool in list(active):
            wall, res = fit_once(tool, problem, spec_path, work, timeout)
            rows[tool]["walls"].append(wall)
            if res is None:
                print(f"[{problem}] {tool} run {i + 1}: killed after {wall:.1f} s (timeout)")
                active.remove(tool)
                continue
            rows[tool]["result"] = res
            print(f"[{problem}] {tool} run {i + 1}: {wall:.2f} s, {res['iterations']} it, "
                  f"objective {res['objective']:.10g}", flush=True)
            if i == 0 and wall > single_above and repeat > 1:
                print(f"[{problem}] {tool}: first run over {single_above:g} s, not repeated")
                active.remove(tool)
    if cfg.get("joint"):
        recheck_objectives(problem, spec_path, rows)
    shutil.rmtree(work, ignore_errors=True)
    return rows


#: lines printed after the tables (recheck_objectives)
NOTES: list[str] = []
RECHECK_TOL = 1e-11


def recheck_objectives(problem, spec_path, rows):
    """Each tool's estimate through the scipy peer's own residual (single
    shooting) at a 1000x tighter tolerance: whether the objectives differ
    by more than the integration error, i.e. whether both found one optimum."""
    from peer_scipy_joint import JointShooting

    spec = json.loads(Path(spec_path).read_text())
    for experiment in spec["experiments"]:
        experiment["tol"] = RECHECK_TOL
    shooting = JointShooting(spec)
    parts = []
    for tool, row in rows.items():
        values = (row.get("result") or {}).get("values")
        if values:
            r = shooting.residual(np.array([values[label] for label in shooting.labels]))
            parts.append(f"{tool} {0.5 * float(r @ r):.10g}")
    if parts:
        NOTES.append(f"{problem}: ½‖r‖² of each estimate by single shooting at "
                     f"{RECHECK_TOL:g}: {', '.join(parts)}")
        print(f"[{problem}] {NOTES[-1]}", flush=True)


# -- start-up -------------------------------------------------------------------------
def bench_startup(repeat):
    cases = [("python -c pass", [sys.executable, "-c", "pass"]),
             ("qfit --version", qfit_command() + ["--version"]),
             ("qfit check small.qfp", qfit_command() + ["check", str(HERE / "small.qfp")]),
             ("python -c 'import scipy.optimize, scipy.integrate'",
              [sys.executable, "-c", "import scipy.optimize, scipy.integrate"]),
             ("python -c 'import casadi'", [sys.executable, "-c", "import casadi"])]
    if not (DATA / "small" / "B.txt").exists():
        PROBLEMS["small"]["data"]()
    run(cases[2][1])                               # warm the cache
    rows = []
    for label, cmd in cases:
        walls = [run(cmd, check=False)[1] for _ in range(max(repeat, 5))]
        rows.append((label, statistics.median(walls), min(walls), max(walls)))
    return rows


# -- tables --------------------------------------------------------------------------
def fmt_time(walls):
    if not walls:
        return "-"
    med = statistics.median(walls)
    if len(walls) == 1:
        return f"{med:.2f} (1 run)"
    return f"{med:.2f} ({min(walls):.2f}-{max(walls):.2f}, n={len(walls)})"


def tables(results, startup):
    lines = []
    lines.append("| problem | tool | wall s, median (range, runs) | iterations | objective ½‖r‖² "
                 "| Δobj vs qfit | max \\|Δθ\\|/σ vs qfit | qfit/tool |")
    lines.append("|---|---|---|---|---|---|---|---|")
    param_tables = []
    for problem, rows in results.items():
        if rows is None:
            lines.append(f"| {problem} | (skipped) | | | | | | |")
            continue
        q = rows.get("qfit", {}).get("result")
        q_med = statistics.median(rows["qfit"]["walls"]) if q else None
        for tool, row in rows.items():
            if "skipped" in row:
                lines.append(f"| {problem} | {tool} | skipped: {row['skipped']} | | | | | |")
                continue
            res = row["result"]
            if res is None:
                lines.append(f"| {problem} | {tool} | timeout after {row['walls'][-1]:.0f} s "
                             f"| | | | | |")
                continue
            med = statistics.median(row["walls"])
            it = res["iterations"]
            if "nfev" in res:
                it = f"{it} (nfev {res['nfev']}, {res.get('simulations', '?')} sims)"
            note = "" if res.get("success", True) else f" ({res.get('status')})"
            dobj = dpar = ratio = "-"
            if q and tool != "qfit":
                dobj = f"{(res['objective'] - q['objective']) / q['objective']:+.1e}"
                devs = [abs(res["values"][k] - v) / q["std"][k] for k, v in q["values"].items()
                        if k in res["values"] and q["std"].get(k, 0) > 0
                        and np.isfinite(q["std"][k])]
                dpar = f"{max(devs):.2g}" if devs else "-"
                ratio = f"{q_med / med:.2f}"
            lines.append(f"| {problem} | {tool} | {fmt_time(row['walls'])} | {it} | "
                         f"{res['objective']:.10g}{note} | {dobj} | {dpar} | {ratio} |")
        # parameters
        tools = [t for t, r in rows.items() if r.get("result")]
        if not tools:
            continue
        names = list(rows[tools[0]]["result"]["values"])
        truth = PROBLEMS[problem]["truth"]
        pt = [f"**{problem}**: estimates", "",
              "| unknown | truth | " + " | ".join(tools) + " | qfit σ |",
              "|---|---|" + "---|" * len(tools) + "---|"]
        for n in names:
            vals = [f"{rows[t]['result']['values'].get(n, float('nan')):.7g}" for t in tools]
            sd = q["std"].get(n) if q else None
            pt.append(f"| {n} | {truth.get(n, '')} | " + " | ".join(vals)
                      + (f" | {sd:.3g} |" if sd is not None else " | |"))
        param_tables.append("\n".join(pt))
    out = "\n".join(lines)
    if param_tables:
        out += "\n\n" + "\n\n".join(param_tables)
    if startup:
        base = startup[0][1]
        st = ["| start-up command | wall ms, median (range) | minus python -c pass |",
              "|---|---|---|"]
        for label, med, lo, hi in startup:
            st.append(f"| `{label}` | {med * 1e3:.0f} ({lo * 1e3:.0f}-{hi * 1e3:.0f}) | "
                      f"{(med - base) * 1e3:+.0f} |")
        out += "\n\n" + "\n".join(st)
    return out


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy
    import scipy

    try:
        import casadi
        cas = casadi.__version__
    except ImportError:
        cas = "not installed"
    return (f"{platform.node()}: {cpu}, {os.cpu_count()} CPUs, load avg "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; Python {platform.python_version()}, "
            f"numpy {numpy.__version__}, scipy {scipy.__version__}, casadi {cas}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="small,large,twomass,powertrain,joint")
    ap.add_argument("--tools", default="qfit,scipy,casadi")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    ap.add_argument("--single-above", type=float, default=600.0,
                    help="do not repeat a tool whose first run took longer (seconds)")
    ap.add_argument("--no-startup", action="store_true")
    args = ap.parse_args(argv)
    problems = [p for p in args.problems.split(",") if p]
    bad = [p for p in problems if p not in PROBLEMS]
    if bad:
        ap.error(f"unknown problem(s) {', '.join(bad)}; known: {', '.join(PROBLEMS)}")
    tools = [t for t in args.tools.split(",") if t]
    if "casadi" in tools:
        try:
            import casadi  # noqa: F401
        except ImportError:
            print("casadi not installed (pip install -e '.[bench]'): skipping the CasADi peer")
            tools.remove("casadi")
    print(f"machine: {machine()}")
    print(f"qfit: {' '.join(qfit_command())}; integrator tolerance {TOL:g} (rtol = atol) everywhere")
    results = {p: bench_problem(p, tools, args.repeat, args.timeout, args.single_above)
               for p in problems}
    startup = None if args.no_startup else bench_startup(args.repeat)
    text = tables(results, startup)
    print()
    print(f"Machine: {machine()}\n")
    print(text)
    if NOTES:
        print("\n" + "\n".join(NOTES))


if __name__ == "__main__":
    main()
