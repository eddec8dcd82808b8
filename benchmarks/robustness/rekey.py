"""Adopt cached results under the current cache keys, without rerunning.

    python benchmarks/robustness/rekey.py --families gasoil,lotka --tools scipy [--starts 20]
    python benchmarks/robustness/rekey.py ... --dry-run
    python benchmarks/robustness/rekey.py --families powertrain --unchecked

For every family, tool and start: if no result with the current key exists
but exactly one result for that family, tool and start does, it is rewritten
under the current key (its old key kept as ``adopted_from``), and every
result's reference objective is relabelled with the current reference key.

This asserts that what changed since those results were made does not
matter for them -- e.g. how the key is computed, or code of another model.
It is the user's judgement.  Only a result that records its inputs is
checked: it is not adopted when its start, data, model or spec (residual
samples, weights, bounds) differ from the current ones (``--unchecked``
adopts it anyway: for runs whose outcome cannot depend on them, such as
runs that timed out before their first iteration).  Older results made
from different inputs must be deleted first so they are not adopted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import run  # noqa: E402
import tools  # noqa: E402


#: inputs that must be unchanged for a result to be adopted (checked where
#: the result records them: results made before the records had ``inputs``
#: cannot be checked)
SAME = ("start", "data", "model", "spec")


def adopt(runner, fr, tool, start, dry_run, unchecked=False) -> str | None:
    current = runner.cache_path(fr, tool, start)
    if current.exists():
        path = current
    else:
        others = sorted((run.RESULTS / fr.family.name / tool).glob(f"{start}-*.json"))
        if len(others) != 1:
            return f"{start}: {len(others)} older results, none adopted" if others else None
        path = others[0]
    rec = json.loads(path.read_text())
    now = runner.inputs(fr, tool, start)
    changed = [k for k in SAME if k in now and k in rec.get("inputs", {})
               and rec["inputs"][k] != now[k]]
    if path != current and changed and not unchecked:
        return f"{start}: {path.name} not adopted, its {', '.join(changed)} changed"
    if path != current:
        rec["adopted_from"] = rec.get("key")
        rec["key"] = runner.key(fr, tool, start)
        rec["inputs"] = runner.inputs(fr, tool, start)
    ref = rec.get("reference") or {}
    values = rec["run"].get("values")
    ref_key = run.sha(fr.reference_hash, json.dumps(values, sort_keys=True))
    if path == current and ref.get("key") == ref_key:
        return None
    rec["reference"] = dict(ref, key=ref_key)
    if not dry_run:
        current.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
        if path != current:
            path.unlink()
    return f"{start}: {path.name} -> {current.name}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", required=True)
    ap.add_argument("--tools", default="scipy")
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--qfit-args", default="")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--unchecked", action="store_true",
                    help="adopt even when the recorded inputs differ (e.g. timeouts)")
    args = ap.parse_args(argv)
    opts = run.parse_args(["--families", args.families, "--tools", args.tools,
                           "--qfit-args", args.qfit_args])
    environment = tools.env(run.CACHE_DIR)
    os.environ["QFIT_CACHE_DIR"] = str(run.CACHE_DIR)
    runner = run.Runner(opts, environment)
    for name in opts.families:
        fr = run.FamilyRun(run.FAMILIES[name], args.starts, environment, remake=False)
        for tool in opts.tools:
            for start in fr.starts:
                note = adopt(runner, fr, tool, start, args.dry_run, args.unchecked)
                if note:
                    print(f"[{name}] {tool} {note}")


if __name__ == "__main__":
    main()
