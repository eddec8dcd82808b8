"""Measurement data: files -> Series, Gaussian smoothing, HDF5 cache.

``load_series(path, sample_time, smooth=False, *, force=False, progress=None)``
reads a one-value-per-line file; ``qfit.data.channels.load_channels(path,
requests)`` reads channels of a table, MATLAB file or MDF recording
(:mod:`qfit.data.formats`).  Both return :class:`Series`.  See
:mod:`qfit.data.reader` (the text format), :mod:`qfit.data.smooth` (the
filter and its formula) and :mod:`qfit.data.cache` (cache key and location).
"""

from qfit.data.series import Series, load_series

__all__ = ["Series", "load_series"]
