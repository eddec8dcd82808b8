"""HDF5 read-through cache of processed measurement data.

The cache is never the source of truth: a cache entry is used only if its key
matches exactly, otherwise the text file is parsed again.

Key
---
* the content digest of the data file (see :func:`digest_bytes`; SHA-256 over
  the bytes, never the mtime) and its size,
* every processing option: smoothing on/off and, when on, sigma and truncation,
* :data:`FORMAT_VERSION` of the cache layout and of the processing code.

The key is stored in the HDF5 file's attributes and compared on every load.

Skipping the hash when the file provably did not change
-------------------------------------------------------
Hashing the text is most of the cost of a cached load.  Each entry also
records the data file's status (size, mtime, ctime, inode, device) as taken
just before the file was read, and the time it was taken.  If the status is
unchanged *and* both the mtime and the ctime were at least
:data:`RACY_MARGIN_NS` older than that moment, the content cannot have
changed since it was hashed: every write, ``touch`` or ``os.utime`` sets the
ctime to the current time, which then differs from the recorded one.  (A file
modified within the margin before it was read is "racy", as git calls it,
and is always hashed.)  Any difference in status means the content is
hashed and compared as usual: the key stays the content digest.
A CRC-32 of the stored values guards against corruption inside the data
block (the values are read with a plain file read at the dataset's offset,
which releases the GIL so the content hash runs in parallel); a file HDF5 cannot open, with missing attributes or a wrong shape or
checksum is reported with a warning and rebuilt.

Location (first match wins)
---------------------------
1. ``$QFIT_CACHE_DIR`` if set and non-empty -- overrides everything; files are
   named ``<data file name>-<16 hex digits of SHA-256 of its absolute path>.<variant>.h5``;
2. ``<data dir>/.qfit-cache/<data file name>.<variant>.h5``;
3. if (2) cannot be written (read-only folder, full disk ...):
   ``${XDG_CACHE_HOME:-~/.cache}/qfit/`` with the path-derived name as in (1).

``<variant>`` is ``raw`` or ``gauss<sigma>`` (``gauss2``), so a project that
uses the same file smoothed and unsmoothed keeps both entries.  Readers look
at every candidate; writers try them in order.  Writes go to a temporary file
in the target directory followed by :func:`os.replace`, so concurrent
processes (``make -j``) never see a partial file and the last writer wins.
The temporary files are locked while they are written; a writer first
removes the unlocked ones that killed runs left in its folder
(:func:`qfit.atomic.remove_orphans`).
Failure to write any cache is a warning; the data is still returned.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from qfit.paths import ENV_CACHE_DIR, user_cache_dir

__all__ = [
    "FORMAT_VERSION", "CacheKey", "cache_candidates", "digest_bytes",
    "digest_file", "lookup", "read_cache", "start_digest", "write_cache",
]

log = logging.getLogger("qfit.data")

FORMAT_VERSION = 1
#: a recorded status is trusted only if mtime and ctime were this much older
#: than the moment the status was taken (coarse timestamps, clock steps)
RACY_MARGIN_NS = 2_000_000_000
CACHE_SUBDIR = ".qfit-cache"

# --------------------------------------------------------------------------
# Content digest
# --------------------------------------------------------------------------
# Files of at least _SPLIT_MIN bytes are hashed as _SEGMENTS independent
# segments (in threads: hashlib releases the GIL) and the segment digests are
# hashed again together with the size.  The definition is fixed, the number of
# threads is not, so the digest is the same on every machine.
_SEGMENTS = 4
_SPLIT_MIN = 1 << 20
_READ_BLOCK = 1 << 20
_DIGEST_TAG = b"qfit-sha256x4-v1"


def _segment_bounds(size: int) -> list[tuple[int, int]]:
    if size < _SPLIT_MIN:
        return [(0, size)]
    cuts = [size * i // _SEGMENTS for i in range(_SEGMENTS + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def _combine(size: int, parts: list[bytes]) -> str:
    h = hashlib.sha256(_DIGEST_TAG)
    h.update(size.to_bytes(8, "little"))
    for part in parts:
        h.update(part)
    return h.hexdigest()


def _map(fn, items):
    if len(items) == 1:
        return [fn(items[0])]
    workers = min(len(items), os.cpu_count() or 1)
    if workers <= 1:
        return [fn(item) for item in items]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))


def digest_bytes(data) -> str:
    """Content digest (hex) of an in-memory file content."""
    view = memoryview(data).cast("B")
    size = len(view)
    parts = _map(lambda ab: hashlib.sha256(view[ab[0]:ab[1]]).digest(),
                 _segment_bounds(size))
    return _combine(size, parts)


def _segment_digest(path, start: int, stop: int) -> bytes:
    h = hashlib.sha256()
    buf = bytearray(min(_READ_BLOCK, max(stop - start, 1)))
    view = memoryview(buf)
    with open(path, "rb", buffering=0) as fh:
        fh.seek(start)
        remaining = stop - start
        while remaining > 0:
            got = fh.readinto(view[:min(remaining, len(buf))])
            if not got:
                break
            h.update(view[:got])
            remaining -= got
    return h.digest()


def start_digest(path):
    """Start hashing the file at ``path`` in background threads.

    Returns a function that waits and returns ``(digest, size)``, so the
    caller can do other work (read the cache) meanwhile.  OSError (file
    missing, unreadable) is raised either here or by the returned function.
    """
    size = os.stat(path).st_size
    bounds = _segment_bounds(size)
    workers = min(len(bounds), os.cpu_count() or 1)
    if workers <= 1:
        parts = [_segment_digest(path, a, b) for a, b in bounds]
        return lambda: (_combine(size, parts), size)
    pool = ThreadPoolExecutor(max_workers=workers)
    futures = [pool.submit(_segment_digest, path, a, b) for a, b in bounds]
    pool.shutdown(wait=False)
    return lambda: (_combine(size, [f.result() for f in futures]), size)


def digest_file(path) -> tuple[str, int]:
    """``(digest, size)`` of the file at ``path``, streamed in blocks.

    Equal to ``(digest_bytes(data), len(data))`` for its content ``data`` if
    the file does not change while it is read.
    """
    return start_digest(path)()


# --------------------------------------------------------------------------
# Key and location
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class CacheKey:
    """Everything the cached values depend on."""

    digest: str
    size: int
    smooth: bool
    sigma: float | None = None
    truncate: float | None = None
    #: the channel of a multi-channel file and the file's format (None: a
    #: one-value-per-line file)
    channel: str | None = None
    source_format: str | None = None

    @property
    def variant(self) -> str:
        processing = f"gauss{self.sigma:g}" if self.smooth else "raw"
        if self.channel is None:
            return processing
        return f"{_channel_tag(self.channel)}.{processing}"

    def options(self) -> str:
        """The processing options as a canonical JSON string."""
        options = {
            "format": FORMAT_VERSION,
            "digest": "sha256x4",
            "smooth": self.smooth,
            "sigma": self.sigma if self.smooth else None,
            "truncate": self.truncate if self.smooth else None,
        }
        if self.channel is not None:
            options.update(channel=self.channel, source_format=self.source_format)
        return json.dumps(options, sort_keys=True)


#: characters a channel name keeps in a cache file name
_SAFE = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


def _channel_tag(channel: str) -> str:
    """A file-name-safe, collision-free tag of a channel name: its safe
    characters (at most 40) and 8 hex digits of its SHA-256."""
    readable = "".join(c if c in _SAFE else "_" for c in channel[:40])
    return f"{readable}-{hashlib.sha256(channel.encode('utf-8', 'surrogateescape')).hexdigest()[:8]}"


def _path_tag(path: Path) -> str:
    absolute = str(Path(path).resolve())
    return hashlib.sha256(absolute.encode("utf-8", "surrogateescape")).hexdigest()[:16]


def cache_candidates(path, variant: str, env=None) -> list[Path]:
    """Cache file locations for data file ``path``, in order of preference.

    ``env`` defaults to ``os.environ`` (a mapping, for tests).
    """
    env = os.environ if env is None else env
    path = Path(path)
    absolute = path.resolve()
    tagged = f"{absolute.name}-{_path_tag(absolute)}.{variant}.h5"
    if env.get(ENV_CACHE_DIR):
        return [user_cache_dir(env) / tagged]
    beside = absolute.parent / CACHE_SUBDIR / f"{absolute.name}.{variant}.h5"
    return [beside, user_cache_dir(env) / tagged]


# --------------------------------------------------------------------------
# Reading and writing
# --------------------------------------------------------------------------

class CorruptCache(Exception):
    """A cache file that exists but cannot be trusted."""


@dataclass(frozen=True, eq=False)
class CacheEntry:
    """What a cache file holds: the values (and the sample times of a
    channel that has them), the source's content digest, where the entry
    lies and the source's file status when it was read."""

    values: np.ndarray
    times: np.ndarray | None
    digest: str
    target: Path
    status: list | None
    status_ns: int
    #: (interval, first index) of times on a raster, stored instead of them
    raster: tuple[float, int] | None = None


def _h5file(name, mode):
    import h5py

    # No HDF5 file locks: atomic os.replace makes them unnecessary, and they
    # fail on some network file systems.
    return h5py.File(name, mode, locking=False)


def _checksum(values: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(values, dtype="<f8").view(np.uint8))


def file_status(path) -> tuple[list[int], int]:
    """(size, mtime_ns, ctime_ns, inode, device) of ``path`` and when it was taken."""
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev], time.time_ns()


def status_proves_unchanged(stored, taken_ns: int, current) -> bool:
    """True if the recorded status shows the file cannot have changed since."""
    if stored is None or list(stored) != list(current):
        return False
    _, mtime, ctime, _, _ = stored
    return mtime < taken_ns - RACY_MARGIN_NS and ctime < taken_ns - RACY_MARGIN_NS


def _read_one(target: Path, options: str, size: int):
    """``(values, digest, stored status, status time)`` from ``target`` if its
    options and source size match; None if it is absent or stale.

    Raises CorruptCache for a file that is present but unusable.
    """
    if not target.is_file():
        return None
    try:
        with _h5file(target, "r") as fh:
            attrs = fh.attrs
            try:
                version = int(attrs["qfit_format"])
            except KeyError:
                raise CorruptCache("not a qfit cache file (no format attribute)")
            if version != FORMAT_VERSION:
                log.debug("cache %s has format %s, want %s", target, version,
                          FORMAT_VERSION)
                return None
            try:
                stored_options = _text(attrs["options"])
                digest = _text(attrs["content_digest"])
                stored_size = int(attrs["source_size"])
                checksum = int(attrs["values_crc32"])
                dataset = fh["values"]
            except KeyError as exc:
                raise CorruptCache(f"missing entry {exc}") from None
            if stored_options != options or stored_size != size:
                log.debug("cache %s is stale", target)
                return None
            stored_status = (json.loads(_text(attrs["source_status"]))
                             if "source_status" in attrs else None)
            status_ns = int(attrs["source_status_ns"]) if "source_status_ns" in attrs else 0
            values = _dataset_values(target, dataset)
            times = None
            raster = None
            if "raster_interval" in attrs:
                raster = (float(attrs["raster_interval"]), int(attrs["raster_first"]))
                if _checksum(np.array(raster, dtype=float)) != int(attrs["raster_crc32"]):
                    raise CorruptCache("checksum mismatch in the raster of the times")
            if "times" in fh:
                times = _dataset_values(target, fh["times"])
                if times.shape != values.shape:
                    raise CorruptCache(f"times have shape {times.shape}, values {values.shape}")
                checksum ^= int(attrs["times_crc32"]) << 32
    except CorruptCache:
        raise
    except FileNotFoundError:
        return None
    except Exception as exc:  # h5py raises OSError, KeyError, RuntimeError ...
        raise CorruptCache(f"{type(exc).__name__}: {exc}") from None
    if _checksum(values) ^ (0 if times is None else _checksum(times) << 32) != checksum:
        raise CorruptCache("checksum mismatch in the stored values")
    return CacheEntry(values, times, digest, target, stored_status, status_ns, raster)


def _dataset_values(target: Path, dataset) -> np.ndarray:
    """A 1-D float64 dataset's values, by a plain file read where it can."""
    if dataset.ndim != 1 or dataset.dtype != np.float64:
        raise CorruptCache(f"{dataset.name} has shape {dataset.shape} and type {dataset.dtype}")
    offset = _raw_offset(dataset)
    if offset is None:
        return dataset[()]
    return _read_raw(target, offset, dataset.shape[0])


def _raw_offset(dataset) -> int | None:
    """File offset of a contiguous, unfiltered little-endian float64 dataset
    (how :func:`_write_one` stores it), else None."""
    if dataset.chunks is not None or dataset.dtype != np.dtype("<f8"):
        return None
    try:
        return dataset.id.get_offset()
    except Exception:
        return None


def _read_raw(target: Path, offset: int, count: int) -> np.ndarray:
    """Read the values bytes directly: a plain file read releases the GIL
    (h5py does not), so the content hash threads keep running meanwhile."""
    values = np.empty(count, dtype="<f8")
    view = memoryview(values).cast("B")
    with open(target, "rb", buffering=0) as fh:
        fh.seek(offset)
        done = 0
        while done < len(view):
            got = fh.readinto(view[done:])
            if not got:
                raise CorruptCache(f"file ends inside the values ({done} of "
                                   f"{len(view)} bytes)")
            done += got
    return values


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _entries(path, key: CacheKey, size: int, env) -> list[CacheEntry]:
    """Usable entries for ``path`` and the options of ``key`` (any digest)."""
    found = []
    for target in cache_candidates(path, key.variant, env):
        try:
            entry = _read_one(target, key.options(), size)
        except CorruptCache as exc:
            log.warning("cache file %s is corrupt (%s); rebuilding it", target, exc)
            continue
        except OSError as exc:  # e.g. permission denied on stat
            log.debug("cannot read cache %s: %s", target, exc)
            continue
        if entry is not None:
            found.append(entry)
    return found


def read_cache(path, key: CacheKey, env=None) -> tuple[np.ndarray, Path] | None:
    """The cached values for data file ``path`` and ``key``, or None.

    A corrupt cache file is logged as a warning and skipped (the caller
    rebuilds and overwrites it).
    """
    for entry in _entries(path, key, key.size, env):
        if entry.digest == key.digest:
            return entry.values, entry.target
    return None


def lookup(path, key: CacheKey, env=None, digest=None):
    """Find the cache entry of ``path``.

    ``key`` gives the processing options (its digest and size are ignored).
    Returns ``(entry, full_key)`` on a hit, None on a miss.  An entry whose
    recorded file status proves the file unchanged (see the module
    docstring) is used without hashing; otherwise the file is hashed (by
    ``digest()``, which returns ``(digest, size)``, when given: several
    channels of one file share one hash) and compared.  OSError from reading ``path`` propagates.
    """
    status, _ = file_status(path)
    size = status[0]
    entries = _entries(path, key, size, env)
    if not entries:
        return None   # nothing to compare: no need to hash
    for entry in entries:
        if status_proves_unchanged(entry.status, entry.status_ns, status):
            return entry, replace(key, digest=entry.digest, size=size)
    found, size = digest() if digest is not None else digest_file(path)
    for entry in entries:
        if entry.digest == found:
            return entry, replace(key, digest=found, size=size)
    return None


def _make_temp(directory: Path, name: str):
    """Create the cache directory and a locked temporary file in it for the
    cache file ``name`` (:class:`qfit.atomic.PendingFile`), after removing
    the ones killed runs left there."""
    from qfit.atomic import PendingFile, remove_orphans

    directory.mkdir(parents=True, exist_ok=True)
    remove_orphans(directory, legacy_targets=lambda target: target.endswith(".h5"))
    return PendingFile(directory / name)


def _current_umask() -> int:
    try:  # Linux: read it without changing it (os.umask is not thread-safe)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def _write_one(target: Path, key: CacheKey, values: np.ndarray, times, source,
               status=None) -> None:
    pending = _make_temp(target.parent, target.name)
    tmp = pending.tmp
    try:
        # HDF5 truncates the file in place: the inode and its lock stay
        with _h5file(tmp, "w") as fh:
            fh.attrs["qfit_format"] = FORMAT_VERSION
            fh.attrs["options"] = key.options()
            fh.attrs["content_digest"] = key.digest
            fh.attrs["source_size"] = key.size
            fh.attrs["source_path"] = str(source)
            fh.attrs["values_crc32"] = _checksum(values)
            if status is not None:
                fh.attrs["source_status"] = json.dumps(status[0])
                fh.attrs["source_status_ns"] = status[1]
            fh.create_dataset("values", data=np.asarray(values, dtype=np.float64))
            if isinstance(times, tuple):    # a raster: (interval, first index)
                fh.attrs["raster_interval"] = float(times[0])
                fh.attrs["raster_first"] = int(times[1])
                fh.attrs["raster_crc32"] = _checksum(np.array(times, dtype=float))
            elif times is not None:
                fh.attrs["times_crc32"] = _checksum(times)
                fh.create_dataset("times", data=np.asarray(times, dtype=np.float64))
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; share like a normal file
        pending.commit()
    except BaseException:
        pending.discard()
        raise


def write_cache(path, key: CacheKey, values: np.ndarray, env=None,
                status=None, times=None) -> Path | None:
    """Store ``values`` (and a channel's sample ``times``: an array, or
    ``(interval, first index)`` of a raster) in the first writable
    candidate; return where, or None.  ``status`` is
    :func:`file_status` taken before the file was read.

    Never raises for I/O problems: if no location can be written a warning is
    logged and None returned.
    """
    failures = []
    for target in cache_candidates(path, key.variant, env):
        try:
            _write_one(target, key, values, times, path, status)
        except Exception as exc:  # OSError, or h5py errors while writing
            log.debug("cannot write cache %s: %s", target, exc)
            failures.append(f"{target.parent}: {exc}")
            continue
        return target
    log.warning("could not write a data cache for %s (%s); continuing without "
                "it (set %s to a writable folder)", path, "; ".join(failures),
                ENV_CACHE_DIR)
    return None
