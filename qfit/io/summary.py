"""The machine-readable summary ``project.yaml`` and a reader for both result
formats (``.yaml`` and our own ``.m``).

The YAML holds the same content as ``project.m`` (:mod:`qfit.io.matlab`),
with the same keys, in this order::

    format: qfit-summary-1
    project, model, version          # project file name (no folders), model spec, qfit version
    status, message, converged, iterations
    objective, chi2, n_residuals, n_estimated, dof
    variance_factor, variance_factor_applied, goodness_of_fit, confidence_level
    options: {integrator_tol, kkt_tol, levenberg, max_iter}
    params / states / delays / offsets:   # keyed by the project's name (delay/offset: the output's)
      NAME: {unit, value, init, bounds: [lo, hi], fixed, at_bound, identifiable,
             std, rel_std_percent, ci: [lo, hi]}
    outputs:
      NAME: {unit, used, n, sample_rate, weighted_l1, weighted_l1_per_sample, weighted_l2,
             weighted_l2_per_sample, unweighted_l1, ..., unweighted_l2_per_sample}
    covariance_names: [...]            # the estimated unknowns covariance/correlation refer to
    covariance: [[...], ...]
    correlation: [[...], ...]
    null_directions: [[...], ...]      # groups of unknowns the data cannot determine together

Floats are written so that they read back to the same double; ``.inf``,
``-.inf`` and ``.nan`` as YAML spells them; an undefined value
(``variance_factor`` or ``goodness_of_fit`` with no degrees of freedom) is
``null`` (``[]`` in the .m).  Nothing depends on the time or on absolute
paths, so the same fit gives a byte-identical file.

:func:`read_summary` reads either format into this structure (from a ``.m``
the struct field names are mapped back to the original names carried in
each struct's ``name``), for ``qfit diff`` and ``qfit plot``.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path

from qfit.errors import QfitError

FORMAT = "qfit-summary-1"
GROUPS = (("param", "params"), ("state", "states"), ("delay", "delays"), ("offset", "offsets"))
TOP_KEYS = ("project", "model", "version", "status", "message", "converged", "iterations",
            "objective", "chi2", "n_residuals", "n_estimated", "dof", "variance_factor",
            "variance_factor_applied", "goodness_of_fit", "confidence_level")
NORM_KEYS = ("weighted_l1", "weighted_l2", "unweighted_l1", "unweighted_l2")
MATRIX_KEYS = ("covariance", "correlation")


class SummaryError(QfitError):
    """A result file that cannot be read (exit status 2)."""


def _float(value):
    if value is None:
        return None
    return float(value)


def summary_dict(result) -> dict:
    """The summary of a :class:`qfit.fit.result.FitResult` as plain Python data."""
    from qfit.fit.result import OutputNorms

    data = {"format": FORMAT}
    for key in TOP_KEYS:
        value = getattr(result, key)
        if isinstance(value, bool) or key in ("variance_factor_applied", "converged"):
            value = bool(value)
        elif key in ("iterations", "n_residuals", "n_estimated", "dof"):
            value = int(value)
        elif key in ("project", "model", "version", "status", "message"):
            value = str(value)
        else:
            value = _float(value)
        data[key] = value
    options = {}
    for key in sorted(result.options):
        value = result.options[key]
        options[key] = value if isinstance(value, (bool, int, str)) else _float(value)
    data["options"] = options
    for kind, group in GROUPS:
        items = {}
        for e in result.estimates:
            if e.kind != kind:
                continue
            items[e.name] = {
                "unit": e.unit, "value": float(e.value), "init": float(e.init),
                "bounds": [float(e.lower), float(e.upper)], "fixed": bool(e.fixed),
                "at_bound": bool(e.at_bound), "identifiable": bool(e.identifiable),
                "std": float(e.std), "rel_std_percent": float(e.rel_std_percent),
                "ci": [float(e.ci_lower), float(e.ci_upper)]}
        data[group] = items
    outputs = {}
    for o in result.outputs:
        entry = {"unit": o.unit, "used": bool(o.used), "n": int(o.n),
                 "sample_rate": float(o.sample_rate)}
        for key in NORM_KEYS:
            value = float(getattr(o, key))
            entry[key] = value
            entry[f"{key}_per_sample"] = float(OutputNorms.per_sample(value, o.n,
                                                                      key.endswith("l2")))
        outputs[o.name] = entry
    data["outputs"] = outputs
    data["covariance_names"] = [str(n) for n in result.covariance_names]
    for key in MATRIX_KEYS:
        data[key] = [[float(v) for v in row] for row in getattr(result, key)]
    data["null_directions"] = [[str(n) for n in d] for d in result.null_directions]
    return data


def format_summary(result) -> str:
    import yaml

    header = (f"# qfit {result.version} summary: project {result.project}, model "
              f"{result.model} (same content as the .m file)\n")
    body = yaml.dump(summary_dict(result), Dumper=_dumper(), sort_keys=False, allow_unicode=True,
                     width=1 << 16)
    return header + body


@functools.lru_cache(maxsize=None)
def _dumper():
    """Built on first use (yaml is imported lazily)."""
    import yaml

    class Dumper(yaml.SafeDumper):
        """Mappings in block style, lists (vectors, matrix rows, names) in flow style."""

    def represent_list(dumper, data):
        flow = all(not isinstance(v, list) for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    def represent_dict(dumper, data):
        return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=False)

    Dumper.add_representer(list, represent_list)
    Dumper.add_representer(dict, represent_dict)
    return Dumper



def write_summary(result, path):
    from qfit.io.atomic import write_text_atomic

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
        data = parse_matlab(text, path)
    else:
        data = _parse_yaml(text, path)
    return data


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
    return data


_TOKEN = re.compile(r"""
    (?P<space>[ \t\r\n]+|%[^\n]*)
  | (?P<string>'(?:[^']|'')*')
  | (?P<number>-?(?:Inf|NaN|(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?))
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<punct>[][{}(),;=.])
""", re.VERBOSE)


def _tokens(text: str, path):
    pos = 0
    out = []
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            line = text.count("\n", 0, pos) + 1
            raise SummaryError(f"{path}:{line}: not a qfit .m result file (unexpected "
                               f"{text[pos:pos + 20]!r})")
        kind = match.lastgroup
        if kind != "space":
            out.append((kind, match.group(), text.count("\n", 0, pos) + 1))
        pos = match.end()
    out.append(("end", "", text.count("\n") + 1))
    return out


class _MParser:
    """Recursive descent over the statements qfit.io.matlab writes:
    ``qfit.a.b = VALUE;`` with strings, numbers, logicals, ``[]``, row vectors,
    matrices, ``struct()``, ``zeros(0, 0)`` and cells of strings or cells."""

    def __init__(self, text, path):
        self.tokens = _tokens(text, path)
        self.i = 0
        self.path = path

    def fail(self, what):
        kind, value, line = self.tokens[self.i]
        raise SummaryError(f"{self.path}:{line}: not a qfit .m result file ({what}, found "
                           f"{value or 'end of file'!r})")

    def peek(self):
        return self.tokens[self.i][1] if self.tokens[self.i][0] != "end" else None

    def take(self, expected=None):
        kind, value, _ = self.tokens[self.i]
        if kind == "end" or (expected is not None and value != expected):
            self.fail(f"expected {expected!r}" if expected else "unexpected end")
        self.i += 1
        return kind, value

    def statements(self):
        out = []
        while self.tokens[self.i][0] != "end":
            kind, value = self.take()
            if value != "qfit":
                self.fail("expected 'qfit'")
            path = []
            while self.peek() == ".":
                self.take(".")
                kind, value = self.take()
                if kind != "name":
                    self.fail("expected a field name")
                path.append(value)
            self.take("=")
            value = self.value()
            self.take(";")
            out.append((path, value))
        return out

    def value(self):
        kind, token = self.take()
        if kind == "string":
            return token[1:-1].replace("''", "'")
        if kind == "number":
            return float(token)
        if kind == "name":
            if token in ("true", "false"):
                return token == "true"
            if token == "struct":
                self.take("(")
                self.take(")")
                return {}
            if token == "zeros":
                self.take("(")
                self.value()
                self.take(",")
                self.value()
                self.take(")")
                return [[]]
            self.i -= 1
            self.fail("unknown value")
        if token == "[":
            rows, row = [], []
            while self.peek() != "]":
                if self.peek() == ";":
                    self.take(";")
                    rows.append(row)
                    row = []
                    continue
                if row and self.peek() == ",":
                    self.take(",")
                row.append(self.value())
            self.take("]")
            if row or rows:
                rows.append(row)
            return rows  # list of rows; [] is an empty list
        if token == "{":
            items = []
            while self.peek() != "}":
                if items:
                    self.take(",")
                items.append(self.value())
            self.take("}")
            return {"__cell__": items}
        self.i -= 1
        self.fail("unexpected token")


def _uncell(value):
    if isinstance(value, dict) and "__cell__" in value:
        return [_uncell(v) for v in value["__cell__"]]
    return value


def parse_matlab(text: str, path="<string>") -> dict:
    """Our own ``.m`` result format (:mod:`qfit.io.matlab`) into the summary structure."""
    root: dict = {}
    statements = _MParser(text, path).statements()
    if not statements:
        raise SummaryError(f"{path}: not a qfit .m result file (no 'qfit.' assignments)")
    for keys, value in statements:
        if not keys:  # qfit = struct();
            continue
        node = root
        for key in keys[:-1]:
            child = node.get(key)
            if not isinstance(child, dict):
                child = node[key] = {}
            node = child
        leaf = keys[-1]
        if isinstance(value, list):  # bracketed: a list of rows
            if keys[-1] in MATRIX_KEYS and len(keys) == 1:
                value = [] if value == [[]] else value
            elif not value:
                value = None  # [] stands for an undefined value
            elif len(value) == 1:
                value = value[0]
        value = _uncell(value)
        if isinstance(node.get(leaf), dict) and isinstance(value, dict) and not value:
            continue  # struct() placeholder after fields were set
        node[leaf] = value
    missing = [k for k in ("status", "params", "outputs") if k not in root]
    if missing:
        raise SummaryError(f"{path}: not a qfit .m result file (no {', '.join(missing)})")
    data = {"format": FORMAT}
    for key in TOP_KEYS:
        if key in root:
            data[key] = root[key]
    for key in ("iterations", "n_residuals", "n_estimated", "dof"):
        if isinstance(data.get(key), float) and data[key].is_integer():
            data[key] = int(data[key])
    data["options"] = {k: root.get("options", {})[k] for k in sorted(root.get("options", {}))}
    for _, group in GROUPS:
        data[group] = _by_name(root.get(group, {}))
    data["outputs"] = _by_name(root.get("outputs", {}))
    for entry in data["outputs"].values():
        if isinstance(entry.get("n"), float) and entry["n"].is_integer():
            entry["n"] = int(entry["n"])
    names = root.get("covariance_names", [])
    data["covariance_names"] = [names] if isinstance(names, str) else list(names or [])
    for key in MATRIX_KEYS:
        data[key] = root.get(key) or []
    nulls = root.get("null_directions") or []
    data["null_directions"] = [[d] if isinstance(d, str) else list(d) for d in nulls]
    return data


def _by_name(group) -> dict:
    if not isinstance(group, dict):
        return {}
    out = {}
    for field, entry in group.items():
        if not isinstance(entry, dict):
            continue
        entry = dict(entry)
        name = entry.pop("name", field)
        out[name] = entry
    return out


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

    from qfit.fit.result import Estimate, FitResult, OutputNorms

    def num(value, default=math.nan):
        return default if value is None else float(value)

    estimates = []
    for kind, group in GROUPS:
        for name, e in (data.get(group) or {}).items():
            bounds = e.get("bounds") or [math.nan, math.nan]
            ci = e.get("ci") or [math.nan, math.nan]
            estimates.append(Estimate(
                kind=kind, name=name, unit=str(e.get("unit", "-")), value=num(e.get("value")),
                init=num(e.get("init")), lower=num(bounds[0]), upper=num(bounds[1]),
                fixed=bool(e.get("fixed", True)), at_bound=bool(e.get("at_bound", False)),
                identifiable=bool(e.get("identifiable", True)), std=num(e.get("std"), 0.0),
                rel_std_percent=num(e.get("rel_std_percent"), 0.0), ci_lower=num(ci[0]),
                ci_upper=num(ci[1])))
    outputs = tuple(OutputNorms(
        name=name, unit=str(o.get("unit", "-")), used=bool(o.get("used", True)),
        n=int(o.get("n", 0)), sample_rate=num(o.get("sample_rate")),
        weighted_l1=num(o.get("weighted_l1")), weighted_l2=num(o.get("weighted_l2")),
        unweighted_l1=num(o.get("unweighted_l1")), unweighted_l2=num(o.get("unweighted_l2")))
        for name, o in (data.get("outputs") or {}).items())
    names = tuple(data.get("covariance_names") or ())
    n = len(names)

    def matrix(key):
        rows = data.get(key) or []
        array = np.array([[num(v) for v in row] for row in rows], dtype=float)
        return array.reshape(n, n) if array.size == n * n else np.full((n, n), np.nan)

    return FitResult(
        project=str(data.get("project", "")), model=str(data.get("model", "")),
        version=str(data.get("version", "")), status=str(data.get("status", "")),
        message=str(data.get("message", "")), converged=bool(data.get("converged", False)),
        iterations=int(num(data.get("iterations"), 0)), objective=num(data.get("objective")),
        chi2=num(data.get("chi2")), n_residuals=int(num(data.get("n_residuals"), 0)),
        n_estimated=int(num(data.get("n_estimated"), 0)), dof=int(num(data.get("dof"), 0)),
        variance_factor=data.get("variance_factor"),
        variance_factor_applied=bool(data.get("variance_factor_applied", False)),
        goodness_of_fit=data.get("goodness_of_fit"),
        confidence_level=num(data.get("confidence_level")), estimates=tuple(estimates),
        covariance_names=names, covariance=matrix("covariance"),
        correlation=matrix("correlation"),
        null_directions=tuple(tuple(d) for d in data.get("null_directions") or ()),
        outputs=outputs, trajectory=trajectory, history=(),
        options=dict(data.get("options") or {}))
