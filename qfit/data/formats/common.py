"""What the multi-channel readers share: reading a file's bytes, the check
of sample times and the message for a channel the file does not hold.

Times are checked the same way in every format: finite and strictly
increasing.  Messages quote names and text from the file through
:func:`qfit.errors.shown`, so a corrupt file cannot garble the terminal.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import DataError, shown

__all__ = ["read_bytes", "check_readable", "missing_channel",
           "first_bad_time", "describe_time_error", "number_text", "shared_times",
           "checked_times",
           "reason"]

#: names a "no such channel" message lists when none is close to the one asked for
LISTED_NAMES = 6


def check_readable(path) -> None:
    """Raise DataError unless ``path`` is a readable regular file."""
    try:
        with open(path, "rb"):
            pass
    except IsADirectoryError:
        raise DataError(path, "is a directory, expected a measurement file") from None
    except OSError as exc:
        raise DataError(path, f"cannot read measurement file: {exc.strerror or exc} "
                              "(check the file name in the project file)") from None


def read_bytes(path) -> bytes:
    """The raw bytes of ``path``; an unreadable file raises DataError."""
    check_readable(path)
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except OSError as exc:
        raise DataError(path, f"cannot read measurement file: {exc.strerror or exc}") from None


def _close_matches(word: str, names: list[str]) -> list[str]:
    import difflib  # only for error messages

    return difflib.get_close_matches(word, names, n=1, cutoff=0.5)


def missing_channel(path, name: str, names: list[str], what: str = "channel",
                    hint: str = "") -> DataError:
    """The error for a ``what`` (channel, variable) called ``name`` that the
    file does not hold: the closest of ``names``, or the first few of them."""
    close = _close_matches(name, names)
    if close:
        tail = f"; did you mean {shown(close[0])}?"
    elif not names:
        tail = f"; the file has no {what}s"
    else:
        listed = ", ".join(shown(n) for n in names[:LISTED_NAMES])
        more = len(names) - LISTED_NAMES
        tail = f"; its {what}s are {listed}" + (f" and {more} more" if more > 0 else "")
    return DataError(path, f"no {what} {shown(name)} in the file{hint}{tail}")


def number_text(value: float) -> str:
    """A number as messages print it: the shortest text that reads back the same."""
    return repr(float(value))


def first_bad_time(times: np.ndarray) -> tuple[int, str] | None:
    """The first sample whose time is not finite or not larger than the one
    before, and what is wrong with it ('nan', 'not increasing'); None if the
    times are finite and strictly increasing."""
    finite = np.isfinite(times)
    bad_finite = None if finite.all() else int(np.argmin(finite))
    steps = np.diff(times) > 0
    # a NaN step compares False; the finiteness error comes first then
    bad_step = None if steps.all() else int(np.argmin(steps)) + 1
    if bad_finite is not None and (bad_step is None or bad_finite <= bad_step):
        return bad_finite, "not finite"
    if bad_step is not None:
        return bad_step, "not increasing"
    return None


def describe_time_error(times: np.ndarray, index: int, problem: str, where: str = "") -> str:
    """The end of a time error message, for the problem :func:`first_bad_time`
    found; ``where`` (" at t(17)", " at sample 16", or "" when the message
    names the line) says which sample it is."""
    if problem == "not finite":
        return f"has no finite time{where} (found {number_text(times[index])})"
    return (f"is not increasing{where}: {number_text(times[index])} after "
            f"{number_text(times[index - 1])} (times must increase strictly)")


def checked_times(path, times: np.ndarray, subject: str, where) -> np.ndarray:
    """``times`` as :func:`shared_times` if they are finite and strictly
    increasing, else a DataError: ``subject`` (who the times are) and
    :func:`describe_time_error`, with ``where(index)`` naming the sample."""
    bad = first_bad_time(times)
    if bad is not None:
        index, problem = bad
        raise DataError(path, f"{subject} "
                              f"{describe_time_error(times, index, problem, where(index))}")
    return shared_times(times)


def shared_times(times: np.ndarray) -> np.ndarray:
    """``times`` as float64, contiguous and read-only, to be shared by channels."""
    times = np.ascontiguousarray(times, dtype=np.float64)
    times.setflags(write=False)
    return times


#: characters of a library's error text a message quotes
REASON_CHARS = 120


def reason(exc: BaseException) -> str:
    """A library exception as one short line for a message."""
    lines = str(exc).strip().splitlines()
    text = lines[0].strip() if lines else ""
    if not text:
        return type(exc).__name__
    return text if len(text) <= REASON_CHARS else text[:REASON_CHARS] + "..."
