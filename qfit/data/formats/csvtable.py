"""Read channels from a CSV or TSV table with a header row and a time column.

Format::

    time,n_mot,v_veh
    0.00,812.5,0
    0.01,815.0,
    0.02,nan,0.01

* UTF-8 text (a byte-order mark at the start is ignored), LF or CR LF line
  endings.
* The first line is a header of channel names.  A first line that holds only
  numbers is an error: the file needs a header row.  Names must be distinct;
  an empty name is allowed but cannot be asked for.
* The delimiter is taken from the header: the most frequent of tab, ``;``
  and ``,`` outside quotes (ties in that order).  A header with none of them
  but several words separated by spaces makes a whitespace-separated table:
  fields are separated by runs of spaces and tabs, leading and trailing ones
  ignored.  A header of one name is a table of one column.
* Fields may be enclosed in double quotes (``"1.5"``; a quote inside is
  written twice), as the csv module and spreadsheets write them; a quoted
  field cannot span lines.  Spaces and tabs around a field are ignored.
  In a whitespace-separated table quotes are allowed in the header only.
* Every row has as many fields as the header (the error names the line and
  both counts).  Blank lines are allowed only at the end of the file.
* The time column is the column called ``t``, ``time`` or ``Time`` (the
  first of these found, in that order), else the first column.  Times must
  be finite and strictly increasing.
* Values are floating-point numbers in C syntax (``1.5``, ``-2e-3``,
  ``.5``); ``nan`` (any case) or an empty field is a missing value.
  ``inf`` and numbers too large for a double are errors.  Only the time
  column and the channels asked for are converted, so other columns may hold
  text.

Errors name the file, the 1-based line and the column, and quote what was
found (cut to a few dozen characters).

Speed: the fast path lets numpy's C parser (``np.loadtxt``) convert the
columns asked for after a vectorised check that every row has the header's
number of fields; an empty field is turned into ``nan`` before.  A file with
quotes, or a whitespace-separated one, is converted whole, since its fields
cannot be counted by counting delimiters.  Only when the fast path fails does
the slow, validating path walk the lines in Python; it raises the error for
the first bad line, or returns the values when what the fast path could not
convert was only text in a column nobody asked for.  The slow path defines
what the reader accepts; the fast path is trusted only where it can vouch
for its result (a test checks that whatever it accepts, the slow path
accepts with the same values).
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass

import numpy as np

from qfit.data.formats import Channel
from qfit.data.formats.common import (check_readable, describe_time_error, first_bad_time,
                                      missing_channel, read_bytes, shared_times)
from qfit.errors import DataError, shown

__all__ = ["read_channels", "channel_names", "TIME_NAMES", "DELIMITERS"]

#: names of the time column, in the order they are looked for
TIME_NAMES = ("t", "time", "Time")
#: delimiters the header is searched for; on a tie the first wins
DELIMITERS = ("\t", ";", ",")

_BOM = b"\xef\xbb\xbf"
_FIELD_SPACE = " \t\v\f"
_SPACE_BYTES = _FIELD_SPACE.encode()
# linear-time: no quantifier can give characters back to a following one
_NUMBER = re.compile(r"[+-]?(?:(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|[nN][aA][nN])",
                     re.ASCII)
_INFINITY = re.compile(r"[+-]?(?:inf|infinity)", re.IGNORECASE)
_DECIMAL_COMMA = re.compile(r"[+-]?\d+,\d+", re.ASCII)
# every byte of a field float() may see: then float() agrees with _NUMBER
_NUMBER_BYTES = b"0123456789+-.eEnNaA" + _SPACE_BYTES
_QUOTED = re.compile(r'"[^"]*"')
_SPACES = re.compile(r"[ \t\v\f]+")
_HEADER_LINE, _FIRST_ROW_LINE = 1, 2
_CHUNK = 1 << 14          # tokens the slow path converts at once


@dataclass(frozen=True)
class _Layout:
    """The table as its header describes it."""

    names: list[str]
    delimiter: str | None       # None: runs of whitespace
    time_index: int

    def label(self, index: int) -> str:
        """A column as messages name it."""
        name = shown(self.names[index]) if self.names[index] else str(index + 1)
        return f"{'time column' if index == self.time_index else 'column'} {name}"

    def separator(self) -> str:
        return "spaces and tabs" if self.delimiter is None else repr(self.delimiter)


def read_channels(path, names: list[str]) -> dict[str, Channel]:
    """The channels ``names`` of the table ``path`` with the table's times."""
    layout, body = _split_header(read_bytes(path), path)
    index_of = {name: i for i, name in enumerate(layout.names) if name}
    for name in names:
        if name not in index_of:
            raise missing_channel(path, name, [n for n in layout.names if n])
    wanted = list(dict.fromkeys([layout.time_index] + [index_of[n] for n in names]))
    table = _parse_body(body, layout, wanted, path)
    times = shared_times(table[:, 0])
    _check_times(times, layout, path)
    column = {index: k for k, index in enumerate(wanted)}
    channels = {}
    for name in dict.fromkeys(names):
        index = index_of[name]
        values = times.copy() if index == layout.time_index else table[:, column[index]].copy()
        channels[name] = Channel(values=values, times=times)
    return channels


def channel_names(path) -> list[str]:
    """The header's names, in column order (empty names left out)."""
    layout, _ = _split_header(_first_line(path), path)
    return [name for name in layout.names if name]


def _first_line(path) -> bytes:
    check_readable(path)
    try:
        with open(path, "rb") as handle:
            return handle.readline()
    except OSError as exc:
        raise DataError(path, f"cannot read measurement file: {exc.strerror or exc}") from None


# ---------------------------------------------------------------------------
# the header

def _split_header(data: bytes, path) -> tuple[_Layout, bytes]:
    """The header's layout and the bytes after the header line."""
    if data.startswith(_BOM):
        data = data[len(_BOM):]
    if not data.strip():
        raise DataError(path, "the file is empty; expected a header row of channel names "
                              "and rows of numbers")
    end = data.find(b"\n")
    head, body = (data, b"") if end < 0 else (data[:end], data[end + 1:])
    try:
        header = head.removesuffix(b"\r").decode("utf-8")
    except UnicodeDecodeError:
        raise DataError(path, "the header is not UTF-8 text; expected a row of channel "
                              "names", line=_HEADER_LINE) from None
    if not header.strip(_FIELD_SPACE):
        raise DataError(path, "the first line is blank; expected a header row of channel "
                              "names", line=_HEADER_LINE)
    delimiter = _sniff(header)
    names = _header_fields(header, delimiter, path)
    _check_names(names, header, path)
    time_index = next((names.index(n) for n in TIME_NAMES if n in names), 0)
    return _Layout(names, delimiter, time_index), body


def _sniff(header: str) -> str | None:
    unquoted = _QUOTED.sub("x", header)
    counts = [unquoted.count(d) for d in DELIMITERS]
    if max(counts) > 0:
        return DELIMITERS[counts.index(max(counts))]
    if len(unquoted.split()) > 1:
        return None
    return DELIMITERS[-1]


def _header_fields(header: str, delimiter: str | None, path) -> list[str]:
    if delimiter is None:
        header = _SPACES.sub(" ", header.strip(_FIELD_SPACE))
    fields = _split_fields(header, " " if delimiter is None else delimiter, path, _HEADER_LINE)
    return [field.strip(_FIELD_SPACE) for field in fields]


def _check_names(names: list[str], header: str, path) -> None:
    named = [n for n in names if n]
    if named and all(_NUMBER.fullmatch(n) or _INFINITY.fullmatch(n) for n in named):
        raise DataError(path, "the first line holds numbers, not channel names; the file "
                              "needs a header row of channel names (first line: "
                              f"{shown(header)})", line=_HEADER_LINE)
    first: dict[str, int] = {}
    for index, name in enumerate(names):
        if name and name in first:
            raise DataError(path, f"channel name {shown(name)} appears twice in the header: "
                                  f"columns {first[name] + 1} and {index + 1}",
                            line=_HEADER_LINE)
        first.setdefault(name, index)


def _split_fields(line: str, delimiter: str, path, lineno: int) -> list[str]:
    """The fields of one line; quotes are handled as the csv module does."""
    if '"' not in line:
        return line.split(delimiter)
    try:
        return next(csv.reader([line], delimiter=delimiter, skipinitialspace=delimiter == " "))
    except (csv.Error, StopIteration) as exc:
        raise DataError(path, f"cannot split the line into fields: {exc}", line=lineno) from None


# ---------------------------------------------------------------------------
# the body

def _parse_body(body: bytes, layout: _Layout, wanted: list[int], path) -> np.ndarray:
    """The columns ``wanted`` of every row, in that order: (rows, len(wanted))."""
    content = body.rstrip(_SPACE_BYTES + b"\r\n")
    if not content:
        raise DataError(path, "no data rows after the header", line=_FIRST_ROW_LINE)
    end = body.find(b"\n", len(content))           # keep the last row's trailing fields
    body = (body if end < 0 else body[:end]).removesuffix(b"\r")
    table = _fast_parse(body, layout, wanted)
    if table is None:
        table = _validate(body, layout, wanted, path)
    return table


def _fast_parse(body: bytes, layout: _Layout, wanted: list[int]) -> np.ndarray | None:
    """numpy's C parser over the body, or None when it cannot vouch for the
    result (the slow path then describes the problem).  numpy skips blank
    lines, so a row count that differs from the line count sends the file to
    the slow path too."""
    if b"\r" in body and body.count(b"\r") != body.count(b"\r\n"):
        return None
    rows = body.count(b"\n") + 1
    ncols = len(layout.names)
    delimiter = layout.delimiter
    usecols = None
    # numpy checks field counts only when it converts every column; counting
    # delimiters costs about as much as converting a few columns
    if delimiter is not None and b'"' not in body and 2 * len(wanted) <= ncols:
        if not _field_counts_agree(body, delimiter.encode(), ncols):
            return None
        usecols = wanted
    table = _loadtxt(body, delimiter, usecols)
    if table is None and delimiter is not None:
        filled = _fill_empty_fields(body, delimiter.encode())
        if filled is not body:
            table = _loadtxt(filled, delimiter, usecols)
    if table is None or table.shape != (rows, ncols if usecols is None else len(wanted)):
        return None
    if usecols is None:
        table = table[:, wanted]
    if np.isinf(table).any():            # 1e999 or inf: the slow path names them
        return None
    return table


def _loadtxt(body: bytes, delimiter: str | None, usecols) -> np.ndarray | None:
    try:
        return np.loadtxt(io.BytesIO(body), dtype=np.float64, delimiter=delimiter,
                          comments=None, quotechar='"' if delimiter else None,
                          usecols=usecols, ndmin=2, encoding=None)
    except ValueError:
        return None


def _field_counts_agree(body: bytes, delimiter: bytes, ncols: int) -> bool:
    """Whether every line of an unquoted body holds ncols - 1 delimiters."""
    octets = np.frombuffer(body, dtype=np.uint8)
    line_ends = np.flatnonzero(octets == ord("\n"))
    delimiters = np.flatnonzero(octets == delimiter[0])
    if delimiters.size != (line_ends.size + 1) * (ncols - 1):
        return False
    before = np.searchsorted(delimiters, line_ends)
    counts = np.diff(before, prepend=0, append=delimiters.size)
    return bool((counts == ncols - 1).all())


def _fill_empty_fields(body: bytes, delimiter: bytes) -> bytes:
    """Write ``nan`` into every empty field, bare or quoted (numpy's parser
    rejects them); ``body`` itself if it has none.  Inside a quoted field
    the delimiters stay, so no text becomes a number."""
    nan = b"nan"
    for empty in (b"", b'""'):
        for _ in range(2):                   # ",,," needs two passes
            body = body.replace(delimiter + empty + delimiter, delimiter + nan + delimiter)
        body = body.replace(b"\n" + empty + delimiter, b"\n" + nan + delimiter)
        if b"\r" in body:
            body = body.replace(delimiter + empty + b"\r\n", delimiter + nan + b"\r\n")
        body = body.replace(delimiter + empty + b"\n", delimiter + nan + b"\n")
        if body.startswith(empty + delimiter):
            body = nan + body[len(empty):]
        if body.endswith(delimiter + empty):
            body = body[:len(body) - len(empty)] + nan
    return body


def _validate(body: bytes, layout: _Layout, wanted: list[int], path) -> np.ndarray:
    """Check every line; raise DataError for the first bad one.  Columns are
    converted whole, each token checked only when the bulk conversion fails."""
    lines = body.decode("utf-8", "replace").split("\n")
    rows = _split_rows(lines, layout, path)
    ncols = len(layout.names)
    ragged = next((i for i, row in enumerate(rows) if len(row) != ncols), len(rows))
    table = np.empty((ragged, len(wanted)), dtype=np.float64)
    failures = []
    for k, column in enumerate(wanted):
        table[:, k], failure = _convert_column([row[column] for row in rows[:ragged]],
                                               column, layout, path)
        if failure is not None:
            failures.append(failure)
    if failures:
        raise min(failures, key=lambda error: error.line)
    if ragged < len(rows):
        raise _ragged(lines[ragged], len(rows[ragged]), layout, path,
                      ragged + _FIRST_ROW_LINE)
    return table


def _split_rows(lines: list[str], layout: _Layout, path) -> list[list[str]]:
    """The fields of every line (CR LF endings removed)."""
    if any("\r" in line for line in lines):
        lines = [line.removesuffix("\r") for line in lines]
        for index, line in enumerate(lines):
            if "\r" in line:
                raise DataError(path, "carriage return (CR) inside a line; lines separated by "
                                      "CR only? use UNIX or Windows line endings",
                                line=index + _FIRST_ROW_LINE)
    if layout.delimiter is None:
        return [_SPACES.split(line.strip(_FIELD_SPACE)) for line in lines]
    if not any('"' in line for line in lines):
        return [line.split(layout.delimiter) for line in lines]
    rows: list[list[str]] = []
    reader = csv.reader(lines, delimiter=layout.delimiter)
    try:
        for row in reader:
            if reader.line_num != len(rows) + 1:
                raise DataError(path, "a quoted field runs past the end of the line",
                                line=len(rows) + _FIRST_ROW_LINE)
            rows.append(row if row else [""])
    except csv.Error as exc:
        raise DataError(path, f"cannot split the line into fields: {exc}",
                        line=len(rows) + _FIRST_ROW_LINE) from None
    return rows


def _convert_column(tokens: list[str], column: int, layout: _Layout,
                    path) -> tuple[np.ndarray, DataError | None]:
    """The column's values, and the error for its first bad token (or None).
    Tokens are converted in bulk, chunk by chunk, and checked one by one only
    in a chunk where the bulk conversion fails."""
    values = np.full(len(tokens), np.nan)
    for start in range(0, len(tokens), _CHUNK):
        chunk = tokens[start:start + _CHUNK]
        part = _bulk_floats(chunk)
        if part is not None:
            values[start:start + len(part)] = part
            continue
        for index, token in enumerate(chunk, start):
            try:
                values[index] = _number(token, column, layout, path, index + _FIRST_ROW_LINE)
            except DataError as error:
                return values, error
    return values, None


def _bulk_floats(tokens: list[str]) -> np.ndarray | None:
    """The tokens as floats if every one is a finite number or blank, else None."""
    if not _plain("".join(tokens)):
        return None
    for attempt in (tokens, [token if token.strip(_FIELD_SPACE) else "nan" for token in tokens]):
        try:
            values = np.fromiter(map(float, attempt), dtype=np.float64, count=len(attempt))
        except ValueError:
            continue
        return None if np.isinf(values).any() else values
    return None


def _plain(text: str) -> bool:
    """Whether ``text`` holds only characters of numbers and field spaces;
    ``float`` then accepts exactly what the number pattern accepts."""
    return text.isascii() and not text.encode("ascii").translate(None, _NUMBER_BYTES)


def _ragged(line: str, found: int, layout: _Layout, path, lineno: int) -> DataError:
    if not line.strip(_FIELD_SPACE + "\r"):
        return DataError(path, "blank line in the data; only trailing blank lines are "
                               "allowed", line=lineno)
    return DataError(path, f"the row has {found} field{'s' * (found != 1)} but the header "
                           f"has {len(layout.names)} (fields separated by "
                           f"{layout.separator()})", line=lineno)


def _number(field: str, column: int, layout: _Layout, path, lineno: int) -> float:
    token = field.strip(_FIELD_SPACE)
    if not token:
        return np.nan
    if _NUMBER.fullmatch(token):
        value = float(token)
        if np.isinf(value):
            raise DataError(path, f"{layout.label(column)}: number out of range for a "
                                  f"double, found {shown(token)}", line=lineno)
        return value
    if _INFINITY.fullmatch(token):
        raise DataError(path, f"{layout.label(column)}: infinite value {shown(token)} is not "
                              "allowed (write nan or leave the field empty for a missing "
                              "value)", line=lineno)
    hint = " (decimal comma? write 1.5, not 1,5)" if _DECIMAL_COMMA.fullmatch(token) else ""
    raise DataError(path, f"{layout.label(column)}: expected a number, found "
                          f"{shown(token)}{hint}", line=lineno)


def _check_times(times: np.ndarray, layout: _Layout, path) -> None:
    bad = first_bad_time(times)
    if bad is None:
        return
    index, problem = bad
    label = layout.label(layout.time_index)
    if problem == "not finite":
        message = f"{label} is empty or nan; every row needs a time"
    else:
        message = f"{label} {describe_time_error(times, index, problem)}"
    raise DataError(path, message, line=index + _FIRST_ROW_LINE)
