"""Robustness benchmark (issue 12, item 7): qfit and scipy least_squares single
shooting from the same random starts on six problem families.

    python benchmarks/robustness/run.py [--families gasoil,lotka,...] [--starts 20]
        [--tools qfit,scipy] [--qfit-args "--start data"] [--jobs 1]
        [--timeout 300] [--timeout-for powertrain:scipy=110] [--remake-data]

For every family (families.py) and start (starts.py: start i drawn from its
own seeded generator, plus one start at the truth), each tool runs as a
whole process from a start project written to data/starts/ (tools.py).  Each
run's result is cached as JSON under results/FAMILY/TOOL/ (see the README for
the key), so a rerun after a change of qfit reruns only qfit.  Every final
estimate is judged by one reference evaluator (reference.py, judge.py).  The
markdown table is printed and written to RESULTS.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import judge  # noqa: E402
import starts  # noqa: E402
import tools  # noqa: E402
from families import DATA, FAMILIES, PEERS, ROOT, qfit_command  # noqa: E402

RESULTS = HERE / "results"
CACHE_DIR = DATA / ".qfit-cache"
TOOLS = ("qfit", "scipy")


# -- hashes -------------------------------------------------------------------------
def sha(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else str(part).encode())
        h.update(b"\0")
    return h.hexdigest()


def files_hash(paths) -> str:
    return sha(*(p.read_bytes() for p in sorted(set(paths))))


def tree_hash(*folders: Path) -> str:
    """All files of the folders (not bytecode): qfit's source and grammar."""
    files = [p for folder in folders for p in folder.rglob("*")
             if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"]
    return sha(*(f"{p.relative_to(ROOT)}\0".encode() + p.read_bytes() for p in sorted(files)))


def spec_fingerprint(spec: dict) -> str:
    """The spec as an input of a run, apart from the start values (the start
    project's text carries those), the project's file name and where the
    checkout lies (so results cached in one worktree stay valid in another)."""
    def strip(entry):
        return {k: v for k, v in entry.items() if k != "init"}

    keep = dict(spec, states=[strip(s) for s in spec["states"]],
                params=[strip(p) for p in spec["params"]],
                outputs=[dict(o, delay=strip(o["delay"]), offset=strip(o["offset"]))
                         for o in spec["outputs"]])
    for key in ("problem", "model_source", "model_base", "tol"):
        keep.pop(key, None)
    return json.dumps(keep, sort_keys=True).replace(str(ROOT), "<root>")


def scipy_code_hash(fr) -> str:
    import scipy_models

    return sha(scipy_models.code_hash(fr.family.model_key), files_hash([HERE / "scipy_peer.py"]))


def reference_hash(fr) -> str:
    import reference
    import scipy_models

    return sha(files_hash([HERE / "reference.py"]), reference.REFERENCE_TOL,
               spec_fingerprint(fr.spec), scipy_models.code_hash(fr.family.model_key))


# -- one family ----------------------------------------------------------------------
class FamilyRun:
    """A family's data, starts and specs, ready to run the tools."""

    def __init__(self, family, n_starts: int, environment, remake: bool):
        from qfit.project import load_project

        self.family = family
        prepare_data(family, environment, remake)
        self.project = load_project(family.project)
        truth = starts.truth_values(load_project(family.truth, check_files=False))
        rows = (*self.project.controls, *self.project.outputs)
        self.data_hash = files_hash([self.project.resolve(r.file) for r in rows])
        self.model_hash = model_source_hash(self.project)
        self.starts = {f"s{i:02d}": starts.draw_start(family, self.project, truth, i)
                       for i in range(n_starts)}
        self.starts["truth"] = starts.truth_start(self.project, truth)
        self.start_files, self.hashed, self.start_specs = {}, {}, {}
        for label, values in self.starts.items():
            path = DATA / "starts" / family.name / f"{label}.qfp"
            self.hashed[label] = starts.write_start(self.project, values, path)
            self.start_files[label] = path
            self.start_specs[label] = tools.scipy_spec(path, family)
        self.spec = tools.scipy_spec(family.project, family)
        self.write_reference_spec()
        self.scipy_code_hash = scipy_code_hash(self)
        self.reference_hash = reference_hash(self)

    def write_reference_spec(self):
        from reference import REFERENCE_TOL

        self.reference_spec = DATA / "specs" / f"{self.family.name}.json"
        self.reference_spec.parent.mkdir(parents=True, exist_ok=True)
        self.reference_spec.write_text(json.dumps(dict(self.spec, tol=REFERENCE_TOL)))


def prepare_data(family, environment, remake: bool):
    """Make the family's data if missing (or asked to), then ``qfit check``
    the project, which also builds qfit's data cache before any run is timed."""
    if remake or not family.data_ready():
        if family.make_data is None:
            raise SystemExit(f"{family.name}: no data and no way to make them")
        print(f"[{family.name}] making data ...", flush=True)
        family.make_data(environment)
    check, _ = tools.timed(qfit_command() + ["check", str(family.project)], 600, environment)
    if check is None or check.returncode != 0:
        raise SystemExit(f"[{family.name}] qfit check failed:\n"
                         f"{check.stdout if check else ''}{check.stderr if check else ''}")


def model_source_hash(project) -> str:
    from qfit.bind import load_model_for
    import inspect

    model = load_model_for(project)
    return files_hash([Path(inspect.getsourcefile(type(model)))])


# -- runs and the cache ---------------------------------------------------------------
class Runner:
    def __init__(self, args, environment):
        self.args = args
        self.env = environment
        self.qfit_args = shlex.split(args.qfit_args)
        self.qfit_label = " ".join(["qfit", *self.qfit_args])
        self.qfit_hash = sha(tree_hash(ROOT / "qfit", ROOT / "grammar"), self.qfit_args)

    def label(self, tool: str) -> str:
        return self.qfit_label if tool == "qfit" else tool

    def timeout(self, family: str, tool: str) -> float:
        limits = dict(item.split("=", 1) for item in self.args.timeout_for)
        for key in (f"{family}:{tool}", family):
            if key in limits:
                return float(limits[key])
        return self.args.timeout

    def inputs(self, fr: FamilyRun, tool: str, start: str) -> dict[str, str]:
        """Digests of everything a run depends on (the README's list)."""
        common = dict(start=sha(fr.hashed[start]), data=fr.data_hash, model=fr.model_hash)
        if tool == "qfit":
            return dict(common, qfit=self.qfit_hash)
        return dict(common, spec=sha(spec_fingerprint(fr.start_specs[start])),
                    code=fr.scipy_code_hash)

    def key(self, fr: FamilyRun, tool: str, start: str) -> str:
        inputs = self.inputs(fr, tool, start)
        return sha(fr.family.name, tool, start, *(f"{k}={v}" for k, v in sorted(inputs.items())))

    def cache_path(self, fr: FamilyRun, tool: str, start: str) -> Path:
        return RESULTS / fr.family.name / tool / f"{start}-{self.key(fr, tool, start)[:16]}.json"

    def cached(self, fr, tool, start):
        path = self.cache_path(fr, tool, start)
        if not path.exists():
            return None
        rec = json.loads(path.read_text())
        run = rec["run"]
        if (tool in self.args.tools and run.get("timeout")
                and run.get("timeout_limit", 0) < self.timeout(fr.family.name, tool)):
            return None                 # killed earlier than we would now: run again
        return rec

    def execute(self, fr: FamilyRun, tool: str, start: str) -> dict:
        limit = self.timeout(fr.family.name, tool)
        path = fr.start_files[start]
        if tool == "qfit":
            run = tools.run_qfit(path, self.qfit_args, limit, self.env)
        else:
            run = tools.run_scipy(fr.start_specs[start], limit, self.env)
        rec = dict(family=fr.family.name, tool=tool, tool_label=self.label(tool), start=start,
                   key=self.key(fr, tool, start), inputs=self.inputs(fr, tool, start),
                   start_values=fr.starts[start], run=run)
        self.ensure_reference(fr, rec)
        return rec

    def ensure_reference(self, fr: FamilyRun, rec: dict) -> bool:
        """Give ``rec`` the reference objective of its estimate; True if it
        had to be (re)computed."""
        values = rec["run"].get("values")
        key = sha(fr.reference_hash, json.dumps(values, sort_keys=True))
        if (rec.get("reference") or {}).get("key") == key:
            return False
        objective = (tools.reference_objective(fr.reference_spec, values, self.env)
                     if values else None)
        rec["reference"] = dict(key=key, objective=objective)
        return True

    def save(self, fr, rec):
        path = self.cache_path(fr, rec["tool"], rec["start"])
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")

    def one(self, fr: FamilyRun, tool: str, start: str):
        rec = self.cached(fr, tool, start)
        if rec is not None:
            rec["tool_label"] = self.label(tool)
            if self.ensure_reference(fr, rec):
                self.save(fr, rec)
            return rec
        if tool not in self.args.tools:
            return None
        rec = self.execute(fr, tool, start)
        self.save(fr, rec)
        run = rec["run"]
        what = "timeout" if run.get("timeout") else f"exit {run.get('exit')}"
        print(f"[{fr.family.name}] {self.label(tool)} {start}: {what}, {run['wall']:.1f} s, "
              f"{run.get('iterations')} it, F_ref {rec['reference']['objective']}", flush=True)
        return rec


def run_family(runner: Runner, fr: FamilyRun, pool) -> list[dict]:
    jobs = [pool.submit(runner.one, fr, tool, start)
            for tool in TOOLS for start in fr.starts]
    return [r for r in (j.result() for j in jobs) if r is not None]


def prune(runner: Runner, fr: FamilyRun):
    """Delete the family's cached results of the tools run now that this
    invocation did not use (older inputs, or starts beyond --starts)."""
    for tool in runner.args.tools:
        keep = {runner.cache_path(fr, tool, start) for start in fr.starts}
        for path in (RESULTS / fr.family.name / tool).glob("*.json"):
            if path not in keep:
                path.unlink()


# -- report --------------------------------------------------------------------------
def judge_family(fr: FamilyRun, records) -> tuple[list, list[str]]:
    best, where = judge.best_known(records)
    n_res = sum(len(o["index"]) for o in json.loads(fr.reference_spec.read_text())["outputs"])
    dof = max(n_res - len(fr.starts["truth"]), 1)
    half_beta2 = (best / dof) if best is not None else 0.0
    rows, notes = [], []
    notes += [f"**{fr.family.name}** ({fr.family.what}): best-known F* = "
              f"{_g(best)} ({where}); F*/dof = {half_beta2:.4g}", ""]
    for tool in TOOLS:
        mine = [r for r in records if r["tool"] == tool]
        truth = [r for r in mine if r["start"] == "truth"]
        verdicts = [judge.verdict(r, best, half_beta2) for r in mine if r["start"] != "truth"]
        if not verdicts:
            continue
        label = mine[0]["tool_label"]
        rows.append((fr.family.name, label, judge.summarise(verdicts)))
        bad = [judge.describe_failure(v) for v in verdicts if not v["success"]]
        t = judge.verdict(truth[0], best, half_beta2) if truth else None
        tline = (f"from the truth: {'success' if t['success'] else judge.describe_failure(t)}"
                 if t else "no run from the truth")
        notes.append(f"- {label}: {tline}; not successful: {'; '.join(bad) if bad else 'none'}")
    return rows, notes


def _g(x):
    return "-" if x is None else f"{x:.10g}"


def header(args) -> str:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "qfit"],
                           capture_output=True, text=True).stdout.strip()
    import qfit

    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in
                   Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cmd = " ".join(shlex.quote(a) for a in sys.argv)
    tree = tree_hash(ROOT / "qfit", ROOT / "grammar")[:12]
    return (f"Command: `python {cmd}`\n\nqfit {qfit.__version__} at git {head}"
            f"{' (qfit/ modified)' if dirty else ''}, source digest {tree}; "
            f"{platform.node()}: {cpu}, "
            f"{os.cpu_count()} CPUs; {time.strftime('%Y-%m-%d %H:%M')}")


def report(args, family_runs, all_records, elapsed) -> str:
    rows, blocks = [], []
    for fr in family_runs:
        r, notes = judge_family(fr, all_records[fr.family.name])
        rows += r
        blocks.append("\n".join(notes))
    text = "\n\n".join([header(args), judge.table(rows), *blocks,
                        f"Wall time of this invocation: {elapsed:.0f} s."])
    return text + "\n"


# -- main ----------------------------------------------------------------------------
def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--starts", type=int, default=20, help="random starts per family")
    ap.add_argument("--tools", default="qfit,scipy", help="tools to run (the others' cached "
                    "results still count for the best-known objective and the table)")
    ap.add_argument("--qfit-args", default="", help="extra qfit options, e.g. '--start data'")
    ap.add_argument("--jobs", type=int, default=1, help="runs at the same time")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per run")
    ap.add_argument("--timeout-for", action="append", default=[], metavar="FAMILY[:TOOL]=SEC",
                    help="another timeout for one family (or one tool on it); repeatable")
    ap.add_argument("--remake-data", action="store_true",
                    help="make the synthetic data again (otherwise made once)")
    ap.add_argument("--prune", action="store_true", help="delete cached results of the "
                    "families and tools run that this invocation did not use")
    ap.add_argument("--output", default=str(HERE / "RESULTS.md"), help="'' to write nothing")
    args = ap.parse_args(argv)
    args.families = [f for f in args.families.split(",") if f]
    args.tools = [t for t in args.tools.split(",") if t]
    bad = [f for f in args.families if f not in FAMILIES] + [t for t in args.tools
                                                             if t not in TOOLS]
    if bad:
        ap.error(f"unknown family or tool: {', '.join(bad)} (families: {', '.join(FAMILIES)}; "
                 f"tools: {', '.join(TOOLS)})")
    return args


def main(argv=None):
    args = parse_args(argv)
    environment = tools.env(CACHE_DIR)
    os.environ["QFIT_CACHE_DIR"] = str(CACHE_DIR)
    runner = Runner(args, environment)
    started = time.perf_counter()
    family_runs, records = [], {}
    with ThreadPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        for name in args.families:
            family = FAMILIES[name]
            if not family.project.exists():
                print(f"[{name}] skipped: {family.project.relative_to(ROOT)} does not exist (yet)")
                continue
            fr = FamilyRun(family, args.starts, environment, args.remake_data)
            t0 = time.perf_counter()
            records[name] = run_family(runner, fr, pool)
            print(f"[{name}] done in {time.perf_counter() - t0:.0f} s", flush=True)
            family_runs.append(fr)
            if args.prune:
                prune(runner, fr)
    text = report(args, family_runs, records, time.perf_counter() - started)
    print()
    print(text)
    if args.output:
        Path(args.output).write_text("# Robustness benchmark: latest run\n\n" + text)


if __name__ == "__main__":
    main()
