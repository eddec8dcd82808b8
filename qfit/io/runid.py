"""The run id that ties a fit's result files together, and the check that
the files of a set all carry the same one (:mod:`qfit.io.resultset` writes
them; its doc describes the design)."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from qfit.errors import QfitError

#: the files of a set (keys of :func:`qfit.io.paths.result_paths`), in the order
#: they are hashed and renamed: the summary .yaml, the manifest, last
KINDS = ("m", "plot", "residuals", "restart", "yaml")
#: kind -> (the line the id line follows, None for the first line; the id line)
ID_LINES = {"m": ("qfit = struct();", "qfit.run_id = '{}';"),
            "plot": (None, "# run_id: {}"),
            "residuals": (None, "# run_id: {}"),
            "restart": (' "format": "qfit-restart-1",', ' "run_id": "{}",'),
            "yaml": ("format: qfit-summary-1", None)}   # None: as PyYAML writes the key
ID_DIGITS = 16
_HEX = f"([0-9a-f]{{{ID_DIGITS}}})"
#: what readers accept: the id line as written, give or take blanks (a text
#: file: in its head; the restart JSON is parsed), and the line that marks a
#: file of that kind (one without an id line was written by an earlier version)
_ID_PATTERNS = {"m": rf"^qfit\.run_id\s*=\s*'{_HEX}'\s*;",
                "plot": rf"^#\s*run_id:\s*{_HEX}\s*$", "residuals": rf"^#\s*run_id:\s*{_HEX}\s*$",
                "yaml": rf"^run_id:\s*(?:'{_HEX}'|\"{_HEX}\"|{_HEX})\s*$"}
_KIND_PATTERNS = {"m": r"^qfit = struct\(\);", "plot": r"^# columns: ",
                  "residuals": r"^# outputs: ", "yaml": r"^format:\s*qfit-summary-1\s*$"}
_HEAD_BYTES = 1 << 16
#: a file that cannot be read as a result file of its kind: its own reader says why
UNREADABLE = "unreadable"
#: the order files are named in messages
_SHOWN = ("yaml", "m", "plot", "residuals", "restart")


class MixedResultsError(QfitError):
    """The result files beside each other come from different fits (exit status 2)."""


def kind_of(key: str) -> str:
    """The kind of a set's file: ``plot:<experiment>`` (one .plot per
    experiment of a joint fit) is a ``plot``."""
    return key.partition(":")[0]


def ordered(keys) -> list[str]:
    """The keys of a set's files in the order of :data:`KINDS` (the plots of
    the experiments of a joint fit in their order, in the place of ``plot``)."""
    keys = list(keys)
    return [key for kind in KINDS for key in keys if kind_of(key) == kind]


def run_id(texts: dict[str, str]) -> str:
    """The run id of a set: ``texts`` maps each file (:data:`KINDS`, or
    :func:`ordered` keys) to its text without an id."""
    digest = hashlib.sha256(b"qfit-result-set-1")
    for kind in ordered(texts):
        data = texts[kind].encode("utf-8")
        digest.update(f"\0{kind}\0{len(data)}\0".encode("ascii"))
        digest.update(data)
    return digest.hexdigest()[:ID_DIGITS]


def with_run_id(kind: str, text: str, ident: str) -> str:
    """``text`` (a file of ``kind``) with its id line inserted."""
    anchor, line = ID_LINES[kind_of(kind)]
    if anchor is None:
        at = text.index("\n") + 1
    elif text.startswith(anchor + "\n"):
        at = len(anchor) + 1
    else:
        at = text.index(f"\n{anchor}\n") + len(anchor) + 2
    if line is None:
        from qfit.io.yamlfile import dump_yaml

        return text[:at] + dump_yaml({"run_id": ident}) + text[at:]
    return text[:at] + line.format(ident) + "\n" + text[at:]


# ----------------------------------------------------------------------------- reading

def read_run_id(kind: str, path) -> str | None:
    """The run id of a ``kind`` result file; None for a result file without
    one (an earlier version's); :data:`UNREADABLE` for anything else."""
    try:
        if kind == "restart":
            import json

            with open(path, encoding="utf-8") as handle:
                data = json.load(handle)
            ident = data.get("run_id") if isinstance(data, dict) else UNREADABLE
            return ident if ident is None or re.fullmatch(_HEX, str(ident)) else UNREADABLE
        with open(path, "rb") as handle:
            head = handle.read(_HEAD_BYTES).decode("utf-8", "replace")
    except (OSError, ValueError):
        return UNREADABLE
    found = re.search(_ID_PATTERNS[kind], head, re.M)
    if found:
        return next(group for group in found.groups() if group)
    return None if re.search(_KIND_PATTERNS[kind], head, re.M) else UNREADABLE


def set_paths(path) -> dict[str, Path] | None:
    """The paths of the set a result file belongs to (the files with its
    stem in its folder), or None if ``path`` is not named like a result file."""
    from qfit.io.paths import result_paths

    path = Path(path)
    for kind, suffix in (("restart", ".restart.json"), ("yaml", ".yaml"), ("m", ".m"),
                         ("plot", ".plot"), ("residuals", ".residuals")):
        if path.name.endswith(suffix) and len(path.name) > len(suffix):
            stem = path.name[:-len(suffix)]
            return result_paths(path.parent / f"{stem}.qfp", str(path.parent))
    return None


def check_result_set(paths: dict[str, Path], advice: str) -> None:
    """Raise :class:`MixedResultsError` (ending with ``advice``) if the result
    files present at ``paths`` do not all carry the same run id."""
    shown = [key for kind in _SHOWN for key in paths if kind_of(key) == kind]
    present = {key: paths[key] for key in shown if paths[key].is_file()}
    ids = {key: read_run_id(kind_of(key), path) for key, path in present.items()}
    ids = {kind: ident for kind, ident in ids.items() if ident != UNREADABLE}
    if len(set(ids.values())) <= 1:
        return
    groups: dict[str | None, list[str]] = {}
    for kind, ident in ids.items():
        groups.setdefault(ident, []).append(present[kind].name)
    parts = [f"{_joined(names)} {'from run ' + ident if ident else 'without a run id'}"
             for ident, names in groups.items()]
    files = paths["yaml"].parent / f"{paths['yaml'].stem}.*"
    raise MixedResultsError(f"{files}: the result files come from different fits "
                            f"({'; '.join(parts)}), as when a fit is killed while it "
                            f"replaces them; {advice}")


def _joined(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
