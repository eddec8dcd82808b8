"""The residual file ``project.residuals``: the residuals of the fit at its solution.

One row per residual of every output with data (outputs left out of the
objective too), in the project's output order and then by time:

    output  time  raw  weighted

``output`` is the project's output number (the row number in the outputs
block), ``time`` the model time tau_j + d of the residual, ``raw`` the
residual z - xi - o and ``weighted`` w (z - xi - o) / sigma, the fit's
residual (:mod:`qfit.fit.problem`).  Header lines start with ``#`` (skipped
by gnuplot and Octave's ``load``); the second names the outputs, their units
and whether they are in the objective.  ``qfit plot`` draws the residual
figures from this file, so they show exactly what was fitted.
"""

from __future__ import annotations

import io
import re

import numpy as np

from qfit.atomic import write_text_atomic
from qfit.fit.result import FitResult, OutputResiduals

NUMBER_FORMAT = "%.12g"
_OUTPUT = re.compile(r"(\d+):(\S+?)\[([^\]]*)\]\((used|unused),(\S+)Hz\)")


def format_residuals(result: FitResult) -> str:
    buf = io.StringIO()
    buf.write(f"# qfit {result.version} residuals: project {result.project}, model "
              f"{result.model}, {result.status}\n")
    buf.write("# outputs: " + " ".join(
        f"{i}:{r.name}[{r.unit}]({'used' if r.used else 'unused'},{r.sample_rate!r}Hz)"
        for i, r in enumerate(result.residuals)) + "\n")
    buf.write("# columns: 1:output 2:time[s] 3:raw 4:weighted\n")
    for i, r in enumerate(result.residuals):
        if not len(r.time):
            continue
        table = np.column_stack([np.full(len(r.time), i, dtype=float), r.time, r.raw,
                                 r.weighted])
        row = "%d " + " ".join([NUMBER_FORMAT] * 3) + "\n"
        buf.write((row * len(table)) % tuple(table.ravel().tolist()))
    return buf.getvalue()


def write_residuals(result: FitResult, path):
    return write_text_atomic(path, format_residuals(result))


class ResidualFileError(ValueError):
    """A residual file that cannot be read."""


def read_residuals(path) -> tuple[OutputResiduals, ...]:
    """The residuals of a file written by :func:`write_residuals`."""
    outputs = None
    try:
        with open(path, encoding="utf-8") as handle:
            for line in handle:
                if not line.startswith("#"):
                    break
                if line.startswith("# outputs:"):
                    outputs = _OUTPUT.findall(line)
        if outputs is None:
            raise ResidualFileError(f"{path}: not a qfit residual file (no '# outputs:' header)")
        table = np.loadtxt(path, comments="#", ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        if isinstance(exc, ResidualFileError):
            raise
        raise ResidualFileError(f"{path}: cannot read the residual file: {exc}") from None
    if table.size and table.shape[1] != 4:
        raise ResidualFileError(f"{path}: expected 4 columns, found {table.shape[1]}")
    column = table[:, 0] if table.size else np.zeros(0)
    result = []
    for number, name, unit, used, rate in outputs:
        rows = table[column == int(number)] if table.size else np.zeros((0, 4))
        result.append(OutputResiduals(name=name, unit=unit, used=used == "used",
                                      sample_rate=float(rate), time=rows[:, 1], raw=rows[:, 2],
                                      weighted=rows[:, 3]))
    return tuple(result)
