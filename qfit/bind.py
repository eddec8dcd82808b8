"""Bind a parsed project to its model and its measurement data.

This is the step between the project file and everything that computes:
``check``, ``simulate`` and ``fit`` all start from a :class:`BoundProject`.
It loads the model named by the ``model`` key, checks that the project's
names match the model's (and that the model's ``observes`` names its own
outputs and states), and loads (through the HDF5 cache) every control
and output data file or channel, applies its gain, checks that it covers
the horizon [t0, t0 + t_end] of the recording and moves its times onto the
model's clock, which starts at t0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from qfit.errors import DataError, ModelError
from qfit.project.transform import suggest
from qfit.project.types import Project

#: A data file may end up to this many sample times before the horizon (the
#: last sample of a 43 s file at 100 Hz lies at 42.99 s).
END_TOLERANCE_SAMPLES = 1.0


@dataclass(frozen=True, eq=False)
class BoundProject:
    project: Project
    model: object
    controls: tuple        # Series per control, in project order
    outputs: tuple         # Series per output, in project order

    @property
    def state_order(self) -> list[int]:
        """Project state index for each model state."""
        return _order(self.model.states, self.project.states)

    @property
    def param_order(self) -> list[int]:
        return _order(self.model.params, self.project.params)

    @property
    def control_order(self) -> list[int]:
        return _order(self.model.controls, self.project.controls)


def _order(model_names, rows) -> list[int]:
    index = {row.name: i for i, row in enumerate(rows)}
    return [index[name] for name in model_names]


def load_model_for(project: Project):
    """The project's model, with its names checked against the project's."""
    from qfit.models.registry import check_model_names, check_observes, load_model

    try:
        model = load_model(project.model, project.base_dir)
    except ModelError as exc:
        raise project.error_at(project.model_span, str(exc)) from None
    spans = dict(project.block_spans)
    for kind, rows in (("states", project.states), ("params", project.params),
                       ("controls", project.controls)):
        try:
            check_model_names(model, kind, [row.name for row in rows])
        except ModelError as exc:
            raise project.error_at(spans.get(kind, project.model_span), str(exc)) from None
    try:
        check_observes(model)
    except ModelError as exc:
        raise project.error_at(project.model_span, str(exc)) from None
    # A project may fit a subset of the model's outputs (not every signal is
    # measured), but every output it names must exist.
    for row in project.outputs:
        if row.name not in model.outputs:
            raise project.error(row, "name", f"model {model.name} has no output "
                                f"'{row.name}'{suggest(row.name, model.outputs)} (outputs: "
                                f"{', '.join(model.outputs)})")
    return model


def bind(project: Project, *, force: bool = False,
         progress: Callable[[str], Callable[[float], None] | None] | None = None,
         outputs_required: bool = True) -> BoundProject:
    """Load model and data.  ``progress(label)`` may return a callback for
    long cache builds.  With ``outputs_required=False`` (simulate, which may
    be about to create them) a missing output data file gives ``None``."""
    model = load_model_for(project)
    signals = [("control", row) for row in project.controls]
    signals += [("output", row) for row in project.outputs]
    loaded = _load_signals(project, signals, force, progress, outputs_required)
    for (block, row), series in zip(signals, loaded):
        if series is not None:
            _check_times(project, block, row, series)
    # onto the model's clock, which starts at t0 (so a window cut out of a
    # recording fits as a file that starts there does)
    loaded = [None if series is None else series.shifted(-project.t0) for series in loaded]
    n = len(project.controls)
    return BoundProject(project, model, tuple(loaded[:n]), tuple(loaded[n:]))


def _load_signals(project: Project, signals, force: bool, progress,
                  outputs_required: bool) -> list:
    """The Series of every (block, row), gains applied; the channels of one
    multi-channel file are read together."""
    from qfit.data.channels import ChannelRequest, load_channels
    from qfit.filekind import data_file_problem, not_a_file

    loaded: list = [None] * len(signals)
    by_file: dict = {}
    for i, (block, row) in enumerate(signals):
        path = project.resolve(row.data_file)
        if block == "output" and not outputs_required and not_a_file(path) == "not found":
            continue
        problem = data_file_problem(block, row.name, path)
        if problem:
            raise project.error(row, "file", problem)
        if row.channel is not None:
            by_file.setdefault(path, []).append(i)
            continue
        callback = progress(row.data_file) if progress else None
        loaded[i] = _load_plain(path, row, force, callback)
    for path, members in by_file.items():
        rows = [signals[i][1] for i in members]
        callback = progress(rows[0].data_file) if progress else None
        requests = [ChannelRequest(row.channel, row.sample_time, row.smooth) for row in rows]
        series = load_channels(path, requests, force=force, progress=callback)
        for i, one in zip(members, series):
            loaded[i] = one
    return [None if series is None else series.scaled(row.gain)
            for series, (_, row) in zip(loaded, signals)]


def _load_plain(path, row, force: bool, callback):
    """A one-value-per-line file; one with the suffix of a table gets a hint
    when it does not parse as one."""
    from qfit.data import load_series
    from qfit.project.types import MULTI_CHANNEL_SUFFIXES

    try:
        return load_series(path, row.sample_time, row.smooth, force=force, progress=callback)
    except DataError as exc:
        if path.suffix.lower() not in MULTI_CHANNEL_SUFFIXES:
            raise
        raise DataError(exc.path, f"{exc.detail}; to read one channel of a table, name it "
                        f"after the file: {row.file}:CHANNEL", exc.line) from None


def _check_times(project: Project, block: str, row, series) -> None:
    """The sampletime column against the file's times, and the horizon
    [t0, t0 + t_end] against the samples."""
    what = f"{block} '{row.name}'"
    if series.channel is not None:
        # a channel with its own times ignores the sampletime column (qfit
        # simulate places the samples of a file it writes anew with it)
        if not series.timed and row.sample_time == 0:
            raise project.error(row, "sampletime", f"{what}: {row.file} gives no sample times "
                                "(no time variable t or time of the same length); give the "
                                "time between its samples in the sampletime column")
    if not series.n_samples:
        raise project.error(row, "file", f"{what}: {row.file} has no samples")
    if not math.isfinite(series.t_end):   # every later time would overflow
        raise project.error(row, "sampletime", f"{what}: {series.n_samples} samples at "
                            f"{row.sample_time:g} s end beyond the largest number; the sample "
                            "time is too large")
    slack = END_TOLERANCE_SAMPLES * series.spacing + 1e-12 * max(1.0, abs(project.end))
    if series.t_start > project.start + slack or series.t_end < project.end - slack:
        if series.timed:
            have = f"{series.n_samples} samples covering {series.t_start:g} .. {series.t_end:g} s"
        else:
            have = (f"{series.n_samples} samples at {row.sample_time:g} s, covering "
                    f"0 .. {series.t_end:g} s")
        short = "shorter than" if series.t_end - series.t_start < project.horizon else "outside"
        t0 = f" (t0 = {project.t0:g})" if project.t0 else ""
        raise project.error(row, "file", f"{what}: {series.path} has {have}, {short} the "
                            f"horizon {project.horizon_text()}{t0} of the timing block")
