"""Readers for multi-channel measurement files: CSV/TSV tables, MATLAB
``.mat`` files and ASAM MDF 3/4 recordings.

The format is chosen by the file name's suffix (any case):

=================  ======  ==========================================
suffix             format  reader
=================  ======  ==========================================
``.csv`` ``.tsv``  csv     :mod:`qfit.data.formats.csvtable`
``.mat``           mat     :mod:`qfit.data.formats.matfile`
``.mf4`` ``.mdf``  mdf     :mod:`qfit.data.formats.mdf` (needs the
``.mf3``                   optional extra: ``pip install 'qfit[mdf]'``)
=================  ======  ==========================================

Every other suffix (``.txt``, ``.dat``, none) is no multi-channel format;
such files keep the one-number-per-line format of :mod:`qfit.data.reader`.

``read_channels(path, names)`` reads the named channels of one file in one
pass and returns a :class:`Channel` per name: its values (float64, NaN for a
missing value) and its sample times (strictly increasing), or ``times=None``
when the file gives no time for it.  ``channel_names(path)`` lists the names
``read_channels`` accepts, in file order.  A file that cannot be used raises
:class:`~qfit.errors.DataError` with a one-line message naming the file, the
channel and, where it applies, the line or sample.

The readers are imported when first used: ``import qfit.data.formats`` costs
nothing, and MDF support is needed only to read MDF files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePath
from typing import TYPE_CHECKING

from qfit.errors import DataError

if TYPE_CHECKING:
    import numpy as np

__all__ = ["Channel", "format_of", "read_channels", "channel_names", "FORMATS"]

#: file-name suffix (lower case) -> format
FORMATS = {".csv": "csv", ".tsv": "csv", ".mat": "mat",
           ".mf4": "mdf", ".mdf": "mdf", ".mf3": "mdf"}


@dataclass(frozen=True, eq=False)
class Channel:
    """One channel of a measurement file.

    ``values``: float64, 1-D, NaN marks a missing value; each channel owns
    its array.  ``times``: float64, 1-D, the same length, finite and strictly
    increasing, or None when the file gives no time for the channel.
    Channels sampled together share one read-only ``times`` array."""

    values: np.ndarray
    times: np.ndarray | None


def format_of(path) -> str | None:
    """'csv', 'mat' or 'mdf' by the suffix of ``path`` (any case), else None."""
    return FORMATS.get(PurePath(path).suffix.lower())


def _reader(path):
    kind = format_of(path)
    if kind == "csv":
        from qfit.data.formats import csvtable as reader
    elif kind == "mat":
        from qfit.data.formats import matfile as reader
    elif kind == "mdf":
        from qfit.data.formats import mdf as reader
    else:
        suffixes = ", ".join(FORMATS)
        raise DataError(path, "is not a multi-channel measurement file: the name must "
                              f"end in one of {suffixes}")
    return reader


def read_channels(path, names: list[str]) -> dict[str, Channel]:
    """The channels ``names`` of the file ``path``, read in one pass.

    Every name must be in the file; the result holds one entry per distinct
    name."""
    return _reader(path).read_channels(path, list(names))


def channel_names(path) -> list[str]:
    """The names :func:`read_channels` accepts for ``path``, in file order."""
    return _reader(path).channel_names(path)
