"""Project files: parse (lark) -> transform -> types -> validate.

``load_project(path)`` is the one entry point: it returns a validated,
frozen :class:`Project` or raises :class:`qfit.errors.ProjectError` with the
file, line and column of the offending token.
"""

from __future__ import annotations

from pathlib import Path

from qfit.errors import ProjectError
from qfit.project.types import (Control, Geometry, Objective, Output, Param, Project, Span,
                                State, TimeSlice)

__all__ = ["load_project", "parse_project", "Project", "TimeSlice", "Objective", "State",
           "Param", "Control", "Output", "Geometry", "Span"]


def parse_project(text: str, path="<string>", check_files: bool = True) -> Project:
    """Parse and validate project text as if read from ``path``."""
    from qfit.project.transform import build_project
    from qfit.project.validate import validate

    project = build_project(text, path)
    validate(project, check_files=check_files)
    return project


def load_project(path, check_files: bool = True) -> Project:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ProjectError(path, None, None, "project file not found") from None
    except IsADirectoryError:
        raise ProjectError(path, None, None, "is a directory, not a project file") from None
    except OSError as exc:
        raise ProjectError(path, None, None, f"cannot read project file: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        col = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ProjectError(path, line, col, "the project file is not UTF-8 text") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return parse_project(text, path, check_files=check_files)
