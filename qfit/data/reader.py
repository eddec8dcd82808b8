"""Parse a measurement data file: one double per line.

Format (thesis, Appendix A.3): plain text, UNIX (LF) or Windows (CRLF) line
endings, one floating-point number per line in C syntax::

    1.5   -2e-3   +3   .5   1.   1E+05   nan   NaN

* ``nan`` (any case, optionally signed) marks a missing sample;
* ``inf``/``-inf``/``infinity`` and numbers too large for a double
  (``1e999``) are errors;
* spaces and tabs around the number are ignored; a UTF-8 byte-order mark at
  the very start (as some Windows editors write) is ignored;
* blank (whitespace-only) lines are allowed only at the end of the file;
* anything else -- two numbers on one line, a blank line in the middle,
  words, ``1_000``, hexadecimal floats -- raises
  :class:`~qfit.errors.DataError` naming the file and the 1-based line and
  showing what was found.

Sample ``i`` (0-based) lies at ``t = i * sampletime``; the file itself
carries no times.

Speed: the fast path checks the byte alphabet once (``bytes.translate``),
splits into lines and converts each line with Python's ``float`` (which
rejects empty lines and ``"1 2"``, so every line yields exactly one value).
Only when that fails does the slow, validating path run; it walks the lines
with a regular expression to find and describe the first offending line.
Both paths accept exactly the same language.
"""

from __future__ import annotations

import re
from typing import Callable

import numpy as np

from qfit.errors import DataError, shown

__all__ = ["parse_bytes", "read_bytes"]

_BOM = b"\xef\xbb\xbf"
# Every byte a valid file may contain.  Anything else sends us to the slow path
# (which reports it).  'i' and 'f' are absent on purpose: 'inf' is an error.
_ALPHABET = b"0123456789+-.eEnNaA \t\r\n"
_STRIP = b" \t\r"
# linear-time: no quantifier can give characters back to a following one
# (\d+\.?\d* would be quadratic on a long run of digits before a bad byte)
_NUMBER = re.compile(
    rb"[+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|[nN][aA][nN])"
)
_INFINITY = re.compile(rb"[+-]?(?:inf|infinity)", re.IGNORECASE)
_CHUNK = 1 << 18  # lines per progress step


def read_bytes(path) -> bytes:
    """The raw bytes of ``path``; an unreadable file raises DataError."""
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except IsADirectoryError:
        raise DataError(path, "is a directory, expected a data file with one "
                              "number per line") from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise DataError(path, f"cannot read data file: {reason} (check the "
                              "file name in the project file)") from None


def parse_bytes(data: bytes, path,
                progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Parse the contents of a data file into a float64 array.

    ``path`` is used only in error messages.  ``progress`` (optional) receives
    fractions in [0, 1] while the lines are converted.
    """
    if data.startswith(_BOM):
        data = data[len(_BOM):]
    if not data:
        raise DataError(path, "the file is empty; expected one number per line")
    body = data.rstrip(_STRIP + b"\n")
    if not body:
        raise DataError(path, "the file contains only blank lines; expected "
                              "one number per line")
    if not body.translate(None, _ALPHABET):
        lines = body.split(b"\n")
        values = _fast_convert(lines, progress)
        if values is not None:
            return values
    else:
        lines = body.split(b"\n")
    # Slow path: raises a DataError for the first bad line.
    return _validate(lines, path)


def _fast_convert(lines, progress) -> np.ndarray | None:
    n = len(lines)
    out = np.empty(n, dtype=np.float64)
    try:
        for start in range(0, n, _CHUNK):
            stop = min(start + _CHUNK, n)
            out[start:stop] = np.fromiter(map(float, lines[start:stop]),
                                          dtype=np.float64, count=stop - start)
            if progress is not None:
                progress(stop / n)
    except ValueError:
        return None
    if np.isinf(out).any():  # overflow such as 1e999
        return None
    return out


def _shown(token: bytes) -> str:
    return shown(token.decode("utf-8", "replace"))


def _validate(lines, path) -> np.ndarray:
    """Check every line; raise DataError at the first bad one."""
    out = np.empty(len(lines), dtype=np.float64)
    for index, line in enumerate(lines):
        token = line.strip(_STRIP)
        lineno = index + 1
        if not token:
            raise DataError(path, "blank line before the end of the data; "
                                  "only trailing blank lines are allowed "
                                  "(write nan for a missing sample)",
                            line=lineno)
        if _NUMBER.fullmatch(token):
            value = float(token)
            if np.isinf(value):
                raise DataError(path, "number out of range for a double, "
                                      f"found {_shown(token)}", line=lineno)
            out[index] = value
            continue
        if _INFINITY.fullmatch(token):
            raise DataError(path, f"infinite value {_shown(token)} is not "
                                  "allowed (write nan for a missing sample)",
                            line=lineno)
        message = f"expected one number per line, found {_shown(token)}"
        if b"\r" in token:
            message += (" (lines separated by CR only? use UNIX or Windows "
                        "line endings)")
        raise DataError(path, message, line=lineno)
    return out
