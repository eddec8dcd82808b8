"""Writers of multi-channel measurement files for the tests of
:mod:`qfit.data.formats`: CSV through the csv module, MATLAB v5 through
``scipy.io.savemat``, MATLAB v7.3 through h5py in MATLAB's own layout, and
MDF 3/4 through asammdf."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def write_csv(path: Path, header: list[str], rows, *, delimiter: str = ",",
              quoting: int = csv.QUOTE_MINIMAL, lineterminator: str = "\n",
              bom: bool = False) -> Path:
    """A table with a header row, written by the csv module; floats as repr()
    so that they read back exactly."""
    with open(path, "w", newline="", encoding="utf-8-sig" if bom else "utf-8") as handle:
        writer = csv.writer(handle, delimiter=delimiter, quoting=quoting,
                            lineterminator=lineterminator)
        writer.writerow(header)
        for row in rows:
            writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v
                             for v in row])
    return path


def write_text(path: Path, text: str | bytes) -> Path:
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def write_mat(path: Path, variables: dict, **options) -> Path:
    """A MATLAB v5 file (v4 with format='4')."""
    from scipy.io import savemat

    savemat(path, variables, **options)
    return path


# ---------------------------------------------------------------------------
# MATLAB 7.3: an HDF5 file behind a 512-byte header, arrays stored
# column-major (an n-by-1 column vector is an HDF5 dataset of shape (1, n)),
# each variable's class in the attribute MATLAB_class.

_V73_HEADER = (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 "
               b"HDF5 schema 1.00 .")

_CLASS_OF_DTYPE = {"f8": "double", "f4": "single", "i1": "int8", "u1": "uint8", "i2": "int16",
                   "u2": "uint16", "i4": "int32", "u4": "uint32", "i8": "int64", "u8": "uint64"}


class Struct(dict):
    """A MATLAB struct for :func:`write_mat73`."""


class Cell(list):
    """A MATLAB cell array for :func:`write_mat73`."""


def write_mat73(path: Path, variables: dict) -> Path:
    """A MATLAB 7.3 file as MATLAB writes one: numeric arrays (MATLAB's size
    is the array's shape), logical arrays, char arrays (str), complex arrays,
    empty arrays, :class:`Struct` and :class:`Cell`."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as handle:
        for name, value in variables.items():
            _write_variable(handle, name, value)
    header = _V73_HEADER.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    with open(path, "r+b") as handle:
        handle.write(header.ljust(512, b"\x00"))
    return path


def _write_variable(group, name: str, value) -> None:
    if isinstance(value, Struct):
        sub = group.create_group(name)
        sub.attrs["MATLAB_class"] = np.bytes_("struct")
        for key, item in value.items():
            _write_variable(sub, key, item)
        return
    if isinstance(value, Cell):
        refs = group.file.require_group("#refs#")
        targets = []
        for index, item in enumerate(value):
            _write_variable(refs, f"{name}_{index}", item)
            targets.append(refs[f"{name}_{index}"].ref)
        data = group.create_dataset(name, data=np.array([targets], dtype=h5py_ref_dtype()).T)
        data.attrs["MATLAB_class"] = np.bytes_("cell")
        return
    if isinstance(value, str):
        codes = np.array([[ord(c) for c in value]], dtype=np.uint16)
        data = group.create_dataset(name, data=codes.T)
        data.attrs["MATLAB_class"] = np.bytes_("char")
        return
    array = np.asarray(value)
    if array.size == 0:
        data = group.create_dataset(name, data=np.array(array.shape, dtype=np.uint64))
        data.attrs["MATLAB_class"] = np.bytes_("double")
        data.attrs["MATLAB_empty"] = np.uint8(1)
        return
    if np.iscomplexobj(array):
        compound = np.dtype([("real", "f8"), ("imag", "f8")])
        stored = np.empty(array.shape, dtype=compound)
        stored["real"], stored["imag"] = array.real, array.imag
        data = group.create_dataset(name, data=stored.T)
        data.attrs["MATLAB_class"] = np.bytes_("double")
        return
    if array.dtype == bool:
        data = group.create_dataset(name, data=array.astype(np.uint8).T)
        data.attrs["MATLAB_class"] = np.bytes_("logical")
        return
    data = group.create_dataset(name, data=array.T)
    data.attrs["MATLAB_class"] = np.bytes_(_CLASS_OF_DTYPE[array.dtype.str[1:]])


def h5py_ref_dtype():
    import h5py

    return h5py.ref_dtype


# ---------------------------------------------------------------------------
# MDF

def write_mdf(path: Path, groups, version: str = "4.10") -> Path:
    """An MDF file with one channel group per entry of ``groups``: dicts with
    ``times``, ``channels`` ({name: values} or {name: Signal options}), and
    optional ``acq_name`` and ``source`` (a name).  A channel given as a dict
    passes its keys to asammdf's Signal (e.g. ``conversion``,
    ``invalidation_bits``, ``encoding``).  Without asammdf (it is in the
    test extra) the calling test is skipped."""
    import pytest

    pytest.importorskip("asammdf")
    from asammdf import MDF, Signal

    mdf = MDF(version=version)
    for group in groups:
        signals = []
        for name, spec in group["channels"].items():
            options = dict(spec) if isinstance(spec, dict) else {"samples": spec}
            options["samples"] = np.asarray(options["samples"])
            signals.append(Signal(timestamps=np.asarray(group["times"], dtype=float), name=name,
                                  **options))
        extra = {}
        if "acq_name" in group:
            extra["acq_name"] = group["acq_name"]
        if "source" in group:
            extra["acq_source"] = _source(group["source"])
        mdf.append(signals, **extra)
    saved = Path(mdf.save(path, overwrite=True))
    mdf.close()
    assert saved == Path(path), f"asammdf saved {saved} (MDF 4 files must end in .mf4)"
    return saved


def _source(name: str):
    from asammdf.blocks.source_utils import Source

    return Source(name, f"{name}_path", "", Source.SOURCE_ECU, Source.BUS_TYPE_CAN)
