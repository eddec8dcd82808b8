"""Property-based round trip: Project -> .qfp text -> Project is the identity."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from qfit.project import parse_project
from qfit.project import types as t
from qfit.project.write import format_project

NAME = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,10}", fullmatch=True)
WORD = st.from_regex(r"[A-Za-z0-9_/^%.\-]{1,8}", fullmatch=True)
FINITE = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False)
POSITIVE = st.floats(min_value=1e-9, max_value=1e9, allow_nan=False, allow_infinity=False)


@st.composite
def bounded(draw):
    a, b, c = sorted(draw(st.lists(FINITE, min_size=3, max_size=3)))
    return a, b, c


@st.composite
def unknowns(draw, cls, names):
    rows = []
    for i, name in enumerate(names):
        lo, init, hi = draw(bounded())
        sigma = draw(st.one_of(POSITIVE, st.just(math.inf)))
        rows.append(cls(number=i, name=name, unit=draw(WORD), min=lo, init=init, max=hi,
                        sigma=sigma, scale=draw(POSITIVE), fix=draw(st.booleans())))
    return tuple(rows)


@st.composite
def projects(draw):
    names = draw(st.lists(NAME, min_size=1, max_size=12, unique=True))
    n_states = draw(st.integers(1, len(names)))
    states = draw(unknowns(t.State, names[:n_states]))
    params = draw(unknowns(t.Param, draw(st.lists(NAME, min_size=0, max_size=5, unique=True))))
    ends = sorted(set(draw(st.lists(POSITIVE, min_size=1, max_size=4))))
    timing = tuple(t.TimeSlice(number=i, t_end=e, n_intervals=draw(st.integers(1, 50)))
                   for i, e in enumerate(ends))
    objective = t.Objective(number=0, name=draw(WORD), unit=draw(WORD), min=draw(FINITE),
                            max=draw(FINITE), scale=draw(POSITIVE), nstop=draw(st.integers(0, 999)))
    controls = tuple(t.Control(number=i, name=n, unit=draw(WORD), file=draw(WORD) + ".txt",
                               smooth=draw(st.booleans()), sample_time=draw(POSITIVE))
                     for i, n in enumerate(draw(st.lists(NAME, max_size=3, unique=True))))
    outputs = tuple(t.Output(number=i, name=n, unit=draw(WORD), file=draw(WORD),
                             smooth=draw(st.booleans()), sample_time=draw(POSITIVE),
                             sigma=draw(POSITIVE), curvature=draw(st.floats(0, 100)),
                             use=draw(st.booleans()))
                    for i, n in enumerate(draw(st.lists(NAME, min_size=1, max_size=4,
                                                        unique=True))))
    geometry = []
    for i in range(len(outputs)):
        if draw(st.booleans()):
            d, o = draw(bounded()), draw(bounded())
            geometry.append(t.Geometry(number=i, delay_min=d[0], delay_init=d[1],
                                       delay_max=d[2], delay_fix=draw(st.booleans()),
                                       offset_min=o[0], offset_init=o[1], offset_max=o[2],
                                       offset_fix=draw(st.booleans())))
        else:
            geometry.append(t.Geometry(number=i))
    return t.Project(path=t.Path("gen.qfp"), model=draw(NAME), timing=timing,
                     objective=objective, states=states, params=params, controls=controls,
                     outputs=outputs, geometry=tuple(geometry))


@settings(max_examples=150, deadline=None)
@given(projects())
def test_write_then_parse_is_identity(project):
    text = format_project(project)
    again = parse_project(text, project.path, check_files=False)
    assert again == project
    # and writing again gives the same text (deterministic writer)
    assert format_project(again) == text
