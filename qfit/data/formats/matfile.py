"""Read channels from a MATLAB ``.mat`` file: one variable per channel.

* Versions 4, 5 and 7 (``save``, ``save -v7``) are read through
  ``scipy.io.loadmat``, version 7.3 (``save -v7.3``, an HDF5 file behind a
  512-byte MATLAB header) through h5py.  The version is taken from the
  file's first bytes: a 7.3 file has the HDF5 signature at byte 512.  Only
  the variables asked for (and their time) are loaded.
* A channel is a variable that is a real numeric vector: a row or column
  vector (1-by-n or n-by-1) of class double, single, an integer class or
  logical, with at least one element.  Anything else (a matrix, a struct,
  a cell array, a char array, a sparse or complex array) is an error
  naming the variable, its size and its class.  NaN marks a missing value.
* The time of a channel of n samples is the variable ``t``, or else
  ``time``, that is a real numeric vector of the same length n.  Without one
  the file gives no time for the channel (``times`` is None).  A time that
  is used must be finite and strictly increasing; its error names the
  element in MATLAB's 1-based indexing, ``t(17)``.
* Variable names are case-sensitive; a missing one gets a did-you-mean.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from math import prod

import numpy as np

from qfit.data.formats import Channel
from qfit.data.formats.common import check_readable, checked_times, missing_channel, reason
from qfit.errors import DataError, shown

__all__ = ["read_channels", "channel_names", "TIME_NAMES", "NUMERIC_CLASSES"]

#: names of the time variable, in the order they are looked for
TIME_NAMES = ("t", "time")
#: MATLAB classes a channel may have
NUMERIC_CLASSES = frozenset({"double", "single", "int8", "uint8", "int16", "uint16", "int32",
                             "uint32", "int64", "uint64", "logical"})

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_HDF5_OFFSET = 512            # MATLAB 7.3 files carry a 512-byte user block
_V73_TEXT = b"MATLAB 7.3"


@dataclass(frozen=True)
class _Info:
    """A variable as the file's directory describes it (MATLAB's size)."""

    shape: tuple[int, ...]
    matlab_class: str
    is_complex: bool = False

    @property
    def size(self) -> str:
        """MATLAB's size, '3x4'."""
        return "x".join(map(str, self.shape))

    def problem(self) -> str | None:
        """Why the variable is no channel, or None."""
        kind = self.matlab_class
        if kind not in NUMERIC_CLASSES:
            noun = {"char": "char array", "cell": "cell array", "sparse": "sparse matrix",
                    "function_handle": "function handle"}.get(kind, kind)
            # scipy reports a char array's strings, not its size
            return f"is a {self.size} {noun}" if len(self.shape) > 1 else f"is a {noun}"
        if self.is_complex:
            return f"is complex ({self.size} {kind})"
        if prod(self.shape) == 0:
            return f"is empty ({self.size} {kind})"
        if sum(n > 1 for n in self.shape) > 1:
            noun = "matrix" if len(self.shape) == 2 else "array"
            return f"is a {self.size} {kind} {noun}"
        return None

    @property
    def length(self) -> int:
        return prod(self.shape)


def read_channels(path, names: list[str]) -> dict[str, Channel]:
    """The variables ``names`` of the MATLAB file ``path`` with their times."""
    with _open(path) as mat:
        infos = mat.variables
        for name in names:
            if name not in infos:
                raise missing_channel(path, name, list(infos), what="variable")
            problem = infos[name].problem()
            if problem is not None:
                raise DataError(path, f"variable {shown(name)} {problem}, not a real "
                                      "numeric vector")
        time_of = {name: _time_variable(infos, infos[name].length) for name in names}
        needed = list(dict.fromkeys(list(names) + [t for t in time_of.values() if t]))
        arrays = {name: _vector(path, name, array) for name, array in mat.load(needed).items()}
    times = {name: _checked_times(path, name, arrays[name])
             for name in dict.fromkeys(t for t in time_of.values() if t)}
    return {name: Channel(values=arrays[name].copy(),
                          times=times[time_of[name]] if time_of[name] else None)
            for name in dict.fromkeys(names)}


def channel_names(path) -> list[str]:
    """The variables that are real numeric vectors, in file order (a 7.3
    file: by name, as HDF5 lists them)."""
    with _open(path) as mat:
        return [name for name, info in mat.variables.items() if info.problem() is None]


def _time_variable(infos: dict[str, _Info], length: int) -> str | None:
    for name in TIME_NAMES:
        info = infos.get(name)
        if info is not None and info.problem() is None and info.length == length:
            return name
    return None


def _vector(path, name: str, array) -> np.ndarray:
    """A loaded variable as a flat float64 array; complex ones are refused
    here because version 5 directories do not tell."""
    array = np.asarray(array)
    if np.iscomplexobj(array) or (array.dtype.names and "real" in array.dtype.names):
        size = "x".join(map(str, array.shape))
        raise DataError(path, f"variable {shown(name)} is complex ({size}), not a real "
                              "numeric vector")
    return np.ascontiguousarray(array, dtype=np.float64).reshape(-1)


def _checked_times(path, name: str, times: np.ndarray) -> np.ndarray:
    return checked_times(path, times, f"time variable {shown(name)}",
                         lambda index: f" at {name}({index + 1})")


# ---------------------------------------------------------------------------
# the two file versions

def _open(path):
    check_readable(path)
    with open(path, "rb") as handle:
        head = handle.read(_HDF5_OFFSET + len(_HDF5_SIGNATURE))
    if head[_HDF5_OFFSET:] == _HDF5_SIGNATURE:
        return _HDF5File(path)
    if head.startswith(_V73_TEXT):
        raise DataError(path, "cannot read the MATLAB 7.3 file: its HDF5 part is missing "
                              "(damaged or truncated?)")
    return _ScipyFile(path)


class _ScipyFile:
    """A version 4, 5 or 7 file through scipy.io."""

    def __init__(self, path):
        self.path = path
        import scipy.io

        self._io = scipy.io
        entries = self._call(scipy.io.whosmat, path)
        self.variables = {name: _Info(tuple(shape), kind) for name, shape, kind in entries}

    def load(self, names: list[str]) -> dict[str, np.ndarray]:
        found = self._call(self._io.loadmat, self.path, variable_names=names, appendmat=False)
        return {name: found[name] for name in names}

    def _call(self, function, *args, **options):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return function(*args, **options)
        except Exception as exc:   # scipy raises many types for damaged files
            raise DataError(self.path, f"cannot read the MATLAB file ({reason(exc)}); is it "
                                       "a complete, undamaged .mat file?") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class _HDF5File:
    """A version 7.3 file through h5py.  MATLAB writes arrays in column-major
    order, so the HDF5 shape is MATLAB's size reversed."""

    def __init__(self, path):
        self.path = path
        import h5py

        self._h5py = h5py
        self._file = None
        try:
            self._file = h5py.File(path, "r")
            self.variables = {name: self._info(self._file[name]) for name in self._file
                              if not name.startswith("#")}
        except Exception as exc:
            if self._file is not None:
                self._file.close()
            raise DataError(path, f"cannot read the MATLAB 7.3 (HDF5) file ({reason(exc)}); "
                                  "is it complete and undamaged?") from None

    def _info(self, item) -> _Info:
        kind = _text(item.attrs.get("MATLAB_class", b""))
        if isinstance(item, self._h5py.Group):
            if "MATLAB_sparse" in item.attrs:
                return _Info((), "sparse")
            return _Info((), kind or "struct")
        shape = tuple(reversed(item.shape))
        if item.attrs.get("MATLAB_empty", 0):
            shape = tuple(int(n) for n in np.asarray(item[()]).reshape(-1)) or (0, 0)
        is_complex = bool(item.dtype.names) and "real" in item.dtype.names
        if not kind:     # HDF5 written by other tools: judge by the data type
            kind = "double" if item.dtype.kind in "biuf" else "unknown"
        return _Info(shape, kind, is_complex)

    def load(self, names: list[str]) -> dict[str, np.ndarray]:
        try:
            return {name: self._file[name][()] for name in names}
        except Exception as exc:
            raise DataError(self.path, f"cannot read the MATLAB 7.3 (HDF5) file "
                                       f"({reason(exc)}); is it complete and "
                                       "undamaged?") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()
        return False


def _text(value) -> str:
    if isinstance(value, (bytes, np.bytes_)):
        return value.decode("ascii", "replace")
    return str(value)
