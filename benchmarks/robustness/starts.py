"""Random starts and the start projects both tools are run from.

Start ``i`` of a family is drawn from its own generator,
``numpy.random.default_rng([12, crc32(family), i])``, so it does not depend
on how many starts are asked for.  One draw per free unknown, in qfit's order
of unknowns:

* truth > 0: log-uniform in [truth/3, 3 truth], then clipped to the
  unknown's [min, max];
* otherwise (zero or negative truths: initial velocities, delays, offsets):
  uniform in the family's documented range (families.py), clipped likewise.

A start project is the family's .qfp text with only the ``init`` tokens of
the free unknowns replaced (found by qfit's parser's source spans), and with
the model file and the data files named by absolute paths, so it can live in
data/starts/ and still read the same files.  The text with the original
relative paths is what the result cache hashes.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np

SEED = 12


def free_unknowns(project) -> list[tuple[str, object, str]]:
    """(label, row, init column) of every free unknown, in qfit's order:
    parameters, initial states, delays, offsets (qfit.fit.unknowns.KINDS)."""
    out = [(p.name, p, "init") for p in project.params if not p.fix]
    out += [(s.name, s, "init") for s in project.states if not s.fix]
    for row, geo in zip(project.outputs, project.geometry):
        if not geo.delay_fix:
            out.append((f"delay({row.name})", geo, "init_d"))
    for row, geo in zip(project.outputs, project.geometry):
        if not geo.offset_fix:
            out.append((f"offset({row.name})", geo, "init_o"))
    return out


def bounds_of(row, column: str) -> tuple[float, float]:
    if column == "init_d":
        return row.delay_min, row.delay_max
    if column == "init_o":
        return row.offset_min, row.offset_max
    return row.min, row.max


def truth_values(truth_project) -> dict[str, float]:
    """Every state, parameter, delay and offset value of the truth project."""
    values = {s.name: s.init for s in truth_project.states}
    values.update({p.name: p.init for p in truth_project.params})
    for row, geo in zip(truth_project.outputs, truth_project.geometry):
        values[f"delay({row.name})"] = geo.delay_init
        values[f"offset({row.name})"] = geo.offset_init
    return values


def draw_start(family, project, truth: dict[str, float], index: int) -> dict[str, float]:
    rng = np.random.default_rng([SEED, zlib.crc32(family.name.encode()), index])
    values = {}
    for label, row, column in free_unknowns(project):
        lo, hi = bounds_of(row, column)
        t = truth[label]
        if label in family.uniform:
            a, b = family.uniform[label]
            v = rng.uniform(a, b)
        elif t > 0:
            v = t * math.exp(rng.uniform(-math.log(3.0), math.log(3.0)))
        else:
            raise SystemExit(f"{family.name}: {label} has truth {t:g}; give it a uniform "
                             "start range in families.py")
        values[label] = float(min(max(v, lo), hi))
    return values


def truth_start(project, truth: dict[str, float]) -> dict[str, float]:
    values = {}
    for label, row, column in free_unknowns(project):
        lo, hi = bounds_of(row, column)
        values[label] = float(min(max(truth[label], lo), hi))
    return values


def _replace(text: str, edits) -> str:
    """Apply (span, new token) edits; spans are 1-based (line, col, width)."""
    lines = text.split("\n")
    for span, token in sorted(edits, key=lambda e: (e[0].line, e[0].col), reverse=True):
        line = lines[span.line - 1]
        lines[span.line - 1] = line[:span.col - 1] + token + line[span.col - 1 + span.width:]
    return "\n".join(lines)


def start_texts(project, values: dict[str, float]) -> tuple[str, str]:
    """(text to hash, text to run): the project with the start values, the
    second with absolute model and data paths."""
    edits = []
    for label, row, column in free_unknowns(project):
        edits.append((row.span(column), repr(values[label])))
    hashed = _replace(project.source, edits)
    paths = []
    model = project.model
    if ".py" in model and project.model_span is not None:
        file, _, cls = model.partition(":")
        absolute = str(project.resolve(file).resolve()) + (f":{cls}" if cls else "")
        paths.append((project.model_span, absolute))
    for row in (*project.controls, *project.outputs):
        paths.append((row.span("file"), str(project.resolve(row.file).resolve())))
    return hashed, _replace(project.source, edits + paths)


def write_start(project, values: dict[str, float], path: Path) -> str:
    """Write the start project; return the text the cache hashes."""
    hashed, text = start_texts(project, values)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return hashed
