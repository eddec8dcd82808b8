"""The summary of a fit result: the one schema of both result files,
``project.yaml`` (here) and ``project.m`` (:mod:`qfit.io.matlab`).

:func:`summary_dict` turns a :class:`qfit.fit.result.FitResult` into plain
data with these keys, in this order; it and :func:`result_from_summary`, its
inverse for ``qfit plot``, walk the field tables below, the only list of the
fields a result file holds::

    project, model, version          # project file name (no folders), model spec, qfit version
    status, message, converged, iterations
    warnings: [...]                  # qfit.fit.checks; empty when the fit looks right
    objective, objective_continuous, chi2, n_residuals, n_estimated, dof
    variance_factor, variance_factor_applied, goodness_of_fit, confidence_level
    options: {integrator_tol, kkt_tol, levenberg, max_iter, ...}   # sorted
    integrator: {method, steps: {rkf45, rodas}}   # the stepper and the accepted steps
                                       # per method of the last linearization
    params / states / delays / offsets:  # keyed by the project's name (delay/offset: the output's)
      NAME: {unit, value, init, bounds: [lo, hi], fixed, at_bound, identifiable,
             std, rel_std_percent, ci: [lo, hi]}
    outputs:
      NAME: {unit, used, n, sample_rate, weighted_l1, weighted_l1_per_sample, weighted_l2,
             weighted_l2_per_sample, unweighted_l1, ..., unweighted_l2_per_sample}
    covariance_names: [...]            # the estimated unknowns covariance/correlation refer to
    covariance: [[...], ...]
    correlation: [[...], ...]
    null_directions: [[...], ...]      # groups of unknowns the data cannot determine together
    multistart: {n_starts, seed, best_start, converged, not_converged, failed, labels,
                 optima: {optimum_1: {objective, frequency, starts, values}, ...}}
                                       # only in the best fit of a multistart
                                       # (qfit.analysis.multistart)

The YAML file is a comment line, ``format: qfit-summary-1``, the ``run_id``
of its result set (:mod:`qfit.io.resultset`; absent in files of earlier
versions, and when the file is written on its own), then these keys
(:mod:`qfit.io.yamlfile`: floats read back to the same double, ``.inf``,
``-.inf``, ``.nan``).  An undefined value (``variance_factor`` or
``goodness_of_fit`` with no degrees of freedom) is ``null`` (``[]`` in the
.m).  Nothing depends on the time or on absolute paths, so the same fit
gives a byte-identical file.

:func:`read_summary` reads either file into this structure, for ``qfit
diff`` and ``qfit plot``.
"""

from __future__ import annotations

import math
from pathlib import Path

from qfit.errors import QfitError
from qfit.fit.unknowns import KINDS
from qfit.io.numbers import Matrix
from qfit.io.yamlfile import Lines

FORMAT = "qfit-summary-1"
GROUPS = tuple((kind, f"{kind}s") for kind in KINDS)   # the files' keys: params, states, ...
NORM_KEYS = ("weighted_l1", "weighted_l2", "unweighted_l1", "unweighted_l2")


def _number(value):
    """A float; None (undefined) stays None."""
    return None if value is None else float(value)


# The fields: (key, type, value read when a file lacks it).  A key names the
# FitResult (Unknown, OutputNorms) attribute it holds, except the pairs in
# PAIRS, which hold two attributes as [lo, hi].
TOP = (("project", str, ""), ("model", str, ""), ("version", str, ""), ("status", str, ""),
       ("message", str, ""), ("converged", bool, False), ("iterations", int, 0),
       ("objective", _number, math.nan), ("objective_continuous", _number, math.nan),
       ("chi2", _number, math.nan),
       ("n_residuals", int, 0), ("n_estimated", int, 0), ("dof", int, 0),
       ("variance_factor", _number, None), ("variance_factor_applied", bool, False),
       ("goodness_of_fit", _number, None), ("confidence_level", _number, math.nan))
UNKNOWN = (("unit", str, "-"), ("value", _number, math.nan), ("init", _number, math.nan),
           ("bounds", _number, math.nan), ("fixed", bool, True), ("at_bound", bool, False),
           ("identifiable", bool, True), ("std", _number, math.nan),
           ("rel_std_percent", _number, math.nan), ("ci", _number, math.nan))
OUTPUT = (("unit", str, "-"), ("used", bool, True), ("n", int, 0),
          ("sample_rate", _number, math.nan))
NORMS = tuple((key, _number, math.nan) for key in NORM_KEYS)   # each with KEY_per_sample
PAIRS = {"bounds": ("lower", "upper"), "ci": ("ci_lower", "ci_upper")}
#: keys result files of earlier versions lack (read with their defaults; ``run_id``,
#: qfit.io.runid, is not a field of the result and never required)
ADDED_KEYS = ("objective_continuous", "warnings")


class SummaryError(QfitError):
    """A result file that cannot be read (exit status 2)."""


def _fields(obj, table) -> dict:
    out = {}
    for key, kind, _ in table:
        values = [kind(getattr(obj, name)) for name in PAIRS.get(key, (key,))]
        out[key] = values if key in PAIRS else values[0]
    return out


def _attributes(entry: dict, table) -> dict:
    out = {}
    for key, kind, default in table:
        value = entry.get(key)
        names = PAIRS.get(key, (key,))
        values = [None] * len(names) if value is None else value if key in PAIRS else [value]
        if len(values) != len(names):
            raise ValueError(f"{key} must be [lo, hi], got {value!r}")
        out.update((n, default if v is None else kind(v)) for n, v in zip(names, values))
    return out


def summary_dict(result) -> dict:
    """The summary of a :class:`qfit.fit.result.FitResult` as plain Python data."""
    from qfit.fit.result import OutputNorms

    top = _fields(result, TOP)
    data = {}
    for key, value in top.items():
        data[key] = value
        if key == "iterations":
            data["warnings"] = Lines(str(w) for w in result.warnings)
    data["options"] = {key: value if isinstance(value, (bool, int, str)) else _number(value)
                       for key, value in sorted(result.options.items())}
    if result.integrator is not None:
        data["integrator"] = {"method": str(result.integrator["method"]),
                              "steps": {str(k): int(v)
                                        for k, v in result.integrator["steps"].items()}}
    for kind, group in GROUPS:
        data[group] = {e.name: _fields(e, UNKNOWN) for e in result.unknowns if e.kind == kind}
    data["outputs"] = {}
    for o in result.outputs:
        entry = data["outputs"][o.name] = _fields(o, OUTPUT)
        for key in NORM_KEYS:
            entry[key] = value = float(getattr(o, key))
            entry[f"{key}_per_sample"] = float(OutputNorms.per_sample(value, o.n,
                                                                      key.endswith("l2")))
    data["covariance_names"] = [str(n) for n in result.covariance_names]
    for key in ("covariance", "correlation"):
        data[key] = Matrix([float(v) for v in row] for row in getattr(result, key))
    data["null_directions"] = [[str(n) for n in d] for d in result.null_directions]
    if result.multistart is not None:
        data["multistart"] = result.multistart
    return data


def format_summary(result) -> str:
    from qfit.io.yamlfile import format_yaml

    data = summary_dict(result)
    header = (f"qfit {data['version']} summary: project {data['project']}, model "
              f"{data['model']} (same content as the .m file)")
    return format_yaml(header, {"format": FORMAT, **data})


def write_summary(result, path):
    from qfit.atomic import write_text_atomic

    return write_text_atomic(path, format_summary(result))


# ----------------------------------------------------------------------------- reading

def read_summary(path) -> dict:
    """A result file, ``.yaml`` or ``.m``, as the structure in the module doc.
    Raises :class:`SummaryError` for a missing, unreadable or foreign file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SummaryError(f"{path}: result file not found") from None
    except IsADirectoryError:
        raise SummaryError(f"{path}: is a directory, not a result file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SummaryError(f"{path}: cannot read result file: {exc}") from None
    if path.suffix == ".m" or (path.suffix not in (".yaml", ".yml")
                               and text.lstrip().startswith("%")):
        return _parse_matlab(text, path)
    return _parse_yaml(text, path)


def _parse_yaml(text: str, path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise SummaryError(f"{path}{where}: not a qfit result file (not valid YAML: "
                           f"{getattr(exc, 'problem', None) or exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SummaryError(f"{path}: not a qfit result summary (no 'format: {FORMAT}')")
    del data["format"]
    return data


def _parse_matlab(text: str, path) -> dict:
    from qfit.io.mstruct import StructSyntaxError, parse_struct

    try:
        data = parse_struct(text, path)
    except StructSyntaxError as exc:
        raise SummaryError(str(exc)) from None
    required = [key for key, _, _ in TOP if key not in ADDED_KEYS] + \
        [group for _, group in GROUPS] + ["outputs"]
    missing = [key for key in required if key not in data]
    if missing:
        named = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
        raise SummaryError(f"{path}: not a qfit .m result file (no {named})")
    return data


# ----------------------------------------------------------------------------- back to a result

def result_from_summary(data: dict, trajectory=None, path=""):
    """A :class:`qfit.fit.result.FitResult` rebuilt from a summary (no history,
    nodes or restart data), for the plots.  A value of the wrong type is a
    :class:`SummaryError`, not a crash."""
    try:
        return _result_from_summary(data, trajectory)
    except (TypeError, ValueError, AttributeError, IndexError, KeyError) as exc:
        raise SummaryError(f"{path or 'result file'}: not a qfit result file (a value of the "
                           f"wrong type: {exc})") from None


def _result_from_summary(data: dict, trajectory=None):
    import numpy as np

    from qfit.fit.result import FitResult, OutputNorms, Unknown

    unknowns = tuple(Unknown(kind=kind, name=name, **_attributes(entry, UNKNOWN))
                     for kind, group in GROUPS for name, entry in (data.get(group) or {}).items())
    outputs = tuple(OutputNorms(name=name, **_attributes(entry, OUTPUT + NORMS))
                    for name, entry in (data.get("outputs") or {}).items())
    names = tuple(data.get("covariance_names") or ())
    n = len(names)

    def matrix(key):
        rows = data.get(key) or []
        array = np.array([[math.nan if v is None else float(v) for v in row] for row in rows],
                         dtype=float)
        return array.reshape(n, n) if array.size == n * n else np.full((n, n), np.nan)

    return FitResult(
        **_attributes(data, TOP), unknowns=unknowns, covariance_names=names,
        covariance=matrix("covariance"), correlation=matrix("correlation"),
        null_directions=tuple(tuple(d) for d in data.get("null_directions") or ()),
        warnings=tuple(str(w) for w in data.get("warnings") or ()), outputs=outputs,
        trajectory=trajectory, history=(),
        options=dict(data.get("options") or {}), multistart=data.get("multistart"),
        integrator=data.get("integrator"))
