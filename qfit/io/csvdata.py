"""Write measurement channels as one CSV table with a time column.

Each channel ``(name, times, values)`` has its own sample times.  The table
has the time column ``t`` first and one column per channel; its rows are the
union of all sample times, and a channel's field is empty in a row where it
has no sample.

Two sample times are one row when they differ by at most
``TIME_MERGE_RTOL * h_min``, with ``h_min`` the smallest interval between two
samples of any channel.  Sample times computed as ``i * 0.001`` and
``j * 0.01`` differ by a few units in the last place where they mean the same
instant; the tolerance joins them and, being far below ``h_min``, never joins
two samples of one channel.  A merged row carries the time of its finest
channel (smallest sampling interval), so the fastest raster reads back exactly.

Numbers are written with Python's shortest round-trip representation
(``repr(float)``): ``float(field)`` gives back the identical float64.  A NaN
value is written ``nan``.  Comma delimiter, LF line ends, header
``t,name1,name2,...``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from qfit.atomic import write_text_atomic

DELIMITER = ","
TIME_COLUMN = "t"
#: names a reader takes for the time column, so no channel may have them
TIME_NAMES = ("t", "time", "Time")
#: characters a name must not hold: the delimiters a reader might sniff,
#: quotes and line breaks
FORBIDDEN_IN_NAMES = (",", ";", "\t", '"', "'", "\n", "\r")
TIME_MERGE_RTOL = 1e-9

Column = tuple[str, Sequence[float], Sequence[float]]


def _check_name(name, seen: set[str]) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"CSV channel name {name!r}: a name must be a non-empty string")
    bad = [c for c in FORBIDDEN_IN_NAMES if c in name]
    if bad:
        raise ValueError(f"CSV channel name {name!r} contains {bad[0]!r}: names must not "
                         "hold a delimiter (, ; tab), a quote or a line break")
    if name != name.strip():
        raise ValueError(f"CSV channel name {name!r} has leading or trailing white space")
    if name in TIME_NAMES:
        raise ValueError(f"CSV channel name {name!r} is reserved for the time column")
    if name in seen:
        raise ValueError(f"CSV channel name {name!r} appears twice")
    seen.add(name)
    return name


def _check_column(name: str, times, values) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float)
    if t.ndim != 1 or v.ndim != 1:
        raise ValueError(f"CSV channel {name!r}: times and values must be 1-D")
    if t.size != v.size:
        raise ValueError(f"CSV channel {name!r}: {t.size} times but {v.size} values")
    if not np.isfinite(t).all():
        raise ValueError(f"CSV channel {name!r}: its times must be finite")
    steps = np.diff(t)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"CSV channel {name!r}: time {float(t[i])!r} of sample {i} does not "
                         f"follow {float(t[i - 1])!r}; times must increase")
    return t, v


def _rows(times: list[np.ndarray]):
    """Row of each sample and time of each row: (list of int arrays, row times)."""
    intervals = [float(np.diff(t).min()) for t in times if t.size > 1]
    tol = TIME_MERGE_RTOL * min(intervals) if intervals else 0.0
    # finest channel first: a merged row takes the time of its finest channel
    fineness = [float(np.diff(t).min()) if t.size > 1 else np.inf for t in times]
    rank = np.empty(len(times), dtype=np.int64)
    rank[np.argsort(fineness, kind="stable")] = np.arange(len(times))
    all_t = np.concatenate(times)
    if all_t.size == 0:
        return [np.zeros(0, dtype=np.int64) for _ in times], all_t
    all_rank = np.concatenate([np.full(t.size, rank[k]) for k, t in enumerate(times)])
    order = np.lexsort((all_rank, all_t))
    sorted_t = all_t[order]
    starts = np.concatenate(([True], np.diff(sorted_t) > tol))
    row_sorted = np.cumsum(starts) - 1
    row = np.empty(all_t.size, dtype=np.int64)
    row[order] = row_sorted
    by_finest = np.lexsort((all_rank, row))       # in each row, its finest sample first
    first = np.concatenate(([True], np.diff(row[by_finest]) > 0))
    row_times = all_t[by_finest[first]]
    split = np.cumsum([t.size for t in times])[:-1]
    return np.split(row, split), row_times


def format_csv(columns: Iterable[Column]) -> str:
    """The CSV text of ``columns``, a list of ``(name, times, values)``."""
    columns = list(columns)
    if not columns:
        raise ValueError("CSV table: no channels to write")
    seen: set[str] = set()
    names = [_check_name(name, seen) for name, _, _ in columns]
    checked = [_check_column(name, t, v) for name, (_, t, v) in zip(names, columns)]
    rows_of, row_times = _rows([t for t, _ in checked])
    fields = np.full((row_times.size, len(columns) + 1), "", dtype=object)
    fields[:, 0] = [repr(x) for x in row_times.tolist()]
    for k, ((_, values), rows) in enumerate(zip(checked, rows_of)):
        fields[rows, k + 1] = [repr(x) for x in values.tolist()]
    lines = [DELIMITER.join([TIME_COLUMN] + names)]
    lines += [DELIMITER.join(row) for row in fields.tolist()]
    return "\n".join(lines) + "\n"


def write_csv(path, columns: Iterable[Column]) -> Path:
    """Write ``format_csv(columns)`` to ``path`` atomically."""
    return write_text_atomic(path, format_csv(columns))
