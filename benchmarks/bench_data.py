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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=2_000_000)
    ap.add_argument("--format", default="%.9g")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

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
