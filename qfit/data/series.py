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
from dataclasses import dataclass, replace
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
    """One measured signal: its values and where they lie in time.

    Samples on a raster lie at ``t_i = (first_index + i) * sample_time``: a
    one-value-per-line file (``first_index`` 0), a channel whose file gives
    no times, and a channel whose times are such a raster to within
    :data:`RASTER_RTOL` of the interval (:func:`on_raster`: loggers record
    at fixed rates, and the rounding of their timestamps is noise).  Other
    channels have their own, strictly increasing ``sample_times`` (and
    ``sample_time`` 0).  ``timed`` tells whether the file gave the times.
    ``values`` is a read-only float64 array; NaN marks a missing sample.
    ``from_cache`` tells whether the values came from the HDF5 cache;
    ``channel`` is the channel's name in a multi-channel file.
    """

    values: np.ndarray
    sample_time: float
    path: Path
    smooth: bool = False
    from_cache: bool = False
    sample_times: np.ndarray | None = None
    channel: str | None = None
    first_index: int = 0
    timed: bool = False

    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    @property
    def regular(self) -> bool:
        """Whether the samples lie on a raster."""
        return self.sample_times is None

    @property
    def t_start(self) -> float:
        """Time of the first sample."""
        if not self.regular:
            return float(self.sample_times[0])
        return self.first_index * self.sample_time

    @property
    def t_end(self) -> float:
        """Time of the last sample."""
        if not self.regular:
            return float(self.sample_times[-1])
        return (self.first_index + self.n_samples - 1) * self.sample_time

    @property
    def spacing(self) -> float:
        """The sample time, or the median sample interval off a raster."""
        if self.regular:
            return self.sample_time
        if self.n_samples < 2:
            return 0.0
        return float(np.median(np.diff(self.sample_times)))

    @property
    def missing(self) -> np.ndarray:
        """Boolean mask of the missing (NaN) samples."""
        return np.isnan(self.values)

    @property
    def name(self) -> str:
        """The file and channel as the project names them, for messages."""
        return f"{self.path}:{self.channel}" if self.channel is not None else str(self.path)

    def times(self) -> np.ndarray:
        """Sample times: ``(first_index + i) * sample_time`` (exact products,
        no accumulation) or the file's own."""
        if not self.regular:
            return self.sample_times
        index = np.arange(self.n_samples, dtype=np.float64)
        if self.first_index:
            index += self.first_index
        return index * self.sample_time

    def positions(self, tau) -> np.ndarray:
        """Fractional sample index of each time ``tau``: ``tau / sample_time
        - first_index`` or, off a raster, ``i + (tau - t_i) / (t_{i+1} -
        t_i)`` for t_i <= tau < t_{i+1} (extrapolated with the first and last
        interval outside the samples)."""
        tau = np.asarray(tau, dtype=float)
        if self.regular:
            position = tau / self.sample_time
            return position - self.first_index if self.first_index else position
        times = self.sample_times
        if times.size < 2:
            return np.where(tau == times[0], 0.0, np.where(tau < times[0], -np.inf, np.inf))
        lower = np.clip(np.searchsorted(times, tau, side="right") - 1, 0, times.size - 2)
        with np.errstate(invalid="ignore", over="ignore"):
            return lower + (tau - times[lower]) / (times[lower + 1] - times[lower])

    def window(self, lo: float, hi: float) -> "Series":
        """The samples at times in [lo, hi]: itself if that is all of them
        (their times unchanged)."""
        times = self.times()
        first = int(np.searchsorted(times, lo, side="left"))
        last = int(np.searchsorted(times, hi, side="right"))
        if first == 0 and last == self.n_samples:
            return self
        if self.regular:
            return replace(self, values=self.values[first:last],
                           first_index=self.first_index + first)
        return replace(self, values=self.values[first:last],
                       sample_times=_readonly(times[first:last]))

    def shifted(self, offset: float) -> "Series":
        """The series with every sample time moved by ``offset`` (itself for
        0); a raster stays one when ``offset`` is a whole number of its
        intervals (to within RASTER_RTOL)."""
        if offset == 0:
            return self
        if self.regular:
            steps = round(offset / self.sample_time)
            if abs(offset - steps * self.sample_time) <= RASTER_RTOL * self.sample_time:
                return replace(self, first_index=self.first_index + steps)
        return replace(self, sample_time=0.0, first_index=0,
                       sample_times=_readonly(self.times() + offset))

    def scaled(self, gain: float) -> "Series":
        """The series with every value multiplied by ``gain`` (itself for 1)."""
        if gain == 1.0:
            return self
        return replace(self, values=_readonly(self.values * gain))

    def __repr__(self) -> str:
        channel = f", channel={self.channel!r}" if self.channel is not None else ""
        timing = (f"t={self.t_start!r}..{self.t_end!r}" if not self.regular
                  else f"sample_time={self.sample_time!r}")
        if self.regular and self.first_index:
            timing += f", first_index={self.first_index}"
        return (f"Series(path={str(self.path)!r}{channel}, n_samples={self.n_samples}, "
                f"{timing}, smooth={self.smooth}, from_cache={self.from_cache})")


#: sample times within this fraction of the interval of a raster lie on it
RASTER_RTOL = 1e-6
#: significant digits a raster's interval is rounded to (0.001, not
#: 0.0010000000000000009 from the timestamps' rounding)
RASTER_DIGITS = 12


def on_raster(times: np.ndarray) -> tuple[float, int] | None:
    """``(sample_time, first_index)`` if ``times[i] = (first_index + i) *
    sample_time`` to within RASTER_RTOL of sample_time, for the interval
    rounded to RASTER_DIGITS significant digits; else None."""
    n = times.size
    if n < 2:
        return None
    interval = float(f"{(times[-1] - times[0]) / (n - 1):.{RASTER_DIGITS}g}")
    if not interval > 0:
        return None
    first = round(float(times[0]) / interval)
    index = np.arange(n, dtype=np.float64)
    index += first
    if np.max(np.abs(times - index * interval)) > RASTER_RTOL * interval:
        return None
    return interval, first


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
            entry, _ = hit
            log.debug("loaded %s from cache %s", path, entry.target)
            return Series(_readonly(entry.values), sample_time, path, smooth, True)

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

