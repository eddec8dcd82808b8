"""Read channels from an ASAM MDF 3 or MDF 4 recording (``.mf4``, ``.mdf``).

Reading MDF files needs the optional package asammdf
(``pip install 'qfit[mdf]'``); without it the error says so.

* Channels are found by name (asammdf's channel index: the channel's name,
  or a display name such as ``source_path.name``).  The master (time)
  channels of the groups are not channels here.
* A name held by several channel groups is an error listing the groups
  (index, acquisition name, source, sample count).  Write ``name@G`` to take
  the channel from group G (0-based, as the message counts); ``name@G`` is
  looked up only when no channel is called ``name@G`` itself.
* Values are the physical values asammdf computes through the channel's
  conversion.  A sample flagged invalid (its invalidation bit set) is a
  missing value (NaN).  A channel of text or bytes, of arrays or of
  structures is an error.
* The time of a channel is its group's master channel (the timestamps).
  It must be finite and strictly increasing; the error names the sample,
  counting from 0.  A group without a master channel gives no time
  (``times`` is None); a master that is an angle or a distance is an error.
* All channels asked for are read with one ``MDF.select`` over the groups
  that hold them.  A file that does not start with an MDF identification,
  or that asammdf cannot read (damaged, truncated), is a one-line error.
"""

from __future__ import annotations

import gc
import logging
import sys
import warnings
from contextlib import contextmanager

import numpy as np

from qfit.data.formats import Channel
from qfit.data.formats.common import check_readable, checked_times, missing_channel, reason
from qfit.errors import DataError, shown

__all__ = ["read_channels", "channel_names", "INSTALL_HINT"]

INSTALL_HINT = "pip install 'qfit[mdf]'"
#: the first 8 bytes of finalised and of unfinalised MDF files
_IDENTIFICATIONS = (b"MDF     ", b"UnFinMF ")
_GROUP_MARK = "@"
#: MDF 4 master synchronisation types: time, angle, distance, index
_SYNC_TIME, _SYNC_ANGLE, _SYNC_DISTANCE, _SYNC_INDEX = 1, 2, 3, 4
_GROUPS_LISTED = 6


def read_channels(path, names: list[str]) -> dict[str, Channel]:
    """The channels ``names`` of the MDF file ``path`` with their groups' times."""
    with _opened(path) as mdf:
        entries = {name: _resolve(mdf, name, path) for name in dict.fromkeys(names)}
        signals = _select(mdf, path, list(entries.values()))
        times_of_group: dict[int, np.ndarray | None] = {}
        channels = {}
        for (name, (group, _)), signal in zip(entries.items(), signals):
            if group not in times_of_group:
                times_of_group[group] = _group_times(mdf, path, name, group, signal)
            channels[name] = Channel(values=_values(path, name, group, signal),
                                     times=times_of_group[group])
    return channels


def channel_names(path) -> list[str]:
    """The names of the file's channels (masters left out), each once, in group order."""
    with _opened(path) as mdf:
        return list(dict.fromkeys(_catalogue(mdf)))


# ---------------------------------------------------------------------------
# opening the file quietly

def _asammdf(path):
    try:
        import asammdf
    except ImportError:
        raise DataError(path, "reading MDF files needs the optional package asammdf: "
                              f"{INSTALL_HINT}") from None
    return asammdf


@contextmanager
def _quiet():
    """asammdf logs errors, warns, and leaves half-built objects whose
    ``__del__`` fails; none of that may reach the terminal."""
    logger = logging.getLogger("asammdf")
    disabled, previous_hook = logger.disabled, sys.unraisablehook

    def hook(unraisable):
        if not str(getattr(unraisable.object, "__module__", "")).startswith("asammdf"):
            previous_hook(unraisable)

    logger.disabled, sys.unraisablehook = True, hook
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.disabled, sys.unraisablehook = disabled, previous_hook


def _damaged(path, exc_reason: str) -> DataError:
    return DataError(path, f"cannot read the MDF file ({exc_reason}); is it complete and "
                           "undamaged?")


@contextmanager
def _opened(path):
    check_readable(path)
    with open(path, "rb") as handle:
        identification = handle.read(8)
    if not identification:
        raise DataError(path, "the file is empty; expected an MDF recording")
    if identification not in _IDENTIFICATIONS:
        found = shown(identification.decode("latin-1"))
        raise DataError(path, "is not an MDF file: it does not start with the MDF "
                              f"identification 'MDF     ' (found {found})")
    asammdf = _asammdf(path)
    failure = None
    with _quiet():
        try:
            mdf = asammdf.MDF(path)
        except Exception as exc:     # asammdf raises all kinds for damaged files
            failure = reason(exc)
        if failure is not None:
            gc.collect()             # the half-built object's __del__ fails here, quietly
    if failure is not None:
        raise _damaged(path, failure)
    try:
        yield mdf
    finally:
        with _quiet():
            try:
                mdf.close()
            except Exception:
                pass


def _select(mdf, path, entries: list[tuple[int, int]]) -> list:
    failure = None
    with _quiet():
        try:
            signals = mdf.select([(None, group, index) for group, index in entries])
        except Exception as exc:
            failure = reason(exc)
        if failure is not None:
            gc.collect()
    if failure is not None:
        raise _damaged(path, failure)
    return signals


# ---------------------------------------------------------------------------
# names

def _masters(mdf) -> set[tuple[int, int]]:
    return {(group, index) for group, index in mdf.masters_db.items() if index is not None}


def _catalogue(mdf) -> list[str]:
    """Every non-master channel's name, in group order (with repeats)."""
    masters = _masters(mdf)
    return [channel.name for group, data in enumerate(mdf.groups)
            for index, channel in enumerate(data.channels)
            if (group, index) not in masters and channel.name]


def _entries(mdf, name: str) -> list[tuple[int, int]]:
    masters = _masters(mdf)
    return [tuple(entry) for entry in mdf.channels_db.get(name, ()) if tuple(entry) not in masters]


def _resolve(mdf, name: str, path) -> tuple[int, int]:
    """The (group, channel) index of ``name`` or ``name@group``."""
    entries = _entries(mdf, name)
    base, mark, group_text = name.rpartition(_GROUP_MARK)
    if not entries and mark and group_text.isascii() and group_text.isdecimal():
        held = _entries(mdf, base)
        entries = [entry for entry in held if entry[0] == int(group_text)]
        if not entries and held:
            groups = ", ".join(_group_label(mdf, g) for g in dict.fromkeys(g for g, _ in held))
            raise DataError(path, f"group {group_text} holds no channel {shown(base)}; it is in "
                                  f"{groups}")
    if not entries:
        hint = ""
        if mdf.channels_db.get(name):
            hint = " (that is the name of a master channel, the time of its group)"
        raise missing_channel(path, name, list(dict.fromkeys(_catalogue(mdf))), hint=hint)
    if len(entries) > 1:
        raise _ambiguous(mdf, name, entries, path)
    return entries[0]


def _ambiguous(mdf, name: str, entries, path) -> DataError:
    groups = list(dict.fromkeys(group for group, _ in entries))
    if len(groups) == 1:
        return DataError(path, f"channel {shown(name)} appears {len(entries)} times in "
                               f"{_group_label(mdf, groups[0])}; qfit cannot tell them apart")
    listed = ", ".join(_group_label(mdf, g) for g in groups[:_GROUPS_LISTED])
    more = len(groups) - _GROUPS_LISTED
    listed += f" and {more} more" if more > 0 else ""
    pick = shown(f"{name}{_GROUP_MARK}{groups[-1]}")
    return DataError(path, f"channel {shown(name)} is in {len(groups)} groups: {listed}; "
                           f"write {pick} to take the one in group {groups[-1]}")


def _group_label(mdf, group: int) -> str:
    """'group 2 (acquisition 'engine', source 'ECU1', 1000 samples)'."""
    channel_group = mdf.groups[group].channel_group
    parts = []
    acquisition = getattr(channel_group, "acq_name", "") or ""
    if acquisition:
        parts.append(f"acquisition {shown(acquisition)}")
    source = getattr(channel_group, "acq_source", None)
    if source is not None and getattr(source, "name", ""):
        parts.append(f"source {shown(source.name)}")
    cycles = getattr(channel_group, "cycles_nr", None)
    if cycles is not None:
        parts.append(f"{cycles} samples")
    return f"group {group}" + (f" ({', '.join(parts)})" if parts else "")


# ---------------------------------------------------------------------------
# values and times

def _label(name: str, group: int) -> str:
    return f"channel {shown(name)} (group {group})"


def _values(path, name: str, group: int, signal) -> np.ndarray:
    samples = np.asarray(signal.samples)
    if samples.dtype.names or samples.ndim != 1:
        raise DataError(path, f"{_label(name, group)} holds arrays or structures "
                              f"({samples.dtype}, shape {samples.shape}), not one number "
                              "per sample")
    if samples.size == 0:
        raise DataError(path, f"{_label(name, group)} has no samples")
    values = None
    if samples.dtype.kind in "biuf":
        values = samples.astype(np.float64)
    elif samples.dtype.kind == "O":      # value-to-text conversions mix numbers and text
        try:
            values = samples.astype(np.float64)
        except (TypeError, ValueError):
            values = None
    if values is None:
        raise DataError(path, f"{_label(name, group)} holds text, not numbers (data type "
                              f"{samples.dtype}{_first_text(samples)})")
    invalid = getattr(signal, "invalidation_bits", None)
    if invalid is not None:
        values[np.asarray(invalid, dtype=bool)] = np.nan
    return values


def _first_text(samples: np.ndarray) -> str:
    for sample in samples[:1]:
        if isinstance(sample, bytes):
            sample = sample.decode("utf-8", "replace")
        return f", first sample {shown(str(sample))}"
    return ""


def _group_times(mdf, path, name: str, group: int, signal) -> np.ndarray | None:
    master = mdf.masters_db.get(group)
    if master is None:
        return None
    sync = getattr(mdf.groups[group].channels[master], "sync_type", _SYNC_TIME)
    if sync == _SYNC_INDEX:
        return None
    if sync in (_SYNC_ANGLE, _SYNC_DISTANCE):
        kind = "an angle" if sync == _SYNC_ANGLE else "a distance"
        raise DataError(path, f"{_label(name, group)}: the group's master channel is {kind}, "
                              "not a time")
    times = np.asarray(signal.timestamps, dtype=np.float64)
    if times.shape != np.shape(signal.samples):
        raise DataError(path, f"{_label(name, group)}: {times.size} times for "
                              f"{np.size(signal.samples)} samples")
    return checked_times(path, times, f"{_label(name, group)}: time",
                         lambda index: f" at sample {index} (counting from 0)")
