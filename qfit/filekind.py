"""What a path that should be a regular file is instead, in words for messages."""

from __future__ import annotations

import os
import stat


def not_a_file(path) -> str | None:
    """None for a regular file (or a link to one); otherwise what the path is:
    'not found', 'a symbolic link to a file that does not exist (TARGET)',
    'a directory', 'a named pipe (FIFO)', 'a device' or 'not a regular file'."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        if os.path.islink(path):
            return f"a symbolic link to a file that does not exist ({os.readlink(path)})"
        return "not found"
    except OSError as exc:
        return f"not readable ({exc.strerror})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def data_file_problem(block: str, name: str, path) -> str | None:
    """The message for a control's or output's data file that cannot be read
    as one (None if it is a regular file)."""
    kind = not_a_file(path)
    if kind is None:
        return None
    what = kind if kind == "not found" else f"is {kind}, not a data file"
    return (f"data file of {block} '{name}' {what}: {path} (paths are relative to the "
            f"project file)")
