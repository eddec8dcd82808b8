"""Measurement data: text files -> arrays, Gaussian smoothing, HDF5 cache.

``load_series(path, sample_time, smooth=False, *, force=False, progress=None)``
returns a :class:`Series`.  See :mod:`qfit.data.reader` (file format),
:mod:`qfit.data.smooth` (the filter and its formula) and
:mod:`qfit.data.cache` (cache key and location).
"""

from qfit.data.series import Series, load_series

__all__ = ["Series", "load_series"]
