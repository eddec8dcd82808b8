"""The results file ``project.m`` (seed A.4.1): a MATLAB/Octave script that
builds one struct, ``qfit``.

``run('project.m')`` (or ``source`` in Octave) defines ``qfit`` with:
project, model, version, status, message, converged, iterations, objective
(1/2 ||r||^2), chi2 (||r||^2), n_residuals, n_estimated, dof,
variance_factor, variance_factor_applied, goodness_of_fit (Q),
confidence_level, options; ``params``, ``states``, ``delays``, ``offsets``:
one struct per name with value, init, bounds, fixed, at_bound,
identifiable, std, rel_std_percent, ci (confidence interval [lo hi]) and
unit; ``outputs``: residual norms per output; ``covariance``,
``correlation`` and ``covariance_names`` (the estimated unknowns they refer
to); ``null_directions`` (unknowns the data cannot determine).

Field names are the project's names with characters MATLAB does not allow
replaced by ``_``; each struct also carries the original ``name``.
"""

from __future__ import annotations

import re

from qfit.fit.result import FitResult, OutputNorms
from qfit.atomic import write_text_atomic
from qfit.io.numbers import matlab_number as num


def field_name(name: str) -> str:
    clean = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not clean or not clean[0].isalpha():
        clean = "x_" + clean
    return clean[:63]


def unique_field_names(names) -> list[str]:
    """MATLAB field names for ``names``, made distinct with _2, _3 ... where
    two names clean to the same field (``a-b`` and ``a_b``)."""
    used, out = set(), []
    for name in names:
        base = field_name(name)
        candidate, n = base, 1
        while candidate in used:
            n += 1
            candidate = f"{base[:60]}_{n}"
        used.add(candidate)
        out.append(candidate)
    return out


def string(text: str) -> str:
    return "'" + str(text).replace("'", "''") + "'"


def matrix(rows) -> str:
    rows = [list(r) for r in rows]
    if not rows or not rows[0]:
        return "zeros(0, 0)"
    body = ";\n    ".join(", ".join(num(v) for v in row) for row in rows)
    return f"[\n    {body}\n]"


def cell(items) -> str:
    return "{" + ", ".join(string(i) for i in items) + "}"


def format_matlab(result: FitResult) -> str:
    lines = [f"% qfit {result.version} results: project {result.project}, model {result.model}",
             "% Load with run('<this file>') in MATLAB or source('<this file>') in Octave.",
             "qfit = struct();"]

    def put(path, value):
        lines.append(f"qfit.{path} = {value};")

    put("project", string(result.project))
    put("model", string(result.model))
    put("version", string(result.version))
    put("status", string(result.status))
    put("message", string(result.message))
    put("converged", num(bool(result.converged)))
    for key in ("iterations", "objective", "chi2", "n_residuals", "n_estimated", "dof",
                "variance_factor"):
        put(key, num(getattr(result, key)))
    put("variance_factor_applied", num(bool(result.variance_factor_applied)))
    put("goodness_of_fit", num(result.goodness_of_fit))
    put("confidence_level", num(result.confidence_level))
    for key in sorted(result.options):
        put(f"options.{field_name(key)}", num(result.options[key]))

    groups = {"param": "params", "state": "states", "delay": "delays", "offset": "offsets"}
    for kind in ("param", "state", "delay", "offset"):
        items = [e for e in result.unknowns if e.kind == kind]
        if not items:
            put(groups[kind], "struct()")
        for e, field in zip(items, unique_field_names(e.name for e in items)):
            base = f"{groups[kind]}.{field}"
            put(f"{base}.name", string(e.name))
            put(f"{base}.unit", string(e.unit))
            put(f"{base}.value", num(e.value))
            put(f"{base}.init", num(e.init))
            put(f"{base}.bounds", f"[{num(e.lower)}, {num(e.upper)}]")
            put(f"{base}.fixed", num(bool(e.fixed)))
            put(f"{base}.at_bound", num(bool(e.at_bound)))
            put(f"{base}.identifiable", num(bool(e.identifiable)))
            put(f"{base}.std", num(e.std))
            put(f"{base}.rel_std_percent", num(e.rel_std_percent))
            put(f"{base}.ci", f"[{num(e.ci_lower)}, {num(e.ci_upper)}]")

    if not result.outputs:
        put("outputs", "struct()")
    for o, field in zip(result.outputs, unique_field_names(o.name for o in result.outputs)):
        base = f"outputs.{field}"
        put(f"{base}.name", string(o.name))
        put(f"{base}.unit", string(o.unit))
        put(f"{base}.used", num(bool(o.used)))
        put(f"{base}.n", num(o.n))
        put(f"{base}.sample_rate", num(o.sample_rate))
        for key in ("weighted_l1", "weighted_l2", "unweighted_l1", "unweighted_l2"):
            value = getattr(o, key)
            put(f"{base}.{key}", num(value))
            put(f"{base}.{key}_per_sample",
                num(OutputNorms.per_sample(value, o.n, key.endswith("l2"))))

    put("covariance_names", cell(result.covariance_names))
    lines.append(f"qfit.covariance = {matrix(result.covariance)};")
    lines.append(f"qfit.correlation = {matrix(result.correlation)};")
    put("null_directions", "{" + ", ".join(cell(d) for d in result.null_directions) + "}")
    return "\n".join(lines) + "\n"


def write_matlab(result: FitResult, path):
    return write_text_atomic(path, format_matlab(result))
