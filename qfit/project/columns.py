"""The block tables of Appendix A.2: which columns each block has, their types.

One table serves the reader (typed column checks), the writer (round trip)
and the error messages (column names as users see them in the listing's
``**`` header lines).
"""

from __future__ import annotations

from dataclasses import dataclass

from qfit.project import types as t

INT, DOUBLE, BOOL, STRING, GAIN = "int", "double", "bool", "string", "gain"


@dataclass(frozen=True)
class Column:
    name: str        # as shown to users
    attr: str        # dataclass attribute
    kind: str        # INT, DOUBLE, BOOL or STRING


@dataclass(frozen=True)
class BlockSpec:
    signature: str
    row_type: type
    columns: tuple[Column, ...]
    required: bool
    what: str        # "time slice", "state", ... for messages
    #: trailing columns a block may leave out: present in every row or in none
    optional: tuple[Column, ...] = ()

    @property
    def all_columns(self) -> tuple[Column, ...]:
        return self.columns + self.optional


def _cols(*specs):
    return tuple(Column(*s) for s in specs)


_UNKNOWN_COLUMNS = _cols(
    ("name", "name", STRING), ("unit", "unit", STRING), ("min", "min", DOUBLE),
    ("init", "init", DOUBLE), ("max", "max", DOUBLE), ("sigma", "sigma", DOUBLE),
    ("sca", "scale", DOUBLE), ("fix", "fix", BOOL))

_GAIN = _cols(("gain", "gain", GAIN))

_CONTROL_COLUMNS = _cols(
    ("name", "name", STRING), ("unit", "unit", STRING), ("file", "file", STRING),
    ("smooth", "smooth", BOOL), ("sampletime", "sample_time", DOUBLE))

BLOCKS: dict[str, BlockSpec] = {
    spec.signature: spec for spec in (
        BlockSpec("timing", t.TimeSlice, _cols(
            ("t_end", "t_end", DOUBLE), ("#shoot", "n_intervals", INT)), True, "time slice"),
        BlockSpec("objective", t.Objective, _cols(
            ("name", "name", STRING), ("unit", "unit", STRING), ("min", "min", DOUBLE),
            ("max", "max", DOUBLE), ("sca", "scale", DOUBLE), ("nstop", "nstop", INT)),
            True, "objective"),
        BlockSpec("states", t.State, _UNKNOWN_COLUMNS, True, "state"),
        BlockSpec("params", t.Param, _UNKNOWN_COLUMNS, True, "parameter"),
        BlockSpec("cntrls", t.Control, _CONTROL_COLUMNS, False, "control", _GAIN),
        BlockSpec("controls", t.Control, _CONTROL_COLUMNS, False, "control", _GAIN),
        BlockSpec("outputs", t.Output, _cols(
            ("name", "name", STRING), ("unit", "unit", STRING), ("file", "file", STRING),
            ("smooth", "smooth", BOOL), ("sampletime", "sample_time", DOUBLE),
            ("sigma", "sigma", DOUBLE), ("f", "curvature", DOUBLE), ("use", "use", BOOL)),
            True, "output", _GAIN),
        BlockSpec("geometry", t.Geometry, _cols(
            ("min_d", "delay_min", DOUBLE), ("init_d", "delay_init", DOUBLE),
            ("max_d", "delay_max", DOUBLE), ("fix_d", "delay_fix", BOOL),
            ("min_o", "offset_min", DOUBLE), ("init_o", "offset_init", DOUBLE),
            ("max_o", "offset_max", DOUBLE), ("fix_o", "offset_fix", BOOL)),
            False, "geometry row"),
    )
}

#: Keys of key/value pairs and whether they are required.
KEYS = {"model": True, "residual_grid": False, "t0": False, "integrator": False}

KIND_DESCRIPTION = {
    INT: "an integer",
    DOUBLE: "a number (C syntax, e.g. 1.5, -2e-3, inf)",
    BOOL: "a yes/no switch (a word starting with y or n)",
    STRING: "a word without whitespace",
    GAIN: f"a number or one of {', '.join(t.NAMED_GAINS)}",
}
