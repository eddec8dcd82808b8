"""Write a wide, logger-like MDF4 file and time how fast asammdf reads from it.

:func:`write_wide_mdf` writes ``n_channels`` float64 channels of
``n_samples`` each at a 1 ms raster through ``asammdf``, ``group_size``
channels per channel group (each group with its own time channel, as a
logger records CAN/ECU rasters).  Channel k is

    y_k(t) = c_k + a_k (sin(2 pi f1_k t + phi1_k) + 0.5 sin(2 pi f2_k t + phi2_k))
             + 0.01 a_k e_k(t),      e_k ~ N(0, 1) white,

with f1_k in [0.01, 0.2] Hz, f2_k in [0.5, 5] Hz and every coefficient
drawn from numpy's PCG64 seeded ``(seed, k)``, so a channel holds the same
samples whatever the group size.  Channels are named ``ch000``, ``ch001``,
... except :data:`REAL_NAMES` (engine, shaft and wheel signals with units and
realistic levels), which sit at :func:`real_positions` -- spread over the
file so that with 10 or 20 channels per group each lies in a group of its
own.  The samples are written in chunks (``MDF.append`` then
``MDF.extend``), so memory stays bounded whatever ``n_samples``.

Run as a script, it writes one file per group size and times reading the
8 :data:`REAL_NAMES` channels with asammdf alone -- the baseline a cache of
parsed channels has to beat:

* ``open+select``: ``MDF(path).select(names)``;
* ``channels=``: ``MDF(path, channels=names).select(names)``, asammdf's
  selective loading (only those channels' metadata is read at open).

Each is timed once with the file's pages dropped from the page cache
(``posix_fadvise(DONTNEED)``: "cold", as a file just copied from a logger
and not read since), then as the median of ``--repeat`` runs with the file in
the page cache ("warm").  The read samples are checked against the
generator.

    OMP_NUM_THREADS=1 python benchmarks/mdfgen.py [--channels 200]
        [--samples 1000000] [--group-sizes 200,20,10] [--repeat 3]
        [--dir DIR] [--keep]

The default files are about 1.6 GB each; each is deleted after its timing
unless ``--keep``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SAMPLE_TIME = 0.001
#: samples per append/extend call
CHUNK = 250_000
#: name -> (unit, level, amplitude) of the channels with realistic names
REAL_CHANNELS = {
    "n_mot": ("rpm", 2000.0, 800.0),
    "M_mot_calc": ("Nm", 50.0, 60.0),
    "M_cs": ("Nm", 150.0, 180.0),
    "n_cs": ("rpm", 1250.0, 500.0),
    "M_ss": ("Nm", 450.0, 550.0),
    "n_ss": ("rpm", 400.0, 160.0),
    "v_wh_front_avg": ("km/h", 60.0, 25.0),
    "v_wh_rear_avg": ("km/h", 60.0, 25.0),
}
REAL_NAMES = tuple(REAL_CHANNELS)


def real_positions(n_channels: int) -> list[int]:
    """Channel indices of :data:`REAL_NAMES`: evenly spread, off the group edges."""
    if n_channels < len(REAL_NAMES):
        raise ValueError(f"need at least {len(REAL_NAMES)} channels, not {n_channels}")
    stride = n_channels // len(REAL_NAMES)
    return [i * stride + (stride * 7) // 25 for i in range(len(REAL_NAMES))]


def channel_names(n_channels: int) -> list[str]:
    names = [f"ch{k:03d}" for k in range(n_channels)]
    for k, name in zip(real_positions(n_channels), REAL_NAMES):
        names[k] = name
    return names


class ChannelSource:
    """Samples of channel ``k``, chunk by chunk, from its own PCG64 stream."""

    def __init__(self, k: int, name: str, seed: int):
        self.rng = np.random.Generator(np.random.PCG64([seed, k]))
        unit, level, amplitude = REAL_CHANNELS.get(
            name, ("", self.rng.uniform(-100.0, 100.0), self.rng.uniform(1.0, 50.0)))
        self.unit, self.level, self.amplitude = unit, level, amplitude
        self.f1, self.f2 = self.rng.uniform(0.01, 0.2), self.rng.uniform(0.5, 5.0)
        self.phi1, self.phi2 = self.rng.uniform(0.0, 2 * np.pi, 2)

    def samples(self, t: np.ndarray) -> np.ndarray:
        smooth = (np.sin(2 * np.pi * self.f1 * t + self.phi1)
                  + 0.5 * np.sin(2 * np.pi * self.f2 * t + self.phi2))
        noise = 0.01 * self.rng.standard_normal(t.size)
        return self.level + self.amplitude * (smooth + noise)


def expected_samples(name: str, n_channels: int, n_samples: int, seed: int = 0) -> np.ndarray:
    """What :func:`write_wide_mdf` writes into channel ``name``."""
    k = channel_names(n_channels).index(name)
    source = ChannelSource(k, name, seed)
    return np.concatenate([source.samples(t) for t in _chunks(n_samples)])


def _chunks(n_samples: int):
    for start in range(0, n_samples, CHUNK):
        yield np.arange(start, min(start + CHUNK, n_samples)) * SAMPLE_TIME


def _write_group(mdf, names: list[str], first: int, n_samples: int, seed: int) -> None:
    from asammdf import Signal

    sources = [ChannelSource(first + j, name, seed) for j, name in enumerate(names)]
    index = None
    for t in _chunks(n_samples):
        columns = [s.samples(t) for s in sources]
        if index is None:
            ms = f"{SAMPLE_TIME * 1000:g} ms"
            signals = [Signal(c, t, name=name, unit=s.unit)
                       for c, name, s in zip(columns, names, sources)]
            index = mdf.append(signals, acq_name=f"raster {ms} #{first // len(names)}",
                               comment=f"{ms} raster", common_timebase=True)
        else:
            mdf.extend(index, [(t, None)] + [(c, None) for c in columns])


def write_wide_mdf(path, n_channels: int = 200, n_samples: int = 1_000_000,
                   group_size: int = 20, seed: int = 0) -> Path:
    """Write the wide MDF4 file (see the module docstring); return its path."""
    from asammdf import MDF

    if group_size < 1 or n_samples < 1:
        raise ValueError("group_size and n_samples must be at least 1")
    path = Path(path)
    names = channel_names(n_channels)
    mdf = MDF(version="4.10", temporary_folder=str(path.parent))
    try:
        for first in range(0, n_channels, group_size):
            _write_group(mdf, names[first:first + group_size], first, n_samples, seed)
        mdf.save(path, overwrite=True)
    finally:
        mdf.close()
    return path


# ----------------------------------------------------------------------------- timing

def drop_from_page_cache(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def read_open_select(path: Path, names) -> list:
    from asammdf import MDF

    mdf = MDF(path)
    try:
        return [s.samples for s in mdf.select(list(names))]
    finally:
        mdf.close()


def read_selective(path: Path, names) -> list:
    from asammdf import MDF

    mdf = MDF(path, channels=list(names))
    try:
        return [s.samples for s in mdf.select(list(names))]
    finally:
        mdf.close()


READERS = {"open+select": read_open_select, "channels=": read_selective}


def time_reads(path: Path, repeat: int) -> dict[str, tuple[float, float, list]]:
    """{reader: (cold seconds, warm median seconds, samples read)}."""
    results = {}
    for label, reader in READERS.items():
        drop_from_page_cache(path)
        start = time.perf_counter()
        samples = reader(path, REAL_NAMES)
        cold = time.perf_counter() - start
        warm = []
        for _ in range(repeat):
            start = time.perf_counter()
            reader(path, REAL_NAMES)
            warm.append(time.perf_counter() - start)
        results[label] = (cold, statistics.median(warm), samples)
    return results


def check_samples(samples: list, n_channels: int, n_samples: int, seed: int) -> None:
    for name, got in zip(REAL_NAMES, samples):
        if not np.array_equal(got, expected_samples(name, n_channels, n_samples, seed)):
            raise SystemExit(f"mdfgen: channel {name} does not read back as written")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--channels", type=int, default=200)
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--group-sizes", default="200,20,10")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--dir", default=None, help="folder for the files (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the files")
    args = parser.parse_args(argv)
    folder = Path(args.dir or tempfile.mkdtemp(prefix="qfit-mdfgen-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"{args.channels} channels x {args.samples} samples (float64), reading "
          f"{len(REAL_NAMES)} channels: {', '.join(REAL_NAMES)}")
    print(f"{'group size':>10} {'groups':>6} {'write s':>8} {'size MB':>8}   "
          + "   ".join(f"{label + ' cold/warm s':>24}" for label in READERS))
    try:
        for size in (int(s) for s in args.group_sizes.split(",")):
            path = folder / f"wide_{args.channels}x{args.samples}_g{size}.mf4"
            start = time.perf_counter()
            write_wide_mdf(path, args.channels, args.samples, size)
            written = time.perf_counter() - start
            reads = time_reads(path, args.repeat)
            check_samples(reads["channels="][2], args.channels, args.samples, 0)
            groups = -(-args.channels // size)
            cells = "   ".join(f"{cold:>11.3f} / {warm:<10.3f}" for cold, warm, _ in reads.values())
            print(f"{size:>10} {groups:>6} {written:>8.1f} {path.stat().st_size / 1e6:>8.1f}   {cells}",
                  flush=True)
            if not args.keep:
                path.unlink()
    finally:
        if not args.keep and args.dir is None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
