"""Project files: parse (lark) -> transform -> types -> validate.

``load_project(path)`` is the one entry point: it returns a validated,
frozen :class:`Project` (or, for a file with an ``experiments`` block, a
:class:`qfit.project.joint.JointProject` of several) or raises :class:`qfit.errors.ProjectError` with the
file, line and column of the offending token.
"""

from __future__ import annotations

from pathlib import Path

from qfit.errors import ProjectError
from qfit.project.types import (Control, Geometry, JointFile, Objective, Output, Param,
                                Project, Span, State, TimeSlice)

__all__ = ["load_project", "parse_project", "Project", "TimeSlice", "Objective", "State",
           "Param", "Control", "Output", "Geometry", "Span"]


def parse_project(text: str, path="<string>", check_files: bool = True) -> Project:
    """Parse and validate project text as if read from ``path``."""
    from qfit.project.transform import build_project
    from qfit.project.validate import validate

    project = build_project(text, path)
    if isinstance(project, JointFile):
        from qfit.project.joint import load_joint, validate_joint

        validate_joint(project)
        return load_joint(project, check_files=check_files)
    validate(project, check_files=check_files)
    return project


#: a project file larger than this is refused before it is read: projects are
#: a few kilobytes, so such a file is the wrong file
MAX_PROJECT_BYTES = 64 * 2**20


def _read_project_bytes(path: Path) -> bytes:
    """The file's bytes; a missing, special or oversized file is a ProjectError
    that says which it is (read once, with a size limit, so that a device such
    as /dev/zero cannot fill the memory)."""
    import os

    from qfit.filekind import not_a_file

    kind = not_a_file(path)
    if kind == "not found":
        raise ProjectError(path, None, None, "project file not found")
    if kind is not None:
        raise ProjectError(path, None, None, f"is {kind}, not a project file")
    info = os.stat(path)
    if info.st_size > MAX_PROJECT_BYTES:
        raise ProjectError(path, None, None, f"is {info.st_size} bytes; a project file has at "
                           f"most {MAX_PROJECT_BYTES // 2**20} MiB (is this the right file?)")
    try:
        with open(path, "rb") as handle:
            raw = handle.read(MAX_PROJECT_BYTES + 1)
    except OSError as exc:
        raise ProjectError(path, None, None, f"cannot read project file: {exc.strerror}") from None
    if len(raw) > MAX_PROJECT_BYTES:  # it grew while being read
        raise ProjectError(path, None, None, f"has more than {MAX_PROJECT_BYTES // 2**20} MiB; "
                           "a project file is smaller (is this the right file?)")
    return raw


def load_project(path, check_files: bool = True) -> Project:
    path = Path(path)
    raw = _read_project_bytes(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ProjectError(path, line, col, "the project file is not UTF-8 text") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return parse_project(text, path, check_files=check_files)
