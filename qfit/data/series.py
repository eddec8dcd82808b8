"""Series and load_series: read, optionally smooth, and cache a data file.

Processing (in this order):

1. parse the text file (:mod:`qfit.data.reader`): values ``y_i``, sample ``i``
   at ``t_i = i * sample_time``, NaN for missing samples;
2. if ``smooth``: normalized Gaussian convolution in sample units
   (:mod:`qfit.data.smooth`)

   ``y~_i = sum_k g_k w_{i-k} y_{i-k} / sum_k g_k w_{i-k}`` for finite ``y_i``
   (``w = 1`` for finite samples, ``0`` for NaN and outside the series;
   ``g_k`` the normalized Gaussian with sigma = 2 samples, cut at 4 sigma),
   NaN where ``y_i`` is NaN;
3. store the result in the HDF5 cache (:mod:`qfit.data.cache`), keyed by the
   file's content digest and all options above.

Files smaller than :data:`CACHE_MIN_BYTES` (256 KiB, about 25,000 samples)
bypass the cache: parsing one takes at most 3 ms, less than importing h5py
(25 ms or more) and opening an entry, so a cache would make them slower.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from qfit.data.reader import parse_bytes, read_bytes
from qfit.data.smooth import SIGMA, TRUNCATE, gaussian_smooth

__all__ = ["Series", "load_series"]

log = logging.getLogger("qfit.data")

# Share of the progress bar per build stage (hash, parse, smooth, write).
_P_PARSE = (0.02, 0.85)
_P_SMOOTH = 0.92

#: smaller data files are parsed on every run instead of cached (module doc)
CACHE_MIN_BYTES = 256 * 1024


@dataclass(frozen=True, eq=False)
class Series:
    """One measured output signal, sampled at ``t_i = i * sample_time``.

    ``values`` is a read-only float64 array; NaN marks a missing sample.
    ``from_cache`` tells whether the values came from the HDF5 cache.
    """

    values: np.ndarray
    sample_time: float
    path: Path
    smooth: bool = False
    from_cache: bool = False

    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    @property
    def t_end(self) -> float:
        """Time of the last sample, ``(n_samples - 1) * sample_time``."""
        return (self.n_samples - 1) * self.sample_time

    @property
    def missing(self) -> np.ndarray:
        """Boolean mask of the missing (NaN) samples."""
        return np.isnan(self.values)

    def times(self) -> np.ndarray:
        """Sample times ``i * sample_time`` (exact products, no accumulation)."""
        return np.arange(self.n_samples, dtype=np.float64) * self.sample_time

    def __repr__(self) -> str:
        return (f"Series(path={str(self.path)!r}, n_samples={self.n_samples}, "
                f"sample_time={self.sample_time!r}, smooth={self.smooth}, "
                f"from_cache={self.from_cache})")


def _readonly(values: np.ndarray) -> np.ndarray:
    values = np.ascontiguousarray(values, dtype=np.float64)
    values.flags.writeable = False
    return values


def load_series(path, sample_time: float, smooth: bool = False, *,
                force: bool = False,
                progress: Callable[[float], None] | None = None,
                sigma: float = SIGMA) -> Series:
    """Load a measurement data file, using or refreshing its HDF5 cache.

    ``sample_time`` > 0 is the time between samples.  ``smooth`` applies the
    Gaussian filter (kernel width ``sigma`` samples).  ``force`` ignores any
    existing cache entry and rebuilds it (the CLI's ``-F``).  ``progress``, if
    given, is called with fractions in [0, 1] while a cache entry is built; it
    is not called on a cache hit.

    Raises :class:`~qfit.errors.DataError` for an unreadable or malformed file
    and ValueError for a non-positive ``sample_time`` or ``sigma``.  Problems
    with the cache itself are logged (logger ``qfit.data``), never raised.
    """
    sample_time = float(sample_time)
    if not (math.isfinite(sample_time) and sample_time > 0):
        raise ValueError(f"sample_time must be a positive number, got {sample_time!r}")
    smooth = bool(smooth)
    sigma = float(sigma)
    if smooth and not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a positive number, got {sigma!r}")
    path = Path(path)

    try:
        cached = os.stat(path).st_size >= CACHE_MIN_BYTES
    except OSError:
        cached = True  # read_bytes below reports the problem properly
    if not cached:
        values = parse_bytes(read_bytes(path), path)
        if smooth:
            values = gaussian_smooth(values, sigma, TRUNCATE)
        return Series(_readonly(values), sample_time, path, smooth, False)

    # imported here: small files never need the cache (hashlib, threads, h5py)
    from qfit.data import cache as _cache

    def key_for(digest: str, size: int) -> _cache.CacheKey:
        if smooth:
            return _cache.CacheKey(digest, size, True, sigma, TRUNCATE)
        return _cache.CacheKey(digest, size, False)

    if not force:
        try:
            hit = _cache.lookup(path, key_for("", 0))
        except OSError:
            hit = None  # read_bytes below reports the problem properly
        if hit is not None:
            values, where, _ = hit
            log.debug("loaded %s from cache %s", path, where)
            return Series(_readonly(values), sample_time, path, smooth, True)

    try:
        status = _cache.file_status(path)
    except OSError:
        status = None  # read_bytes reports it
    data = read_bytes(path)
    key = key_for(_cache.digest_bytes(data), len(data))  # what we actually parse
    report = _scaled(progress, *_P_PARSE)
    if progress is not None:
        progress(0.0)
    values = parse_bytes(data, path, report)
    del data
    if smooth:
        values = gaussian_smooth(values, sigma, TRUNCATE)
        if progress is not None:
            progress(_P_SMOOTH)
    where = _cache.write_cache(path, key, values, status=status)
    if where is not None:
        log.debug("wrote cache %s for %s", where, path)
    if progress is not None:
        progress(1.0)
    return Series(_readonly(values), sample_time, path, smooth, False)


def _scaled(progress, lo: float, hi: float):
    if progress is None:
        return None
    return lambda fraction: progress(lo + (hi - lo) * fraction)

