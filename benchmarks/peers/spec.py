"""The problem description the peer scripts get: a JSON file written by run.py
from the *same* .qfp project qfit fits (qfit's own parser and problem layout,
so the unknowns, bounds, scales, starting point, horizon rule, sample
selection and weights are identical).  The peers read the measurement text
files themselves (inside their timed process); only which samples carry a
residual and their weight w/sigma come precomputed.

Layout::

    {"problem", "model", "tol", "nodes": [...],
     "states": [{name, init, lower, upper, scale, free}]   # model order
     "params": [{name, init, lower, upper, scale, free}]   # model order
     "controls": [{name, file, sample_time}]               # model order
     "outputs": [{name, model_output, file, sample_time,   # fitted outputs only
                  index: [...], factor: [...],             # used samples, w/sigma
                  delay: {init, lower, upper, scale, free},
                  offset: {init, lower, upper, scale, free}}],
     "unknowns": [label, ...]}                             # qfit's order and labels

Labels are qfit's: the state or parameter name, ``delay(OUT)``, ``offset(OUT)``.

A joint project (several experiments, qfit.project.joint) gets
:func:`build_joint_spec`: ``{"problem", "model", "tol", "shared": [name, ...],
"experiments": [{"name", **one spec as above}], "unknowns": [...]}``, each
experiment's spec made from its project as the joint fit sees it (the joint
file's shared rows in place of its own), the labels qfit's joint ones
(``k``, ``b[one]``, ``delay(z_x)[one]``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def build_spec(project_path: Path, model_key: str, tol: float) -> dict:
    from qfit.bind import bind
    from qfit.fit.problem import build_problem
    from qfit.project import load_project

    project_path = Path(project_path).resolve()
    return problem_spec(build_problem(bind(load_project(project_path))), model_key, tol)


def build_joint_spec(joint_path: Path, model_key: str, tol: float) -> dict:
    """The spec of a joint project: {problem, model, tol, shared (the shared
    parameters' names), experiments: [{name, **the spec of its project as
    the joint fit sees it (shared rows in place)}], unknowns (qfit's joint
    labels: ``k``, ``b[one]``, ``delay(z)[one]``)}."""
    from qfit.api import load_problem

    joint_path = Path(joint_path).resolve()
    problem = load_problem(joint_path)
    experiments = [dict(name=part.name, **problem_spec(part.problem, model_key, tol))
                   for part in problem.parts]
    return dict(problem=joint_path.stem, model=model_key, tol=tol,
                shared=list(problem.project.shared), experiments=experiments,
                unknowns=problem.labels)


def problem_spec(problem, model_key: str, tol: float) -> dict:
    """The spec (module doc) of one project's qfit.fit.problem.Problem."""
    project, model, bound = problem.project, problem.model, problem.bound
    project_path = Path(project.path).resolve()
    folder = project_path.parent

    def rows(kind, order, free_mask):
        out = []
        for j, i in enumerate(order):
            row = getattr(project, kind)[i]
            out.append(dict(name=row.name, init=row.init, lower=row.min, upper=row.max,
                            scale=row.scale, free=bool(free_mask[j])))
        return out

    states = rows("states", bound.state_order, problem.s0_free)
    pfree = np.zeros(model.n_params, bool)
    pfree[problem.free_params] = True
    params = rows("params", bound.param_order, pfree)
    controls = []
    for i in bound.control_order:
        row = project.controls[i]
        controls.append(dict(name=row.name, file=str((folder / row.file).resolve()),
                             sample_time=row.sample_time))
    scale_of = {(u.kind, u.name): u.scale for u in problem.unknowns}
    outputs = []
    for rs in problem.fitted_sets:
        row, geo = project.outputs[rs.output], project.geometry[rs.output]
        index = np.rint(rs.tau / row.sample_time).astype(np.int64)
        outputs.append(dict(
            name=row.name, model_output=int(rs.model_output),
            file=str((folder / row.file).resolve()), sample_time=row.sample_time,
            index=index.tolist(), factor=np.asarray(rs.factor, float).tolist(),
            delay=dict(init=geo.delay_init, lower=geo.delay_min, upper=geo.delay_max,
                       scale=scale_of.get(("delay", row.name), 1.0), free=not geo.delay_fix),
            offset=dict(init=geo.offset_init, lower=geo.offset_min, upper=geo.offset_max,
                        scale=scale_of.get(("offset", row.name), 1.0),
                        free=not geo.offset_fix)))
    priors = [u.name for u in problem.estimated if math.isfinite(u.sigma)]
    if priors:
        raise SystemExit(f"{project_path.name}: priors ({', '.join(priors)}) are not "
                         "implemented in the peer scripts")
    return dict(problem=project_path.stem, model=model_key, tol=tol,
                nodes=problem.nodes.tolist(), states=states, params=params,
                controls=controls, outputs=outputs, unknowns=problem.labels)


def write_spec(spec: dict, path: Path) -> Path:
    path.write_text(json.dumps(spec))
    return path
