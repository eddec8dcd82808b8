"""qfit.data cache: key, invalidation, corruption, location fallback, concurrency."""

from __future__ import annotations

import hashlib
import logging
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from qfit.data import cache, load_series, series
from qfit.data.smooth import gaussian_smooth

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def env(tmp_path, monkeypatch):
    # these tests are about the cache: cache even the tiny files they use
    monkeypatch.setattr(series, "CACHE_MIN_BYTES", 0)
    # an earlier in-process qfit.cli.main() stops "qfit" records from
    # propagating (to its own stderr handler); caplog listens at the root
    monkeypatch.setattr(logging.getLogger("qfit"), "propagate", True)
    monkeypatch.delenv("QFIT_CACHE_DIR", raising=False)
    xdg = tmp_path / "xdg"
    monkeypatch.setenv("XDG_CACHE_HOME", str(xdg))
    return xdg


@pytest.fixture
def datafile(tmp_path):
    folder = tmp_path / "measurements"
    folder.mkdir()
    path = folder / "speed.txt"
    path.write_text("1.0\n2.0\nnan\n4.0\n8.0\n")
    return path


def beside(path, variant="raw"):
    return path.parent / ".qfit-cache" / f"{path.name}.{variant}.h5"


def keep_mtime_write(path: Path, text: str):
    st = path.stat()
    path.write_text(text)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_mtime_ns == st.st_mtime_ns


# ---------------------------------------------------------------------------
# Hits and invalidation
# ---------------------------------------------------------------------------

def test_second_load_comes_from_cache(datafile):
    first = load_series(datafile, 0.1)
    assert not first.from_cache
    assert beside(datafile).is_file()
    second = load_series(datafile, 0.1)
    assert second.from_cache
    np.testing.assert_array_equal(second.values, first.values)
    assert not second.values.flags.writeable
    assert second.sample_time == 0.1 and second.n_samples == 5


def test_sample_time_is_not_part_of_the_key(datafile):
    load_series(datafile, 0.1)
    s = load_series(datafile, 0.25)
    assert s.from_cache and s.t_end == 1.0


def test_content_change_with_same_size_and_mtime_rebuilds(datafile):
    load_series(datafile, 0.1)
    keep_mtime_write(datafile, "1.0\n2.0\nnan\n4.0\n9.0\n")  # same length
    s = load_series(datafile, 0.1)
    assert not s.from_cache
    assert s.values[-1] == 9.0
    assert load_series(datafile, 0.1).from_cache


def test_content_change_with_other_size_rebuilds(datafile):
    load_series(datafile, 0.1)
    datafile.write_text("5\n6\n")
    s = load_series(datafile, 0.1)
    assert not s.from_cache and s.values.tolist() == [5.0, 6.0]


def test_touch_without_change_still_hits(datafile):
    load_series(datafile, 0.1)
    os.utime(datafile, None)
    assert load_series(datafile, 0.1).from_cache


def test_smooth_flag_is_part_of_the_key(datafile):
    raw = load_series(datafile, 0.1)
    sm = load_series(datafile, 0.1, smooth=True)
    assert not sm.from_cache
    np.testing.assert_array_equal(sm.values, gaussian_smooth(raw.values))
    # Both variants live side by side: no thrashing between them.
    assert load_series(datafile, 0.1).from_cache
    again = load_series(datafile, 0.1, smooth=True)
    assert again.from_cache and again.smooth
    np.testing.assert_array_equal(again.values, sm.values)
    assert beside(datafile, "gauss2").is_file()


def test_kernel_width_is_part_of_the_key(datafile):
    load_series(datafile, 0.1, smooth=True)
    wide = load_series(datafile, 0.1, smooth=True, sigma=3.0)
    assert not wide.from_cache
    assert load_series(datafile, 0.1, smooth=True, sigma=3.0).from_cache


def test_stored_options_are_checked_not_only_the_name(datafile):
    load_series(datafile, 0.1, smooth=True)
    target = beside(datafile, "gauss2")
    with h5py.File(target, "r+") as fh:
        fh.attrs["options"] = fh.attrs["options"].replace('"truncate": 4.0', '"truncate": 3.0')
    assert not load_series(datafile, 0.1, smooth=True).from_cache


def test_format_version_is_part_of_the_key(datafile, caplog):
    load_series(datafile, 0.1)
    with h5py.File(beside(datafile), "r+") as fh:
        fh.attrs["qfit_format"] = cache.FORMAT_VERSION + 1
    with caplog.at_level(logging.WARNING, logger="qfit.data"):
        s = load_series(datafile, 0.1)
    assert not s.from_cache and not caplog.records  # stale, not corrupt
    assert load_series(datafile, 0.1).from_cache


def test_force_rebuilds(datafile):
    load_series(datafile, 0.1)
    before = beside(datafile).stat().st_ino
    s = load_series(datafile, 0.1, force=True)
    assert not s.from_cache
    assert beside(datafile).stat().st_ino != before  # a fresh file was written
    assert load_series(datafile, 0.1).from_cache


def test_cache_file_contents(datafile):
    load_series(datafile, 0.1)
    with h5py.File(beside(datafile), "r") as fh:
        assert fh.attrs["qfit_format"] == cache.FORMAT_VERSION
        assert fh.attrs["content_digest"] == cache.digest_bytes(datafile.read_bytes())
        assert fh.attrs["source_size"] == datafile.stat().st_size
        np.testing.assert_array_equal(fh["values"][()], [1, 2, np.nan, 4, 8])
    mode = beside(datafile).stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    assert not [p for p in beside(datafile).parent.iterdir() if p.suffix == ".tmp"]


def test_progress_is_reported_on_build_only(datafile):
    seen = []
    load_series(datafile, 0.1, smooth=True, progress=seen.append)
    assert seen and seen[0] == 0.0 and seen[-1] == 1.0
    assert seen == sorted(seen) and all(0.0 <= f <= 1.0 for f in seen)
    hits = []
    assert load_series(datafile, 0.1, smooth=True, progress=hits.append).from_cache
    assert hits == []


# ---------------------------------------------------------------------------
# Digest
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("size", [0, 1, 1000, cache._SPLIT_MIN - 1, cache._SPLIT_MIN,
                                  3 * cache._SPLIT_MIN + 7])
def test_streamed_digest_equals_in_memory_digest(tmp_path, size):
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    path = tmp_path / "blob"
    path.write_bytes(data)
    assert cache.digest_file(path) == (cache.digest_bytes(data), size)


def test_digest_sees_every_byte(tmp_path):
    data = bytearray(b"1.0\n" * (cache._SPLIT_MIN // 2))
    base = cache.digest_bytes(bytes(data))
    for pos in (0, len(data) // 4, len(data) // 2 + 1, len(data) - 1):
        changed = bytearray(data)
        changed[pos] ^= 1
        assert cache.digest_bytes(bytes(changed)) != base


def test_digest_small_file_is_a_tagged_sha256(tmp_path):
    data = b"1\n2\n"
    expected = hashlib.sha256(cache._DIGEST_TAG + len(data).to_bytes(8, "little")
                              + hashlib.sha256(data).digest()).hexdigest()
    assert cache.digest_bytes(data) == expected


# ---------------------------------------------------------------------------
# Corrupt caches
# ---------------------------------------------------------------------------

def _corrupt_then_load(datafile, caplog, damage):
    good = load_series(datafile, 0.1)
    damage(beside(datafile))
    with caplog.at_level(logging.WARNING, logger="qfit.data"):
        s = load_series(datafile, 0.1)
    assert not s.from_cache
    np.testing.assert_array_equal(s.values, good.values)
    warnings = [r for r in caplog.records if r.name == "qfit.data"
                and r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "is corrupt" in warnings[0].getMessage()
    assert str(beside(datafile)) in warnings[0].getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="qfit.data"):
        assert load_series(datafile, 0.1).from_cache  # rebuilt and valid
    assert not caplog.records


def test_garbage_cache_is_rebuilt_with_warning(datafile, caplog):
    _corrupt_then_load(datafile, caplog,
                       lambda p: p.write_bytes(os.urandom(4096)))


def test_empty_cache_is_rebuilt_with_warning(datafile, caplog):
    _corrupt_then_load(datafile, caplog, lambda p: p.write_bytes(b""))


def test_truncated_hdf5_is_rebuilt_with_warning(datafile, caplog):
    def truncate(p):
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    _corrupt_then_load(datafile, caplog, truncate)


def test_truncated_large_hdf5_is_rebuilt_with_warning(datafile, caplog):
    datafile.write_text("\n".join(str(i) for i in range(50_000)))

    def truncate(p):
        with open(p, "r+b") as fh:
            fh.truncate(p.stat().st_size - 1000)  # cut into the data block
    _corrupt_then_load(datafile, caplog, truncate)


def test_flipped_bits_in_values_are_detected(datafile, caplog):
    def flip(p):
        with h5py.File(p, "r") as fh:
            offset = fh["values"].id.get_offset()
        with open(p, "r+b") as fh:
            fh.seek(offset + 3)
            byte = fh.read(1)
            fh.seek(offset + 3)
            fh.write(bytes([byte[0] ^ 0x10]))
    _corrupt_then_load(datafile, caplog, flip)


def test_short_raw_read_is_corruption(tmp_path):
    blob = tmp_path / "short.h5"
    blob.write_bytes(b"\0" * 100)
    with pytest.raises(cache.CorruptCache, match="file ends inside the values"):
        cache._read_raw(blob, 60, 10)  # wants 80 bytes, 40 left
    assert cache._read_raw(blob, 20, 10).tolist() == [0.0] * 10


def test_chunked_values_are_read_through_h5py(datafile):
    first = load_series(datafile, 0.1)
    target = beside(datafile)
    with h5py.File(target, "r+") as fh:
        data = fh["values"][()]
        del fh["values"]
        fh.create_dataset("values", data=data, chunks=(2,), compression="gzip")
    s = load_series(datafile, 0.1)
    assert s.from_cache
    np.testing.assert_array_equal(s.values, first.values)


def test_foreign_hdf5_file_is_rebuilt_with_warning(datafile, caplog):
    def foreign(p):
        with h5py.File(p, "w") as fh:
            fh["x"] = [1, 2, 3]
    _corrupt_then_load(datafile, caplog, foreign)


def test_missing_dataset_is_rebuilt_with_warning(datafile, caplog):
    def drop(p):
        with h5py.File(p, "r+") as fh:
            del fh["values"]
    _corrupt_then_load(datafile, caplog, drop)


# ---------------------------------------------------------------------------
# Location
# ---------------------------------------------------------------------------

def test_candidates_default_order(tmp_path):
    data = tmp_path / "d" / "a.txt"
    got = cache.cache_candidates(data, "raw", env={"XDG_CACHE_HOME": str(tmp_path / "x")})
    tag = hashlib.sha256(str(data.resolve()).encode()).hexdigest()[:16]
    assert got == [data.resolve().parent / ".qfit-cache" / "a.txt.raw.h5",
                   tmp_path / "x" / "qfit" / f"a.txt-{tag}.raw.h5"]


def test_candidates_without_xdg_use_home_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    got = cache.cache_candidates(tmp_path / "a.txt", "gauss2", env={})
    assert got[1].parent == tmp_path / "home" / ".cache" / "qfit"
    assert got[1].name.startswith("a.txt-") and got[1].name.endswith(".gauss2.h5")
    empty = cache.cache_candidates(tmp_path / "a.txt", "raw", env={"XDG_CACHE_HOME": ""})
    assert empty[1].parent == tmp_path / "home" / ".cache" / "qfit"


def test_candidates_env_override_wins(tmp_path):
    got = cache.cache_candidates(tmp_path / "a.txt", "raw",
                                 env={"QFIT_CACHE_DIR": str(tmp_path / "c"),
                                      "XDG_CACHE_HOME": str(tmp_path / "x")})
    assert len(got) == 1 and got[0].parent == tmp_path / "c"
    assert cache.cache_candidates(tmp_path / "a.txt", "raw",
                                  env={"QFIT_CACHE_DIR": ""})[0].parent.name == ".qfit-cache"


def test_candidates_differ_for_same_name_in_other_folders(tmp_path):
    a = cache.cache_candidates(tmp_path / "p" / "x.txt", "raw", env={})
    b = cache.cache_candidates(tmp_path / "q" / "x.txt", "raw", env={})
    assert a[1] != b[1] and a[1].parent == b[1].parent


def test_relative_and_absolute_paths_share_the_cache(datafile, monkeypatch):
    load_series(datafile, 0.1)
    monkeypatch.chdir(datafile.parent)
    assert load_series("speed.txt", 0.1).from_cache


def test_qfit_cache_dir_overrides(datafile, tmp_path, monkeypatch, env):
    where = tmp_path / "shared-cache"
    monkeypatch.setenv("QFIT_CACHE_DIR", str(where))
    assert not load_series(datafile, 0.1).from_cache
    assert load_series(datafile, 0.1).from_cache
    files = list(where.iterdir())
    assert len(files) == 1 and files[0].name.startswith("speed.txt-")
    assert not beside(datafile).parent.exists() and not env.exists()


def test_unwritable_data_folder_falls_back_to_xdg(datafile, env):
    # Works as root too: a regular file where the cache folder should be
    # makes mkdir fail, just like a read-only folder.
    (datafile.parent / ".qfit-cache").write_text("in the way")
    assert not load_series(datafile, 0.1).from_cache
    fallback = cache.cache_candidates(datafile, "raw")[1]
    assert fallback.is_file() and fallback.parent == env / "qfit"
    s = load_series(datafile, 0.1)
    assert s.from_cache and s.values[-1] == 8.0


def test_read_only_data_folder_simulated(datafile, env, monkeypatch):
    real = cache._make_temp

    def read_only(directory, name):
        if Path(directory).resolve().is_relative_to(datafile.parent.resolve()):
            raise PermissionError(13, "Permission denied", str(directory))
        return real(directory, name)

    monkeypatch.setattr(cache, "_make_temp", read_only)
    assert not load_series(datafile, 0.1).from_cache
    assert not beside(datafile).exists()
    assert load_series(datafile, 0.1).from_cache
    assert list((env / "qfit").iterdir())


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root ignores directory permissions")
def test_read_only_data_folder_chmod(datafile, env):
    os.chmod(datafile.parent, 0o555)
    try:
        assert not load_series(datafile, 0.1).from_cache
        assert load_series(datafile, 0.1).from_cache
        assert list((env / "qfit").iterdir())
    finally:
        os.chmod(datafile.parent, 0o755)


def test_stale_cache_in_data_folder_and_fresh_fallback(datafile, env, monkeypatch):
    load_series(datafile, 0.1)  # beside the data
    keep_mtime_write(datafile, "1.0\n2.0\nnan\n4.0\n7.0\n")
    (beside(datafile)).rename(datafile.parent / "stale.h5")
    (datafile.parent / ".qfit-cache").rmdir()
    (datafile.parent / ".qfit-cache").write_text("now unwritable")
    assert not load_series(datafile, 0.1).from_cache  # written to the fallback
    s = load_series(datafile, 0.1)
    assert s.from_cache and s.values[-1] == 7.0


def test_no_writable_location_is_a_warning(datafile, tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("QFIT_CACHE_DIR", str(blocker / "sub"))  # cannot exist
    with caplog.at_level(logging.WARNING, logger="qfit.data"):
        s = load_series(datafile, 0.1)
    assert not s.from_cache and s.values.tolist()[:2] == [1.0, 2.0]
    [record] = caplog.records
    assert "could not write a data cache" in record.getMessage()
    assert str(datafile) in record.getMessage()
    with caplog.at_level(logging.WARNING, logger="qfit.data"):
        assert not load_series(datafile, 0.1).from_cache  # still works, uncached


def test_write_cache_tries_candidates_in_order(datafile, tmp_path, monkeypatch):
    calls = []
    real = cache._write_one

    def failing_first(target, *args):
        calls.append(target)
        if len(calls) == 1:
            raise OSError(30, "Read-only file system")
        return real(target, *args)

    monkeypatch.setattr(cache, "_write_one", failing_first)
    key = cache.CacheKey(*cache.digest_file(datafile), smooth=False)
    where = cache.write_cache(datafile, key, np.array([1.0]))
    assert calls == cache.cache_candidates(datafile, "raw") and where == calls[1]
    values, target = cache.read_cache(datafile, key)
    assert target == where and values.tolist() == [1.0]


# ---------------------------------------------------------------------------
# Concurrency
# ---------------------------------------------------------------------------

_WORKER = r"""
import hashlib, sys
from qfit.data import load_series
s = load_series(sys.argv[1], 0.01, smooth=True, force=sys.argv[2] == "1")
print(hashlib.sha256(s.values.tobytes()).hexdigest(), s.n_samples)
"""


@pytest.mark.parametrize("force", [False, True])
def test_concurrent_processes_share_one_valid_cache(tmp_path, force):
    rng = np.random.default_rng(7)
    y = rng.standard_normal(100_000)
    y[::997] = np.nan
    path = tmp_path / "big.txt"
    path.write_text("\n".join("nan" if np.isnan(v) else repr(v) for v in y.tolist()) + "\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(path), "1" if force else "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(4)]
    results = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, err
        assert "Traceback" not in err and "corrupt" not in err
    outputs = {out for out, _ in results}
    expected = hashlib.sha256(gaussian_smooth(y).tobytes()).hexdigest()
    assert outputs == {f"{expected} 100000\n"}
    s = load_series(path, 0.01, smooth=True)
    assert s.from_cache
    np.testing.assert_array_equal(s.values, gaussian_smooth(y))
    leftovers = [p.name for p in beside(path, "gauss2").parent.iterdir()]
    assert leftovers == [beside(path, "gauss2").name]


def test_unchanged_status_skips_hashing_and_any_change_rehashes(tmp_path, monkeypatch):
    """A cache entry whose recorded file status proves the file unchanged is
    used without hashing; a rewrite with the same size and mtime changes the
    ctime and is detected by the content hash."""
    import time as _time

    from qfit.data import cache as cache_module
    from qfit.data import load_series

    path = tmp_path / "d.txt"
    path.write_text("1\n2\n3\n")
    real_ns = _time.time_ns
    # pretend the first load happens 10 s after the file was written (not racy)
    monkeypatch.setattr(cache_module.time, "time_ns", lambda: real_ns() + 10_000_000_000)
    assert not load_series(path, 0.1).from_cache
    hashed = []
    real_digest = cache_module.digest_file
    monkeypatch.setattr(cache_module, "digest_file",
                        lambda p: hashed.append(p) or real_digest(p))
    again = load_series(path, 0.1)
    assert again.from_cache and hashed == [] and list(again.values) == [1, 2, 3]

    stat = path.stat()
    path.write_text("4\n5\n6\n")
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert path.stat().st_size == stat.st_size and path.stat().st_mtime_ns == stat.st_mtime_ns
    changed = load_series(path, 0.1)
    assert hashed == [path]
    assert not changed.from_cache and list(changed.values) == [4, 5, 6]


def test_racy_status_is_not_trusted(tmp_path, monkeypatch):
    from qfit.data import cache as cache_module
    from qfit.data import load_series

    path = tmp_path / "d.txt"
    path.write_text("1\n2\n")
    assert not load_series(path, 0.1).from_cache  # status taken right after writing: racy
    hashed = []
    real_digest = cache_module.digest_file
    monkeypatch.setattr(cache_module, "digest_file",
                        lambda p: hashed.append(p) or real_digest(p))
    assert load_series(path, 0.1).from_cache and hashed == [path]


def test_small_files_bypass_the_cache_and_h5py(tmp_path):
    """Parsing a small file is faster than importing h5py: no cache for it."""
    small = tmp_path / "small.txt"
    small.write_text("1.0\n2.0\n3.0\n")
    code = ("import sys\nfrom qfit.data import load_series\n"
            f"s = load_series({str(small)!r}, 0.1, smooth=True)\n"
            "print(s.from_cache, 'h5py' in sys.modules, s.values.tolist())")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    expected = gaussian_smooth(np.array([1.0, 2.0, 3.0])).tolist()
    assert out.stdout.split(" ", 2)[:2] == ["False", "False"]
    assert out.stdout.split(" ", 2)[2].strip() == str(expected)
    assert not (tmp_path / ".qfit-cache").exists()
