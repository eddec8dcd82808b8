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

Writing does not import yaml: :func:`dump_yaml` is PyYAML's emitter ported
for this document and writes the same bytes (reading still uses yaml).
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
        for e in result.unknowns:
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
    header = (f"# qfit {result.version} summary: project {result.project}, model "
              f"{result.model} (same content as the .m file)\n")
    return header + dump_yaml(summary_dict(result))


# ----------------------------------------------------------------------------- writing YAML

# dump_yaml: PyYAML's emitter, ported for this document (why: its docstring).

_WIDTH = 1 << 16
_BREAKS = "\n\x85\u2028\u2029"
_SPACES_BREAKS = "\0 \t\r\n\x85\u2028\u2029"
_ESCAPES = {"\0": "0", "\x07": "a", "\x08": "b", "\x09": "t", "\x0A": "n", "\x0B": "v",
            "\x0C": "f", "\x0D": "r", "\x1B": "e", "\"": "\"", "\\": "\\", "\x85": "N",
            "\xA0": "_", "\u2028": "L", "\u2029": "P"}

# yaml.resolver.Resolver's implicit resolvers: a string one of them matches
# would read back as something else (a bool, a number, null, ...), so it is
# quoted.  PyYAML tries only the resolvers registered for the first character
# and its patterns end in ``$``, which also matches before a final newline.
# bool, null (whose empty alternative is tried only for ''), merge ('<<'),
# value ('=') and yaml ('!', '&', '*') match fixed words:
_WORDS = frozenset("yes Yes YES no No NO true True TRUE false False FALSE on On ON off Off OFF "
                   "~ null Null NULL << = ! & *".split()) | {""}
# float, int and timestamp (registered for '-+.' and digits), verbatim;
# compiled on first use (compiling costs about a millisecond).
_NUMBER_PATTERNS = (
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+][0-9]+)?
                    |\.[0-9][0-9_]*(?:[eE][-+][0-9]+)?
                    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""",
    r"""^(?:[-+]?0b[0-1_]+
                    |[-+]?0[0-7_]+
                    |[-+]?(?:0|[1-9][0-9_]*)
                    |[-+]?0x[0-9a-fA-F_]+
                    |[-+]?[1-9][0-9_]*(?::[0-5]?[0-9])+)$""",
    r"""^(?:[0-9][0-9][0-9][0-9]-[0-9][0-9]-[0-9][0-9]
                    |[0-9][0-9][0-9][0-9] -[0-9][0-9]? -[0-9][0-9]?
                     (?:[Tt]|[ \t]+)[0-9][0-9]?
                     :[0-9][0-9] :[0-9][0-9] (?:\.[0-9]*)?
                     (?:[ \t]*(?:Z|[-+][0-9][0-9]?(?::[0-9][0-9])?))?)$""")
_DIGITS_AND_DOTS = re.compile(r"[0-9.]+")


@functools.lru_cache(maxsize=None)
def _number_pattern():
    return re.compile("|".join(_NUMBER_PATTERNS), re.X)


def _resolves_to_other_tag(text: str) -> bool:
    """Whether PyYAML's Resolver reads ``text``, written plain, as anything
    but a str (then the representer's implicit[0] is False and the plain
    style is out)."""
    if text in _WORDS or (text[-1:] == "\n" and text != "\n" and text[:-1] in _WORDS):
        return True
    if not text or text[0] not in "-+0123456789.":
        return False
    if _DIGITS_AND_DOTS.fullmatch(text):
        # what the three patterns say of digits and dots only (a version
        # like 0.1.0): one dot with a digit before or after it is a float,
        # no dot an int (decimal, or octal after a leading 0)
        dots = text.count(".")
        if dots == 0:
            return text[0] != "0" or not text.strip("01234567")
        return dots == 1 and (text[0] != "." or len(text) > 1)
    return _number_pattern().match(text) is not None


# A string of only these characters, not starting with '-' or '.', has no
# indicator, blank, break or special character: every style is allowed, only
# the resolvers can force quotes (the fast path of _analyze; everything else
# takes the ported loop).
_PLAIN_SAFE = re.compile(r"[A-Za-z0-9_/()+^$.\-]+")

# tag lengths as the emitter's check_simple_key counts them ('!!str', ...)
_TAG_LENGTH = {str: 5, bool: 6, int: 5, float: 7, type(None): 6}


def _float_text(value: float) -> str:
    """SafeRepresenter.represent_float."""
    if value != value:
        return ".nan"
    if value == math.inf:
        return ".inf"
    if value == -math.inf:
        return "-.inf"
    text = repr(value).lower()
    if "." not in text and "e" in text:
        text = text.replace("e", ".0e", 1)
    return text


def _scalar_text(value) -> str:
    kind = type(value)
    if kind is str:
        return value
    if kind is float:
        return _float_text(value)
    if kind is bool:
        return "true" if value else "false"
    if kind is int:
        return str(value)
    if value is None:
        return "null"
    raise TypeError(f"cannot write a {kind.__name__} to the YAML summary: {value!r}")


class _Analysis:
    """yaml.emitter.ScalarAnalysis, with ``implicit`` (the representer's
    implicit[0]: the plain text reads back as the value's own type)."""

    __slots__ = ("empty", "multiline", "flow_plain", "block_plain", "single_quoted", "implicit")

    def __init__(self, empty, multiline, flow_plain, block_plain, single_quoted, implicit):
        self.empty = empty
        self.multiline = multiline
        self.flow_plain = flow_plain
        self.block_plain = block_plain
        self.single_quoted = single_quoted
        self.implicit = implicit


_NUMBER_ANALYSIS = _Analysis(False, False, True, True, True, True)


def _analyze(scalar: str, is_str: bool) -> _Analysis:
    """Emitter.analyze_scalar (allow_unicode=True), line by line."""
    if not is_str:
        # null, true/false, str(int) and represent_float's texts: plain
        # everywhere and resolved back to their own tags
        return _NUMBER_ANALYSIS
    implicit = not _resolves_to_other_tag(scalar)
    if not scalar:
        return _Analysis(True, False, False, True, True, implicit)
    if _PLAIN_SAFE.fullmatch(scalar) and scalar[0] not in "-.":
        return _Analysis(False, False, True, True, True, implicit)

    block_indicators = flow_indicators = line_breaks = special_characters = False
    leading_space = leading_break = trailing_space = trailing_break = False
    break_space = space_break = False
    if scalar.startswith("---") or scalar.startswith("..."):
        block_indicators = flow_indicators = True
    preceded_by_whitespace = True
    followed_by_whitespace = len(scalar) == 1 or scalar[1] in _SPACES_BREAKS
    previous_space = previous_break = False
    last = len(scalar) - 1
    for index, ch in enumerate(scalar):
        if index == 0:
            if ch in "#,[]{}&*!|>'\"%@`":
                flow_indicators = block_indicators = True
            if ch in "?:":
                flow_indicators = True
                if followed_by_whitespace:
                    block_indicators = True
            if ch == "-" and followed_by_whitespace:
                flow_indicators = block_indicators = True
        else:
            if ch in ",?[]{}":
                flow_indicators = True
            if ch == ":":
                flow_indicators = True
                if followed_by_whitespace:
                    block_indicators = True
            if ch == "#" and preceded_by_whitespace:
                flow_indicators = block_indicators = True
        if ch in _BREAKS:
            line_breaks = True
        if not (ch == "\n" or "\x20" <= ch <= "\x7E"):
            if not ((ch == "\x85" or "\xA0" <= ch <= "\uD7FF" or "\uE000" <= ch <= "\uFFFD"
                     or "\U00010000" <= ch < "\U0010ffff") and ch != "\uFEFF"):
                special_characters = True
        if ch == " ":
            if index == 0:
                leading_space = True
            if index == last:
                trailing_space = True
            if previous_break:
                break_space = True
            previous_space, previous_break = True, False
        elif ch in _BREAKS:
            if index == 0:
                leading_break = True
            if index == last:
                trailing_break = True
            if previous_space:
                space_break = True
            previous_space, previous_break = False, True
        else:
            previous_space = previous_break = False
        preceded_by_whitespace = ch in _SPACES_BREAKS
        followed_by_whitespace = index + 2 > last or scalar[index + 2] in _SPACES_BREAKS

    flow_plain = block_plain = single_quoted = True
    if leading_space or leading_break or trailing_space or trailing_break:
        flow_plain = block_plain = False
    if break_space:
        flow_plain = block_plain = single_quoted = False
    if space_break or special_characters:
        flow_plain = block_plain = single_quoted = False
    if line_breaks:
        flow_plain = block_plain = False
    if flow_indicators:
        flow_plain = False
    if block_indicators:
        block_plain = False
    return _Analysis(False, line_breaks, flow_plain, block_plain, single_quoted, implicit)


class _Writer:
    """The state of yaml.emitter.Emitter that the output depends on."""

    def __init__(self):
        self.out = []
        self.column = 0
        self.whitespace = True
        self.indention = True
        self.open_ended = False
        self.indent = None
        self.indents = []
        self.flow_level = 0
        self.root_context = self.mapping_context = self.simple_key_context = False

    # ---- structure (Emitter.expect_*)

    def document(self, data):
        self.node(data, root=True)
        self.write_indent()
        if self.open_ended:
            self.write_indicator("...", True)
            self.write_indent()
        return "".join(self.out)

    def node(self, data, root=False, mapping=False, simple_key=False, analysis=None):
        self.root_context = root
        self.mapping_context = mapping
        self.simple_key_context = simple_key
        kind = type(data)
        if kind is dict:
            if self.flow_level or not data:
                self.flow_mapping(data)
            else:
                self.block_mapping(data)
        elif kind is list:
            if self.flow_level or not data or not any(isinstance(v, list) for v in data):
                self.flow_sequence(data)
            else:
                self.block_sequence(data)
        else:
            text = _scalar_text(data)
            if analysis is None:
                analysis = _analyze(text, kind is str)
            self.increase_indent(flow=True)
            self.scalar(text, analysis)
            self.indent = self.indents.pop()

    def increase_indent(self, flow=False, indentless=False):
        self.indents.append(self.indent)
        if self.indent is None:
            self.indent = 2 if flow else 0
        elif not indentless:
            self.indent += 2

    def flow_sequence(self, data):
        self.write_indicator("[", True, whitespace=True)
        self.flow_level += 1
        self.increase_indent(flow=True)
        for i, item in enumerate(data):
            if i:
                self.write_indicator(",", False)
            if self.column > _WIDTH:
                self.write_indent()
            self.node(item)
        self.indent = self.indents.pop()
        self.flow_level -= 1
        self.write_indicator("]", False)

    def flow_mapping(self, data):
        self.write_indicator("{", True, whitespace=True)
        self.flow_level += 1
        self.increase_indent(flow=True)
        for i, (key, value) in enumerate(data.items()):
            if i:
                self.write_indicator(",", False)
            if self.column > _WIDTH:
                self.write_indent()
            analysis = self.simple_key(key)
            if analysis is not None:
                self.node(key, mapping=True, simple_key=True, analysis=analysis)
                self.write_indicator(":", False)
            else:
                self.write_indicator("?", True)
                self.node(key, mapping=True)
                if self.column > _WIDTH:
                    self.write_indent()
                self.write_indicator(":", True)
            self.node(value, mapping=True)
        self.indent = self.indents.pop()
        self.flow_level -= 1
        self.write_indicator("}", False)

    def block_sequence(self, data):
        self.increase_indent(flow=False, indentless=self.mapping_context and not self.indention)
        for item in data:
            self.write_indent()
            self.write_indicator("-", True, indention=True)
            self.node(item)
        self.indent = self.indents.pop()

    def block_mapping(self, data):
        self.increase_indent(flow=False)
        for key, value in data.items():
            self.write_indent()
            analysis = self.simple_key(key)
            if analysis is not None:
                self.node(key, mapping=True, simple_key=True, analysis=analysis)
                self.write_indicator(":", False)
            else:
                self.write_indicator("?", True, indention=True)
                self.node(key, mapping=True)
                self.write_indent()
                self.write_indicator(":", True, indention=True)
            self.node(value, mapping=True)
        self.indent = self.indents.pop()

    @staticmethod
    def simple_key(key):
        """Emitter.check_simple_key: the key's analysis if it can be written
        as ``key: value``, else None (then it is written as ``? key``)."""
        kind = type(key)
        if kind not in _TAG_LENGTH:
            raise TypeError(f"cannot write a {kind.__name__} key to the YAML summary: "
                            f"{key!r}")
        text = _scalar_text(key)
        analysis = _analyze(text, kind is str)
        if _TAG_LENGTH[kind] + len(text) < 128 and not analysis.empty \
                and not analysis.multiline:
            return analysis
        return None

    # ---- scalars (Emitter.choose_scalar_style, process_scalar)

    def scalar(self, text, analysis):
        simple_key = self.simple_key_context
        if analysis.implicit and not (simple_key and (analysis.empty or analysis.multiline)) \
                and (analysis.flow_plain if self.flow_level else analysis.block_plain):
            self.write_plain(text, not simple_key)
        elif analysis.single_quoted and not (simple_key and analysis.multiline):
            self.write_single_quoted(text, not simple_key)
        else:
            self.write_double_quoted(text, not simple_key)

    # ---- writers (Emitter.write_*), line by line

    def write(self, data):
        self.column += len(data)
        self.out.append(data)

    def write_indicator(self, indicator, need_whitespace, whitespace=False, indention=False):
        data = indicator if self.whitespace or not need_whitespace else " " + indicator
        self.whitespace = whitespace
        self.indention = self.indention and indention
        self.open_ended = False
        self.write(data)

    def write_indent(self):
        indent = self.indent or 0
        if not self.indention or self.column > indent \
                or (self.column == indent and not self.whitespace):
            self.write_line_break()
        if self.column < indent:
            self.whitespace = True
            self.write(" " * (indent - self.column))

    def write_line_break(self, data="\n"):
        self.whitespace = True
        self.indention = True
        self.column = 0
        self.out.append(data)

    def write_plain(self, text, split=True):
        if self.root_context:
            self.open_ended = True
        if not text:
            return
        if not self.whitespace:
            self.write(" ")
        self.whitespace = False
        self.indention = False
        if " " not in text and not any(b in text for b in _BREAKS):
            self.write(text)
            return
        spaces = breaks = False
        start = end = 0
        n = len(text)
        while end <= n:
            ch = text[end] if end < n else None
            if spaces:
                if ch != " ":
                    if start + 1 == end and self.column > _WIDTH and split:
                        self.write_indent()
                        self.whitespace = False
                        self.indention = False
                    else:
                        self.write(text[start:end])
                    start = end
            elif breaks:
                if ch is None or ch not in _BREAKS:
                    if text[start] == "\n":
                        self.write_line_break()
                    for br in text[start:end]:
                        self.write_line_break(br)
                    self.write_indent()
                    self.whitespace = False
                    self.indention = False
                    start = end
            elif ch is None or ch in " " + _BREAKS:
                self.write(text[start:end])
                start = end
            if ch is not None:
                spaces = ch == " "
                breaks = ch in _BREAKS
            end += 1

    def write_single_quoted(self, text, split=True):
        self.write_indicator("'", True)
        spaces = breaks = False
        start = end = 0
        n = len(text)
        while end <= n:
            ch = text[end] if end < n else None
            if spaces:
                if ch is None or ch != " ":
                    if start + 1 == end and self.column > _WIDTH and split \
                            and start != 0 and end != n:
                        self.write_indent()
                    else:
                        self.write(text[start:end])
                    start = end
            elif breaks:
                if ch is None or ch not in _BREAKS:
                    if text[start] == "\n":
                        self.write_line_break()
                    for br in text[start:end]:
                        self.write_line_break(br)
                    self.write_indent()
                    start = end
            elif ch is None or ch in " '" + _BREAKS:
                if start < end:
                    self.write(text[start:end])
                    start = end
            if ch == "'":
                self.write("''")
                start = end + 1
            if ch is not None:
                spaces = ch == " "
                breaks = ch in _BREAKS
            end += 1
        self.write_indicator("'", False)

    def write_double_quoted(self, text, split=True):
        self.write_indicator('"', True)
        start = end = 0
        n = len(text)
        while end <= n:
            ch = text[end] if end < n else None
            if ch is None or ch in '"\\\x85\u2028\u2029\uFEFF' \
                    or not ("\x20" <= ch <= "\x7E" or "\xA0" <= ch <= "\uD7FF"
                            or "\uE000" <= ch <= "\uFFFD"):
                if start < end:
                    self.write(text[start:end])
                    start = end
                if ch is not None:
                    if ch in _ESCAPES:
                        data = "\\" + _ESCAPES[ch]
                    elif ch <= "\xFF":
                        data = "\\x%02X" % ord(ch)
                    elif ch <= "\uFFFF":
                        data = "\\u%04X" % ord(ch)
                    else:
                        data = "\\U%08X" % ord(ch)
                    self.write(data)
                    start = end + 1
            if 0 < end < n - 1 and (ch == " " or start >= end) \
                    and self.column + (end - start) > _WIDTH and split:
                data = text[start:end] + "\\"
                if start < end:
                    start = end
                self.write(data)
                self.write_indent()
                self.whitespace = False
                self.indention = False
                if text[start] == " ":
                    self.write("\\")
            end += 1
        self.write_indicator('"', False)


def dump_yaml(data) -> str:
    """``data`` (dicts, lists, str, bool, int, float, None) as the summary's YAML:
    exactly what ``yaml.dump(data, Dumper=D, sort_keys=False, allow_unicode=True,
    width=1 << 16)`` writes, without importing yaml (the import and the first
    dump cost more than the rest of writing the results).  ``D`` is a
    SafeDumper with mappings in block style and lists in flow style unless an
    item is a list (tests/test_summary.py builds it as the reference).

    This is a line-by-line port of the parts of PyYAML 6's ``Emitter`` (and of
    the ``SafeRepresenter``/``Resolver`` decisions) that such a document uses,
    not a conservative plain-string rule with a yaml fallback.  How a string is
    written depends on where it is (block or flow, mapping key or not), and a
    quoted string with line breaks runs over several indented lines, so a
    fallback would have to rebuild the context around one scalar to stay
    exact.  Porting analyze_scalar, choose_scalar_style and the three scalar
    writers keeps every string exact and never needs yaml: line folding at
    the (huge) width, ``? key`` keys (empty, multi-line, or 123+ characters),
    unicode, control characters and line breaks included.  The tests compare
    it with yaml.dump byte for byte, on fit results and on generated data, and
    compare the resolver check with PyYAML's Resolver.

    Differences by design: only dict, list, str, bool, int, float and None
    (exact types) are accepted, anything else is a TypeError (yaml's
    SafeDumper raises a RepresenterError); a container referenced twice is
    written twice rather than as an ``&id001`` anchor and alias
    (summary_dict never shares one)."""
    return _Writer().document(data)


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

    from qfit.fit.result import FitResult, OutputNorms, Unknown

    def num(value, default=math.nan):
        return default if value is None else float(value)

    estimates = []
    for kind, group in GROUPS:
        for name, e in (data.get(group) or {}).items():
            bounds = e.get("bounds") or [math.nan, math.nan]
            ci = e.get("ci") or [math.nan, math.nan]
            estimates.append(Unknown(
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
        confidence_level=num(data.get("confidence_level")), unknowns=tuple(estimates),
        covariance_names=names, covariance=matrix("covariance"),
        correlation=matrix("correlation"),
        null_directions=tuple(tuple(d) for d in data.get("null_directions") or ()),
        outputs=outputs, trajectory=trajectory, history=(),
        options=dict(data.get("options") or {}))
