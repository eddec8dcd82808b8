"""Channels of multi-channel files (CSV/TSV, MATLAB, MDF) through the cache.

A project names a channel as ``file:channel``.  The channels a project reads
from one file are loaded together (:func:`load_channels`): each has its own
cache entry, keyed by the file's content digest, the channel's name, the
file's format and the processing options (:mod:`qfit.data.cache`), and the
file is read once, in one pass over the channels that missed the cache
(:func:`qfit.data.formats.read_channels`).  The file is hashed once for all
of them, in background threads while it is parsed.

Processing of a channel, in this order:

1. read it: values and, if the file gives them, strictly increasing sample
   times (a CSV time column, a MATLAB ``t``/``time`` vector, an MDF master);
2. a channel with times drops its missing (NaN) samples: in a table that
   holds channels of several rates, an empty field means "not sampled
   here", and a sample that is not there carries no residual either way;
3. if ``smooth``: the Gaussian filter of :mod:`qfit.data.smooth`, in units
   of samples (as for one-value-per-line files);
4. store values and times in the cache;
5. times that lie on a raster, ``(k + i) * dt`` to within 1e-6 dt, are
   placed exactly there (:func:`qfit.data.series.on_raster`), as the
   samples of a one-value-per-line file are: a logger's timestamps carry
   rounding noise that would otherwise make a recording fit differently
   from the same samples in a text file.

Files below their format's :data:`CACHE_MIN_BYTES` bypass the cache, where
reading them is faster than importing h5py and opening entries; MDF files
never do, since importing asammdf alone takes longer than a cache hit.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from qfit.data.series import Series, _readonly, on_raster
from qfit.data.smooth import SIGMA, TRUNCATE, gaussian_smooth

__all__ = ["ChannelRequest", "load_channels", "CACHE_MIN_BYTES"]

log = logging.getLogger("qfit.data")

#: smaller files of each format are read on every run instead of cached
CACHE_MIN_BYTES = {"csv": 256 * 1024, "mat": 256 * 1024, "mdf": 0}


@dataclass(frozen=True)
class ChannelRequest:
    """One channel of a file, as a control or an output reads it.
    ``sample_time`` places the samples of a channel whose file gives no
    times (``t_i = i * sample_time``)."""

    channel: str
    sample_time: float = 0.0
    smooth: bool = False


class _SharedDigest:
    """The file's content digest, computed once (in background threads from
    the first call of :meth:`start`) for every channel of the file."""

    def __init__(self, path: Path):
        self.path = path
        self._pending = None

    def start(self) -> None:
        from qfit.data.cache import start_digest

        if self._pending is None:
            self._pending = start_digest(self.path)

    def __call__(self) -> tuple[str, int]:
        self.start()
        return self._pending()


def load_channels(path, requests: list[ChannelRequest], *, force: bool = False,
                  progress: Callable[[float], None] | None = None,
                  sigma: float = SIGMA) -> list[Series]:
    """The requested channels of the multi-channel file ``path``, in order.

    ``force`` ignores existing cache entries and rebuilds them.  Raises
    :class:`~qfit.errors.DataError` for a file or channel that cannot be
    read; problems with the cache itself are logged, never raised.
    """
    from qfit.data import formats

    path = Path(path)
    source_format = formats.format_of(path)
    try:
        cached = os.stat(path).st_size >= CACHE_MIN_BYTES[source_format]
    except OSError:
        cached = False   # the reader reports the problem
    if not cached:
        return _read(path, source_format, requests, sigma, progress)

    from qfit.data import cache as _cache

    def key_for(request: ChannelRequest) -> _cache.CacheKey:
        smoothing = (True, sigma, TRUNCATE) if request.smooth else (False, None, None)
        return _cache.CacheKey("", 0, *smoothing, channel=request.channel,
                               source_format=source_format)

    digest = _SharedDigest(path)
    found: dict[int, Series] = {}
    if not force:
        for i, request in enumerate(requests):
            try:
                hit = _cache.lookup(path, key_for(request), digest=digest)
            except OSError:
                hit = None   # the reader reports the problem
            if hit is not None:
                entry, _ = hit
                log.debug("loaded %s:%s from cache %s", path, request.channel, entry.target)
                found[i] = _series(path, request, entry.values, entry.raster or entry.times,
                                   True)
    missed = [i for i in range(len(requests)) if i not in found]
    if missed:
        status = _cache.file_status(path)
        digest.start()   # hashes while the file is parsed
        built = _read(path, source_format, [requests[i] for i in missed], sigma, progress)
        content, size = digest()
        for i, series in zip(missed, built):
            key = replace(key_for(requests[i]), digest=content, size=size)
            where = _cache.write_cache(path, key, series.values, status=status,
                                       times=_stored_times(series))
            if where is not None:
                log.debug("wrote cache %s for %s:%s", where, path, requests[i].channel)
            found[i] = series
    return [found[i] for i in range(len(requests))]


def _read(path: Path, source_format: str, requests, sigma: float, progress) -> list[Series]:
    """Read and process the requested channels (no cache)."""
    from qfit.data.formats import read_channels

    if progress is not None:
        progress(0.0)
    names = list(dict.fromkeys(request.channel for request in requests))
    channels = read_channels(path, names)
    result = []
    for request in requests:
        channel = channels[request.channel]
        values = np.asarray(channel.values, dtype=np.float64)
        times = channel.times
        if times is not None:
            keep = ~np.isnan(values)
            if not keep.all():
                values, times = values[keep], np.asarray(times, dtype=np.float64)[keep]
        if request.smooth:
            values = gaussian_smooth(values, sigma, TRUNCATE)
        result.append(_series(path, request, values, times, False))
    if progress is not None:
        progress(1.0)
    return result


def _stored_times(series: Series):
    """What the cache keeps of a channel's times: None, its raster or them."""
    if not series.timed:
        return None
    return (series.sample_time, series.first_index) if series.regular else series.times()


def _series(path: Path, request: ChannelRequest, values, times, from_cache: bool) -> Series:
    """The channel's Series: on its raster if its times are one (``times``
    may be the raster, ``(interval, first index)``, or None when the file
    gives none), else with its own times."""
    values = _readonly(values)
    if times is None:
        return Series(values, request.sample_time, path, request.smooth, from_cache,
                      channel=request.channel)
    raster = times if isinstance(times, tuple) else on_raster(np.asarray(times))
    if raster is not None:
        return Series(values, raster[0], path, request.smooth, from_cache,
                      channel=request.channel, first_index=raster[1], timed=True)
    return Series(values, 0.0, path, request.smooth, from_cache, _readonly(times),
                  request.channel, timed=True)
