"""Project -> .qfp text (the inverse of parsing, used for round trips and by
tools that generate projects).  Doubles are written with ``repr`` so they
read back bit for bit."""

from __future__ import annotations

from qfit.project.columns import BLOCKS, BOOL, DOUBLE, GAIN
from qfit.project.types import INTEGRATORS, RESIDUAL_GRIDS, Project


def _field(value, kind: str) -> str:
    if kind == BOOL:
        return "y" if value else "n"
    if kind in (DOUBLE, GAIN):
        return repr(float(value))
    return str(value)


def _block(signature: str, rows) -> list[str]:
    spec = BLOCKS[signature]
    columns = spec.columns
    # the optional columns (gain) are written when a row differs from the default
    if any(getattr(row, c.attr) != getattr(spec.row_type, c.attr) for row in rows
           for c in spec.optional):
        columns = spec.all_columns
    lines = [f"{signature}: {len(rows)}",
             "** " + "  ".join(c.name for c in columns)]
    for row in rows:
        fields = [str(row.number)] + [_field(getattr(row, c.attr), c.kind) for c in columns]
        lines.append("  " + "  ".join(fields))
    return lines + [""]


def format_project(project: Project) -> str:
    lines = [f"model = {project.model}"]
    if project.residual_grid != RESIDUAL_GRIDS[0]:  # the default stays implicit
        lines.append(f"residual_grid = {project.residual_grid}")
    if project.t0:
        lines.append(f"t0 = {project.t0!r}")
    if project.integrator != INTEGRATORS[0]:
        lines.append(f"integrator = {project.integrator}")
    lines.append("")
    lines += _block("timing", project.timing)
    lines += _block("objective", (project.objective,))
    lines += _block("states", project.states)
    lines += _block("params", project.params)
    lines += _block("controls", project.controls)
    lines += _block("outputs", project.outputs)
    geometry = [g for g in project.geometry if not _is_default(g)]
    lines += _block("geometry", geometry)
    return "\n".join(lines)


def _is_default(geo) -> bool:
    return (geo.delay_fix and geo.offset_fix and geo.delay_init == 0 and geo.offset_init == 0
            and geo.delay_min == geo.delay_max == 0 and geo.offset_min == geo.offset_max == 0)
