"""Semantic checks of a parsed project, each pointing at the offending token.

* states, params: min <= init <= max; sigma > 0 (``inf`` = no prior);
  scale > 0;
* geometry: min <= init <= max for delay and offset;
* controls, outputs: sample time > 0 (or 0 for a channel of a file with
  a time column), gain finite and not 0; outputs: sigma >= MIN_OUTPUT_SIGMA,
  0 <= curvature factor f <= MAX_CURVATURE_FACTOR;
* timing: end times > 0 and strictly increasing, at least one shooting
  interval per slice;
* objective: nstop >= 0;
* ``residual_grid``: ``samples`` or ``equidistant``; ``equidistant`` needs
  nstop >= 1 and at most MAX_GRID_POINTS residuals per output, ``samples``
  at most MAX_GRID_POINTS grid times (shooting intervals times nstop);
* ``integrator``: ``rkf45``, ``rodas`` or ``auto``;
* names unique within states, params, controls and outputs;
* every referenced data file exists (paths relative to the project file);
* names have at most MAX_NAME_CHARS characters, file names and the model
  at most MAX_PATH_CHARS, and file names hold no NUL (checked first: later
  messages quote them, and the system refuses such names).
"""

from __future__ import annotations

import math

from qfit.errors import shown
from qfit.filekind import data_file_problem
from qfit.project.types import INTEGRATORS, RESIDUAL_GRIDS, Project


#: limits that catch typos before they exhaust memory
MAX_INTERVALS = 10_000
MAX_NSTOP = 100_000
#: residuals per output of an equidistant grid, m (nstop + 1): each is a row
#: of the Jacobian, so more is a typo, not a project; also the most grid
#: times, m nstop, the samples grid picks its samples by
MAX_GRID_POINTS = 10_000_000
#: the longest name of a state, parameter, control or output (each must match
#: a name of the model) and the longest file name or model (Linux's PATH_MAX):
#: a longer one is a corrupted line, not a name
MAX_NAME_CHARS, MAX_PATH_CHARS = 255, 4096
#: the smallest sigma and the largest curvature factor f of an output: the
#: residuals are w / sigma (z - xi) with weights w up to 1 + f n (n samples),
#: so beyond these they overflow; no measurement is that exact, no weighting
#: that steep
MIN_OUTPUT_SIGMA, MAX_CURVATURE_FACTOR = 1e-100, 1e6


def validate(project: Project, check_files: bool = True) -> None:
    err = project.error
    _check_names(project)

    previous = 0.0
    for piece in project.timing:
        if not (piece.t_end > 0 and math.isfinite(piece.t_end)):
            raise err(piece, "t_end", f"end time of time slice {piece.number} must be a finite "
                      f"number > 0, found {piece.t_end:g}")
        if piece.t_end <= previous:
            raise err(piece, "t_end", f"end times must increase strictly: time slice "
                      f"{piece.number} ends at {piece.t_end:g}, not after the previous slice's "
                      f"end {previous:g}")
        if piece.n_intervals < 1:
            raise err(piece, "#shoot", f"time slice {piece.number} needs at least one shooting "
                      f"interval, found {piece.n_intervals}")
        previous = piece.t_end

    total = sum(piece.n_intervals for piece in project.timing)
    if total > MAX_INTERVALS:
        raise err(project.timing[-1], "#shoot", f"{total} shooting intervals in all is too "
                  f"many (at most {MAX_INTERVALS})")
    if project.objective.nstop > MAX_NSTOP:
        raise err(project.objective, "nstop", f"nstop {project.objective.nstop} is too large "
                  f"(at most {MAX_NSTOP}; 0 takes every measurement sample)")
    if project.objective.nstop < 0:
        raise err(project.objective, "nstop", f"nstop must be >= 0 (0: one residual per "
                  f"measurement sample), found {project.objective.nstop}")
    _check_residual_grid(project, total)
    check_integrator(project)

    check_unknown_rows(project, "state", project.states)
    check_unknown_rows(project, "parameter", project.params)

    for out, geo in zip(project.outputs, project.geometry):
        _check_range(project, geo, "min_d", "init_d", "max_d", geo.delay_min, geo.delay_init,
                     geo.delay_max, f"delay of output '{out.name}'")
        _check_range(project, geo, "min_o", "init_o", "max_o", geo.offset_min, geo.offset_init,
                     geo.offset_max, f"offset of output '{out.name}'")

    for block, rows in (("control", project.controls), ("output", project.outputs)):
        for row in rows:
            _check_signal(project, block, row)
    _check_output_weights(project)

    for block, rows in (("state", project.states), ("parameter", project.params),
                        ("control", project.controls), ("output", project.outputs)):
        seen = {}
        for row in rows:
            if row.name in seen:
                raise err(row, "name", f"{block} name '{row.name}' is used twice (first as "
                          f"{block} {seen[row.name]})")
            seen[row.name] = row.number

    if check_files:
        for block, rows in (("control", project.controls), ("output", project.outputs)):
            for row in rows:
                problem = data_file_problem(block, row.name, project.resolve(row.data_file))
                if problem:
                    raise err(row, "file", problem)


def check_unknown_rows(project, block: str, rows) -> None:
    """Bounds, prior sigma and scale of state or parameter rows (``block``),
    and names that are unique and not too long."""
    err = project.error
    seen = {}
    for row in rows:
        if len(row.name) > MAX_NAME_CHARS:
            raise err(row, "name", f"the name of {block} {row.number} is {len(row.name)} "
                      f"characters long (at most {MAX_NAME_CHARS}): {shown(row.name)}")
        _check_range(project, row, "min", "init", "max", row.min, row.init, row.max,
                     f"{block} '{row.name}'")
        if not row.sigma > 0:
            raise err(row, "sigma", f"sigma of {block} '{row.name}' must be > 0 "
                      f"(inf switches the prior off), found {row.sigma:g}")
        if not (row.scale > 0 and math.isfinite(row.scale)):
            raise err(row, "sca", f"scale of {block} '{row.name}' must be a finite number "
                      f"> 0, found {row.scale:g}")
        if row.name in seen:
            raise err(row, "name", f"{block} name '{row.name}' is used twice (first as "
                      f"{block} {seen[row.name]})")
        seen[row.name] = row.number


def _check_signal(project: Project, block: str, row) -> None:
    """Sample time and gain of a control or an output.  A channel of a
    multi-channel file may have sample time 0 (its times come from the file;
    :mod:`qfit.bind` checks that they do)."""
    err = project.error
    if row.channel is not None and row.sample_time == 0:
        pass
    elif not (row.sample_time > 0 and math.isfinite(row.sample_time)):
        zero = " (0 only for a channel of a file with a time column)" if row.sample_time == 0 else ""
        raise err(row, "sampletime", f"sample time of {block} '{row.name}' must be a "
                  f"finite number > 0{zero}, found {row.sample_time:g}")
    if not (math.isfinite(row.gain) and row.gain != 0):
        raise err(row, "gain", f"gain of {block} '{row.name}' must be a finite number other "
                  f"than 0 (data = gain * file value), found {row.gain:g}")


def _check_output_weights(project: Project) -> None:
    """sigma and curvature factor f of each output (the residuals' scale)."""
    err = project.error
    for row in project.outputs:
        if not (row.sigma > 0 and math.isfinite(row.sigma)):
            raise err(row, "sigma", f"sigma of output '{row.name}' must be a finite number > 0, "
                      f"found {row.sigma:g}")
        if row.sigma < MIN_OUTPUT_SIGMA:
            raise err(row, "sigma", f"sigma of output '{row.name}' is too small: "
                      f"{row.sigma:g} (at least {MIN_OUTPUT_SIGMA:g}; the residuals are "
                      f"divided by it and would overflow)")
        if not (row.curvature >= 0 and math.isfinite(row.curvature)):
            raise err(row, "f", f"curvature factor f of output '{row.name}' must be >= 0 "
                      f"(0: no weighting), found {row.curvature:g}")
        if row.curvature > MAX_CURVATURE_FACTOR:
            raise err(row, "f", f"curvature factor f of output '{row.name}' is too large: "
                      f"{row.curvature:g} (at most {MAX_CURVATURE_FACTOR:g}; the seed uses 5)")


def _check_names(project: Project) -> None:
    if len(project.model) > MAX_PATH_CHARS:
        raise project.error_at(project.model_span, f"the model is {len(project.model)} "
                               f"characters long (at most {MAX_PATH_CHARS}): "
                               f"{shown(project.model)}")
    for block, rows in (("state", project.states), ("parameter", project.params),
                        ("control", project.controls), ("output", project.outputs)):
        for row in rows:
            if len(row.name) > MAX_NAME_CHARS:
                raise project.error(row, "name", f"the name of {block} {row.number} is "
                                    f"{len(row.name)} characters long (at most "
                                    f"{MAX_NAME_CHARS}): {shown(row.name)}")
    for block, rows in (("control", project.controls), ("output", project.outputs)):
        for row in rows:
            if len(row.file) > MAX_PATH_CHARS:
                raise project.error(row, "file", f"the file name of {block} '{row.name}' is "
                                    f"{len(row.file)} characters long (at most "
                                    f"{MAX_PATH_CHARS}): {shown(row.file)}")
            if "\0" in row.file:   # the system cannot even look such a name up
                raise project.error(row, "file", f"the file name of {block} '{row.name}' "
                                    f"contains a NUL character: {shown(row.file)}")


def _check_residual_grid(project: Project, n_intervals: int) -> None:
    from qfit.project.transform import suggest

    grid, nstop = project.residual_grid, project.objective.nstop
    if grid not in RESIDUAL_GRIDS:
        raise project.error_at(project.key_span("residual_grid"), f"unknown residual grid "
                               f"{shown(grid)}{suggest(grid, RESIDUAL_GRIDS)} (residual_grid is "
                               f"{' or '.join(RESIDUAL_GRIDS)})")
    if grid != "equidistant":
        # the samples nearest to n_intervals * nstop grid times: the grid is
        # built in full before its duplicates are dropped
        if n_intervals * nstop > MAX_GRID_POINTS:
            raise project.error(project.objective, "nstop", f"nstop {nstop} over {n_intervals} "
                                f"shooting intervals takes {n_intervals * nstop} grid times "
                                f"per output (at most {MAX_GRID_POINTS}); lower nstop, or "
                                f"write 0 to take every sample")
        return
    if nstop < 1:
        raise project.error(project.objective, "nstop", "residual_grid = equidistant needs "
                            "nstop >= 1 (the grid steps per shooting interval), found "
                            f"{nstop}; nstop = 0 (every sample) is residual_grid = samples")
    if n_intervals * (nstop + 1) > MAX_GRID_POINTS:
        raise project.error(project.objective, "nstop", f"residual_grid = equidistant with "
                            f"nstop {nstop} over {n_intervals} shooting intervals takes "
                            f"{n_intervals * (nstop + 1)} residuals per output (at most "
                            f"{MAX_GRID_POINTS}); lower nstop")


def check_integrator(project) -> None:
    """The ``integrator`` key's value, at its position."""
    from qfit.project.transform import suggest

    name = project.integrator
    if name not in INTEGRATORS:
        raise project.error_at(project.key_span("integrator"), f"unknown integrator "
                               f"{shown(name)}{suggest(name, INTEGRATORS)} (integrator is "
                               f"{', '.join(INTEGRATORS[:-1])} or {INTEGRATORS[-1]})")


def _check_range(project, row, c_min, c_init, c_max, lo, init, hi, what):
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise project.error(row, c_min, f"bounds of {what} are empty: min {lo:g} > max {hi:g}")
    if not lo <= init <= hi:
        raise project.error(row, c_init, f"initial value of {what} lies outside its bounds: "
                            f"{init:g} is not in [{lo:g}, {hi:g}]")
    if not math.isfinite(init):
        raise project.error(row, c_init, f"initial value of {what} must be finite")
