"""The parsed project: frozen dataclasses that remember where they came from.

Every object row keeps the source position of each of its fields, so checks
that run long after parsing (model names, data files, bounds) can still point
at the offending token with a caret.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Span:
    """1-based line and column of a token and its width in characters."""

    line: int
    col: int
    width: int = 1


@dataclass(frozen=True)
class Row:
    """Fields shared by every object row: its number and field positions."""

    number: int
    spans: tuple[tuple[str, Span], ...] = field(default=(), repr=False, compare=False)

    def span(self, column: str) -> Span | None:
        for name, span in self.spans:
            if name == column:
                return span
        return None


@dataclass(frozen=True)
class TimeSlice(Row):
    t_end: float = 0.0
    n_intervals: int = 1


@dataclass(frozen=True)
class Objective(Row):
    name: str = "LSQ"
    unit: str = "-"
    min: float = 0.0
    max: float = 1.0
    scale: float = 1.0
    nstop: int = 0


@dataclass(frozen=True)
class Unknown(Row):
    """A state's initial value or a parameter: bounds, start value, prior."""

    name: str = ""
    unit: str = "-"
    min: float = 0.0
    init: float = 0.0
    max: float = 0.0
    sigma: float = float("inf")
    scale: float = 1.0
    fix: bool = True


@dataclass(frozen=True)
class State(Unknown):
    pass


@dataclass(frozen=True)
class Param(Unknown):
    pass


#: suffixes of the files whose ``file`` column may name a channel,
#: ``drive.csv:n_mot``: the formats of :mod:`qfit.data.formats` (a test
#: keeps the two lists equal; the project layer does not import the data layer)
MULTI_CHANNEL_SUFFIXES = (".csv", ".tsv", ".mat", ".mf4", ".mdf", ".mf3")


def split_source(file: str) -> tuple[str, str | None]:
    """``drive.csv:n_mot`` -> ``("drive.csv", "n_mot")``; a name without a
    channel part (or whose part before the last colon is no multi-channel
    file) -> ``(file, None)``."""
    head, colon, channel = file.rpartition(":")
    if colon and channel and head.lower().endswith(MULTI_CHANNEL_SUFFIXES):
        return head, channel
    return file, None


#: the gains that may be written by name: the file's unit -> the SI unit
#: (rpm -> rad/s, km/h -> m/s, degrees -> rad)
NAMED_GAINS = {"rpm": math.pi / 30.0, "kmh": 1.0 / 3.6, "deg": math.pi / 180.0}


@dataclass(frozen=True)
class Signal(Row):
    """A control or an output: where its samples come from and their gain
    (data = gain * file value, :data:`NAMED_GAINS` or a number)."""

    name: str = ""
    unit: str = "-"
    file: str = ""
    smooth: bool = False
    sample_time: float = 1.0

    @property
    def data_file(self) -> str:
        """The file part of ``file`` (without a ``:channel``)."""
        return split_source(self.file)[0]

    @property
    def channel(self) -> str | None:
        """The channel named after the file, or None for a one-value-per-line file."""
        return split_source(self.file)[1]


@dataclass(frozen=True)
class Control(Signal):
    gain: float = 1.0


@dataclass(frozen=True)
class Output(Signal):
    sigma: float = 1.0
    curvature: float = 0.0
    use: bool = True
    gain: float = 1.0


@dataclass(frozen=True)
class Geometry(Row):
    """Delay and level offset of the output with the same object number."""

    delay_min: float = 0.0
    delay_init: float = 0.0
    delay_max: float = 0.0
    delay_fix: bool = True
    offset_min: float = 0.0
    offset_init: float = 0.0
    offset_max: float = 0.0
    offset_fix: bool = True


@dataclass(frozen=True)
class Experiment(Row):
    """One row of a joint project's ``experiments`` block: a name and the
    experiment's own project file, relative to the joint file."""

    name: str = ""
    file: str = ""


#: values of the ``residual_grid`` key (:mod:`qfit.fit.problem`); the first is the default
RESIDUAL_GRIDS = ("samples", "equidistant")

#: values of the ``integrator`` key (qfit.integrate.solve.METHODS); the first is the default
INTEGRATORS = ("rkf45", "rodas", "auto")


class _SourceFile:
    """What a project file and a joint project file share: their folder, the
    spans of their keys (``path``, ``key_spans``) and errors that point into
    their text (``source``)."""

    def key_span(self, key: str) -> Span | None:
        """Where the value of key ``key`` stands (None if the key is not set)."""
        return next((span for name, span in self.key_spans if name == key), None)

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def resolve(self, relative: str) -> Path:
        """A data, model or experiment file named in the file, relative to it."""
        return self.base_dir / relative

    def error(self, row: Row | None, column: str | None, message: str):
        """A ProjectError pointing at ``column`` of ``row`` (or the row's number)."""
        span = None
        if row is not None:
            span = row.span(column) if column else None
            if span is None:
                span = row.span("number")
        return self.error_at(span, message)

    def error_at(self, span: Span | None, message: str):
        from qfit.errors import ProjectError

        if span is None:
            return ProjectError(self.path, None, None, message)
        lines = self.source.split("\n")
        text = lines[span.line - 1] if 0 < span.line <= len(lines) else None
        return ProjectError(self.path, span.line, span.col, message, text, span.width)


@dataclass(frozen=True)
class Project(_SourceFile):
    """A whole project file.  Tuples are ordered by object number.

    ``geometry`` has one entry per output (outputs without a geometry row get
    delay 0 and offset 0, both fixed, and no source spans).  ``residual_grid``
    is the value of the optional key of that name (one of
    :data:`RESIDUAL_GRIDS`); ``key_spans`` locate the values of the keys.
    ``t0`` (optional key, default 0) is where the horizon starts in the
    recording's time: the time slices' end times count from it, so the
    horizon is [t0, t0 + t_end of the last slice] of the recording and
    [0, t_end] on the model's clock (data times are moved by -t0 when they
    are loaded).  ``integrator`` (optional key, one of :data:`INTEGRATORS`)
    is the stepper the model is integrated with.
    """

    path: Path
    model: str
    timing: tuple[TimeSlice, ...]
    objective: Objective
    states: tuple[State, ...]
    params: tuple[Param, ...]
    controls: tuple[Control, ...]
    outputs: tuple[Output, ...]
    geometry: tuple[Geometry, ...]
    residual_grid: str = RESIDUAL_GRIDS[0]
    t0: float = 0.0
    integrator: str = INTEGRATORS[0]
    model_span: Span | None = field(default=None, compare=False, repr=False)
    key_spans: tuple[tuple[str, Span], ...] = field(default=(), compare=False, repr=False)
    block_spans: tuple[tuple[str, Span], ...] = field(default=(), compare=False, repr=False)
    source: str = field(default="", compare=False, repr=False)

    @property
    def horizon(self) -> float:
        """The length of the horizon (the last slice's end time)."""
        return self.timing[-1].t_end

    @property
    def start(self) -> float:
        """Where the horizon starts in the recording's time, ``t0``."""
        return self.t0

    @property
    def end(self) -> float:
        """Where the horizon ends in the recording's time, ``t0`` + the horizon."""
        return self.t0 + self.horizon

    def horizon_text(self) -> str:
        """The horizon for messages: its length, or where it lies in the
        recording when it starts at t0 != 0."""
        if self.t0 == 0:
            return f"{self.horizon:g} s"
        return f"{self.start:g} .. {self.end:g} s"

    @property
    def n_intervals(self) -> int:
        return sum(s.n_intervals for s in self.timing)

    def shooting_grid(self):
        """Node times 0 = t_0 < t_1 < ... < t_m = horizon, on the model's
        clock, which starts at ``t0`` of the recording: each slice split
        equidistantly."""
        import numpy as np

        pieces = []
        start = 0.0
        for piece in self.timing:
            pieces.append(np.linspace(start, piece.t_end, piece.n_intervals + 1)[:-1])
            start = piece.t_end
        pieces.append(np.array([start]))
        return np.concatenate(pieces)



#: the blocks and keys of a joint project file; everything else belongs to its
#: experiments (the integrator, for the one batched integration of all of them)
JOINT_BLOCKS = ("experiments", "params")
JOINT_KEYS = ("model", "integrator")


@dataclass(frozen=True)
class JointFile(_SourceFile):
    """A joint project file as written: the model, the shared parameter rows
    and the experiment rows (:mod:`qfit.project.joint` loads the experiments)."""

    path: Path
    model: str
    params: tuple[Param, ...]
    experiments: tuple[Experiment, ...]
    #: the ``integrator`` key of the joint file (None: the first experiment's)
    integrator: str | None = None
    model_span: Span | None = field(default=None, compare=False, repr=False)
    key_spans: tuple[tuple[str, Span], ...] = field(default=(), compare=False, repr=False)
    block_spans: tuple[tuple[str, Span], ...] = field(default=(), compare=False, repr=False)
    source: str = field(default="", compare=False, repr=False)
