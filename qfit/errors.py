"""Error types of qfit.

Every error a user can cause derives from :class:`QfitError`.  Its ``str()``
is the complete user message (without the ``qfit: error:`` prefix the CLI
adds); ``exit_status`` is the process exit code the CLI uses for it.  Only
``qfit.cli`` prints or exits; everything else raises.
"""

from __future__ import annotations

#: the process exit codes: success (a fit: converged), anything else, bad input,
#: a fit that did not converge (its results are written all the same), a fit
#: that converged with warnings under --strict
EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_WARNINGS = 0, 1, 2, 3, 4


class QfitError(Exception):
    """Base class: a problem the user can fix.  Exit status 2 (bad input)."""

    exit_status = EXIT_BAD_INPUT

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


#: characters of an offending token a message quotes
SHOWN = 40


def shown(text: str) -> str:
    """A token as a message quotes it: in full, or its first SHOWN characters
    and '...' (a corrupted line can be megabytes long)."""
    if len(text) > SHOWN:
        return repr(text[:SHOWN]) + "..."
    return repr(text)


def caret_excerpt(source_line: str, col: int, width: int = 1) -> str:
    """The offending source line and a caret under column ``col`` (1-based)."""
    line = source_line.rstrip("\r\n").expandtabs(1)
    pad = " " * max(col - 1, 0)
    return f"    {line}\n    {pad}{'^' * max(width, 1)}"


class ProjectError(QfitError):
    """A malformed or inconsistent project file, with a source position.

    ``line`` and ``col`` are 1-based.  When ``source_line`` is known the message
    shows it with a caret under the offending column, as lark does.
    """

    def __init__(self, path, line: int | None, col: int | None, message: str,
                 source_line: str | None = None, width: int = 1):
        self.path = str(path)
        self.line = line
        self.col = col
        self.source_line = source_line
        self.width = width
        self.detail = message
        super().__init__(self._compose())

    def _compose(self) -> str:
        where = self.path
        if self.line is not None:
            where += f":{self.line}"
            if self.col is not None:
                where += f":{self.col}"
        text = f"{where}: {self.detail}"
        if self.source_line is not None and self.col is not None:
            text += "\n" + caret_excerpt(self.source_line, self.col, self.width)
        return text


class DataError(QfitError):
    """A measurement data file that cannot be used (names file and line)."""

    def __init__(self, path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.detail = message
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {message}")


class ModelError(QfitError):
    """A model that cannot be found, loaded, or does not fit the project."""


class OptionError(QfitError):
    """A command-line option or setting with an invalid value."""


class IntegrationError(QfitError):
    """The integrator could not continue (step size underflow, too many steps,
    a switching event it cannot resolve).  Names trajectory and time."""

    exit_status = EXIT_FAILURE

    def __init__(self, message: str, trajectory: int | None = None,
                 time: float | None = None, status=None):
        self.trajectory = trajectory
        self.time = time
        self.status = status
        super().__init__(message)
