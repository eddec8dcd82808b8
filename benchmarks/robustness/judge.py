"""Judging the runs and the tables.

Every run's final estimate is re-evaluated by the one reference evaluator
(reference.py), giving F = 1/2 |r|^2 of the continuous trajectory.  Per
family, F* = the least F of all runs of both tools, the fits started at the
truth included.  A run from a random start

* **succeeds** when F - F* <= max(1e-6 F*, 1e-9);
* is **within 1 sigma** when F - F* <= beta^2 / 2 with beta^2 = 2 F* / (n_r -
  n_est), the variance factor at F*: the estimate is less than one
  (variance-factor scaled) standard deviation from the best point along the
  best-determined direction; success is far stricter on large problems;
* **crashed**: qfit exit 1 (or any other exit than 0, 3, 4) or "internal
  error" or a Python traceback on stderr; scipy: non-zero exit or no result;
* **timed out**: killed after the run timeout (a failure, not a crash);
* makes a **false claim**: qfit exit 0, status converged, no warnings (the
  result's ``warnings`` list, missing = none) and no success; for scipy,
  least_squares reported ``success`` and no success (scipy has no warnings).
"""

from __future__ import annotations

import math
import statistics
from collections import Counter

REL = 1e-6
FLOOR = 1e-9


def reference_of(record) -> float | None:
    value = (record.get("reference") or {}).get("objective")
    return None if value is None or not math.isfinite(value) else value


def best_known(records) -> tuple[float | None, str]:
    best, where = None, ""
    for rec in records:
        f = reference_of(rec)
        if f is not None and (best is None or f < best):
            best, where = f, f"{rec['tool_label']} {rec['start']}"
    return best, where


def crashed(rec) -> bool:
    run = rec["run"]
    if run.get("timeout"):
        return False
    if rec["tool"] == "scipy":
        return run.get("exit") != 0 or "values" not in run
    err = run.get("stderr") or ""
    return (run.get("exit") not in (0, 3, 4) or "internal error" in err.lower()
            or "Traceback (most recent call last)" in err)


def claims_success(rec) -> bool:
    run = rec["run"]
    if run.get("timeout") or run.get("exit") != 0:
        return False
    if rec["tool"] == "scipy":
        return bool(run.get("converged"))
    return run.get("status") == "converged" and not run.get("warnings")


def verdict(rec, best: float | None, half_beta2: float) -> dict:
    f = reference_of(rec)
    gap = None if f is None or best is None else f - best
    success = gap is not None and gap <= max(REL * best, FLOOR)
    return dict(start=rec["start"], F=f, gap=gap, success=success,
                near=gap is not None and gap <= max(half_beta2, REL * best, FLOOR),
                crash=crashed(rec), timeout=bool(rec["run"].get("timeout")),
                false_claim=claims_success(rec) and not success,
                iterations=rec["run"].get("iterations"), wall=rec["run"].get("wall"),
                exit="timeout" if rec["run"].get("timeout") else rec["run"].get("exit"),
                status=rec["run"].get("status"), warnings=rec["run"].get("warnings") or [])


def summarise(verdicts) -> dict:
    finished = [v for v in verdicts if not v["timeout"] and not v["crash"]]
    its = [v["iterations"] for v in finished if v["iterations"] is not None]
    walls = [v["wall"] for v in finished if v["wall"] is not None]
    return dict(n=len(verdicts), success=sum(v["success"] for v in verdicts),
                near=sum(v["near"] for v in verdicts), crashes=sum(v["crash"] for v in verdicts),
                false_claims=sum(v["false_claim"] for v in verdicts),
                timeouts=sum(v["timeout"] for v in verdicts),
                iterations=statistics.median(its) if its else None,
                wall=statistics.median(walls) if walls else None,
                total_wall=sum(v["wall"] or 0.0 for v in verdicts),
                exits=Counter(str(v["exit"]) for v in verdicts),
                statuses=Counter("timeout" if v["timeout"] else str(v["status"])
                                 for v in verdicts))


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def _histogram(counter) -> str:
    return " ".join(f"{k}:{n}" for k, n in sorted(counter.items()))


def table(rows) -> str:
    """rows: (family, tool label, summary); the markdown table."""
    head = ("| family | tool | starts | success | within 1σ | median iterations | median wall s "
            "| total wall s | crashes | false claims | timeouts | exit codes (qfit) / status "
            "(scipy) |")
    lines = [head, "|" + "---|" * 12]
    totals = {}
    for family, tool, s in rows:
        hist = s["exits"] if not tool.startswith("scipy") else s["statuses"]
        lines.append(f"| {family} | {tool} | {s['n']} | {s['success']}/{s['n']} | "
                     f"{s['near']}/{s['n']} | {_fmt(s['iterations'], 'g')} | "
                     f"{_fmt(s['wall'], '.2f')} | {s['total_wall']:.0f} | {s['crashes']} | "
                     f"{s['false_claims']} | {s['timeouts']} | {_histogram(hist)} |")
        t = totals.setdefault(tool, Counter())
        for key in ("n", "success", "near", "crashes", "false_claims", "timeouts"):
            t[key] += s[key]
        t["total_wall"] += s["total_wall"]
    for tool, t in totals.items():
        pct = 100.0 * t["success"] / t["n"] if t["n"] else 0.0
        lines.append(f"| **all** | {tool} | {t['n']} | {t['success']}/{t['n']} ({pct:.0f} %) | "
                     f"{t['near']}/{t['n']} | | | {t['total_wall']:.0f} | {t['crashes']} | "
                     f"{t['false_claims']} | {t['timeouts']} | |")
    return "\n".join(lines)


def describe_failure(v) -> str:
    if v["timeout"]:
        return f"{v['start']} timeout"
    what = f"exit {v['exit']}"
    if isinstance(v["status"], int):
        what += f", least_squares status {v['status']}"
    elif v["status"] not in (None, "converged"):
        what += f" {v['status']}"
    if v["crash"]:
        what = "crash, " + what
    if v["F"] is None:
        return f"{v['start']} {what}, no estimate"
    gap = f"ΔF {v['gap']:+.2g}" if v["gap"] is not None else ""
    claim = ", FALSE CLAIM" if v["false_claim"] else ""
    warn = f", {len(v['warnings'])} warning(s)" if v["warnings"] else ""
    return f"{v['start']} {what}, {gap}{warn}{claim}"
