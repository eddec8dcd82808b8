"""Forward simulation of a project and synthetic measurements.

``simulate(bound)`` integrates the model from the project's initial values
with its parameters and controls over the whole horizon (one trajectory) and
returns the .plot :class:`Trajectory` (1000 samples per shooting interval).

``synthetic_measurements(...)`` samples every output at its own sample time
as the estimation would see it: with the project's delay d and offset o
taken as the truth, the measurement at :math:`\\tau_j = j\\,\\Delta t` is

.. math::  \\xi(\\tau_j) = z(\\tau_j + d) - o + \\varepsilon_j,\\qquad
           \\varepsilon_j \\sim N(0, (\\text{noise}\\cdot R)^2)

where :math:`R` is the peak-to-peak range of the clean signal (``--noise``
is relative to it) and :math:`\\tau_j + d` is clamped to the horizon.
Samples cover :math:`0 \\le \\tau_j \\le T`.  The random generator is
numpy's PCG64 seeded with ``--seed``, so the files are reproducible.
"""

from __future__ import annotations

import numpy as np

from qfit.bind import BoundProject
from qfit.fit.result import Trajectory


def _solve(bound: BoundProject, rtol: float):
    from qfit.fit.problem import build_problem
    from qfit.integrate import integrate

    problem = build_problem(bound, require_outputs=False)
    sol = integrate(problem.model, np.array([0.0]), np.array([problem.nodes[-1]]),
                    problem.s0_init[:, None], problem.p_init[:, None], control=problem.control,
                    rtol=rtol, atol=rtol)
    return problem, sol


def simulate(bound: BoundProject, rtol: float = 1e-8, per_interval: int = 1000):
    """(Trajectory, solution) of the forward simulation."""
    problem, sol = _solve(bound, rtol)
    project = bound.project
    nodes = problem.nodes
    frac = np.arange(per_interval) / per_interval
    t = np.concatenate([(nodes[:-1, None] + np.diff(nodes)[:, None] * frac[None, :]).ravel(),
                        nodes[-1:]])
    traj = np.zeros(t.size, dtype=np.int64)
    states = sol.states(t, traj)
    y = sol.outputs(t, traj)
    model_outputs = list(bound.model.outputs)
    order = [model_outputs.index(o.name) for o in project.outputs]
    observed = np.full((len(project.outputs), t.size), np.nan)
    for i, (series, geo) in enumerate(zip(bound.outputs, project.geometry)):
        if series is None:
            continue
        tau = t - geo.delay_init
        samples = series.times()
        inside = (tau >= samples[0]) & (tau <= samples[-1])
        observed[i, inside] = (np.interp(tau[inside], samples, np.asarray(series.values))
                               + geo.offset_init)
    units = {row.name: row.unit for row in project.states}
    trajectory = Trajectory(time=t, states=states, outputs=y[order], observed=observed,
                            state_names=tuple(bound.model.states),
                            state_units=tuple(units.get(n, "-") for n in bound.model.states),
                            output_names=tuple(o.name for o in project.outputs),
                            output_units=tuple(o.unit for o in project.outputs))
    return trajectory, sol


def synthetic_measurements(bound: BoundProject, sol, noise: float = 0.0, seed: int = 0):
    """{project output index: values} sampled as the module docstring says."""
    project = bound.project
    horizon = project.horizon
    rng = np.random.Generator(np.random.PCG64(seed))
    model_outputs = list(bound.model.outputs)
    result = {}
    for i, (row, geo) in enumerate(zip(project.outputs, project.geometry)):
        n = int(np.floor(horizon / row.sample_time + 1e-9)) + 1
        tau = np.arange(n) * row.sample_time
        t = np.clip(tau + geo.delay_init, 0.0, horizon)
        z = sol.outputs(t, np.zeros(n, dtype=np.int64))[model_outputs.index(row.name)]
        values = z - geo.offset_init
        if noise > 0:
            spread = float(np.ptp(values)) or 1.0
            values = values + rng.normal(0.0, noise * spread, size=n)
        result[i] = values
    return result


def format_series(values) -> str:
    """One value per line, shortest round-trip representation."""
    return "".join(f"{float(v)!r}\n" for v in values)
