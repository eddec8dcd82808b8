"""Benchmark qfit.data: first load (parse + smooth + write cache) vs cached load.

Writes a data file of N lines (default 2,000,000) in a temporary directory and
measures, in one run and side by side:

* first load:  ``load_series(..., smooth=True)`` with no cache present --
  look up (hash), read, parse, smooth, write the HDF5 cache (median of
  --repeat runs); a forced rebuild (``force=True``, no lookup) is shown too;
* cached load: ``load_series(..., smooth=True)`` on the unchanged file -- its
  recorded status (size, mtime, ctime, inode) proves it unchanged, so it is
  not hashed; read and verify the cache (median of --repeat runs);
* cached load after ``touch``: the status changed, so the content is hashed
  and compared before the cache is used (the floor of a cached load).

The file is written and then left for a few seconds before it is first
loaded, as recorded measurement data is: a file modified within
``RACY_MARGIN_NS`` of being read is always hashed.

Targets: first load <= 3 s, cached load >= 20x faster.

    python benchmarks/bench_data.py [--lines N] [--format %.9g] [--repeat 5]

With ``--mdf`` it measures channels of a multi-channel file instead: an
MDF4 file of 200 float64 channels x 1,000,000 samples written through
asammdf (benchmarks/mdfgen.py, about 1.6 GB; once per ``--group-sizes``
layout, channels per channel group), of which the 8 named ones are loaded
through ``qfit.data.channels.load_channels``: asammdf alone, the first load
with the file's pages dropped from the page cache ("cold") and with them in
it ("warm": the median of --repeat), the cached load, and a cached load
after ``touch`` (hashed).  Targets: first load <= 2 s, cached >= 10x faster.

    OMP_NUM_THREADS=1 python benchmarks/bench_data.py --mdf [--group-sizes 200,20,10]

The default number format ``%.9g`` (about 12 bytes per line) is typical of
logged measurement data; ``--format repr`` writes full 17-digit precision
(about 20 bytes per line), which makes hashing -- the floor of a cached
load -- proportionally more expensive.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from qfit.data import load_series  # noqa: E402
from qfit.data.cache import RACY_MARGIN_NS, digest_file  # noqa: E402


def write_data(path: str, n: int, fmt: str) -> None:
    rng = np.random.default_rng(1)
    t = np.arange(n) * 1e-3
    y = np.sin(t) + 0.05 * rng.standard_normal(n)
    y[rng.integers(0, n, size=max(n // 10000, 1))] = np.nan  # some missing samples
    if fmt == "repr":
        text = "\n".join(map(repr, y.tolist()))
    else:
        text = "\n".join(fmt % v for v in y.tolist())
    text = text.replace("-nan", "nan")
    with open(path, "w") as fh:
        fh.write(text + "\n")


def timed(fn):
    t0 = time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, result


def bench_mdf(args) -> bool:
    """First and cached load of the 8 named channels of a wide MDF4 file
    (benchmarks/mdfgen.py) through qfit.data.channels.load_channels."""
    from mdfgen import REAL_NAMES, drop_from_page_cache, read_selective, write_wide_mdf

    from qfit.data.channels import ChannelRequest, load_channels

    requests = [ChannelRequest(name) for name in REAL_NAMES]
    print(f"MDF4: {args.channels} float64 channels x {args.samples:,} samples at 1 ms, "
          f"loading {len(requests)} channels; {os.cpu_count()} CPUs")
    print(f"{'per group':>9} {'size MB':>8} {'asammdf alone':>14} {'first cold':>11} "
          f"{'first warm':>11} {'cached':>8} {'touched':>8} {'speed-up':>9}")
    ok = True
    for group_size in (int(g) for g in args.group_sizes.split(",")):
        with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
            path = os.path.join(tmp, "wide.mf4")
            write_wide_mdf(path, args.channels, args.samples, group_size)
            time.sleep(RACY_MARGIN_NS / 1e9 + 0.5)
            cache_dir = os.path.join(tmp, ".qfit-cache")
            load_channels(path, requests[:1])      # imports (asammdf, h5py) outside timing
            shutil.rmtree(cache_dir)
            alone = statistics.median(timed(lambda: read_selective(path, REAL_NAMES))[0]
                                      for _ in range(args.repeat))
            drop_from_page_cache(path)
            cold, series = timed(lambda: load_channels(path, requests))
            assert not any(s.from_cache for s in series)
            warm = []
            for _ in range(args.repeat):
                shutil.rmtree(cache_dir)
                warm.append(timed(lambda: load_channels(path, requests))[0])
            cached = []
            for _ in range(args.repeat):
                dt, again = timed(lambda: load_channels(path, requests))
                assert all(s.from_cache for s in again)
                cached.append(dt)
            os.utime(path)   # same content, new status: hashed before the cache is used
            touched, _ = timed(lambda: load_channels(path, requests))
            for a, b in zip(series, again):
                assert np.array_equal(a.values, b.values) and np.array_equal(a.times(), b.times())
            size = os.path.getsize(path)
        t_warm, t_cached = statistics.median(warm), statistics.median(cached)
        ratio = t_warm / t_cached
        met = max(cold, t_warm) <= 2.0 and ratio >= 10
        print(f"{group_size:>9} {size / 1e6:>8.0f} {alone:>13.3f}s {cold:>10.3f}s "
              f"{t_warm:>10.3f}s {t_cached:>7.3f}s {touched:>7.3f}s {ratio:>8.1f}x  "
              + ("met" if met else "MISSED"), flush=True)
        ok &= met
    print("targets (first load <= 2 s, cached >= 10x faster): "
          + ("met" if ok else "MISSED"))
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=2_000_000)
    ap.add_argument("--format", default="%.9g")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--mdf", action="store_true", help="benchmark the MDF4 channels instead")
    ap.add_argument("--channels", type=int, default=200)
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--group-sizes", default="200,20,10")
    ap.add_argument("--dir", default=None, help="folder for the MDF4 files (default: /tmp)")
    args = ap.parse_args(argv)
    if args.mdf:
        return 0 if bench_mdf(args) else 1

    with tempfile.TemporaryDirectory() as tmp:
        os.environ.pop("QFIT_CACHE_DIR", None)
        path = os.path.join(tmp, "signal.txt")
        write_data(path, args.lines, args.format)
        size = os.path.getsize(path)
        time.sleep(RACY_MARGIN_NS / 1e9 + 0.5)
        # Warm imports (h5py, scipy) and the page cache once, outside timing.
        load_series(path, 1e-3, smooth=True, force=True)

        cache_dir = os.path.join(tmp, ".qfit-cache")
        first, forced, cached = [], [], []
        for _ in range(args.repeat):
            # A genuine first run: no cache at all (lookup misses, then build).
            shutil.rmtree(cache_dir, ignore_errors=True)
            dt, s = timed(lambda: load_series(path, 1e-3, smooth=True))
            assert not s.from_cache
            first.append(dt)
        for _ in range(args.repeat):
            dt, s = timed(lambda: load_series(path, 1e-3, smooth=True, force=True))
            assert not s.from_cache
            forced.append(dt)
        for _ in range(args.repeat):
            dt, s2 = timed(lambda: load_series(path, 1e-3, smooth=True))
            assert s2.from_cache
            cached.append(dt)
        touched = []
        for _ in range(args.repeat):
            os.utime(path)  # same content, new status: must be hashed
            dt, s3 = timed(lambda: load_series(path, 1e-3, smooth=True))
            assert s3.from_cache
            touched.append(dt)
        # The floor of a cached load after a change of status: hashing the text.
        t_hash = statistics.median(timed(lambda: digest_file(path))[0]
                                   for _ in range(args.repeat))
        assert np.array_equal(s.values, s2.values, equal_nan=True)

    t_first = statistics.median(first)
    t_forced = statistics.median(forced)
    t_cached = statistics.median(cached)
    t_touched = statistics.median(touched)
    ratio = t_first / t_cached
    print(f"data file: {args.lines:,} lines, {size / 1e6:.1f} MB, format {args.format}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    print(f"first load  (no cache: parse+smooth+write): {t_first * 1e3:8.1f} ms "
          f"(median of {args.repeat}; target <= 3000 ms)")
    print(f"forced rebuild (-F)                       : {t_forced * 1e3:8.1f} ms")
    print(f"cached load (unchanged file: read+verify) : {t_cached * 1e3:8.1f} ms")
    print(f"cached load after touch (hash+read+verify): {t_touched * 1e3:8.1f} ms "
          f"(hashing the text file alone {t_hash * 1e3:.1f} ms; "
          f"{t_first / t_touched:.1f}x faster than the first load)")
    print(f"speed-up: {ratio:.1f}x (target >= 20x)")
    ok = t_first <= 3.0 and ratio >= 20
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
