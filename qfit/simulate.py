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


def _solve(bound: BoundProject, rtol: float):
    from qfit.fit.problem import build_problem
    from qfit.fit.simulation import simulate_horizon

    problem = build_problem(bound, require_outputs=False)
    return problem, simulate_horizon(problem, problem.s0_init, problem.p_init, rtol=rtol,
                                     atol=rtol)


def simulate(bound: BoundProject, rtol: float = 1e-8, per_interval: int = 1000):
    """(Trajectory, solution) of the forward simulation; the observations are
    shifted by the project's initial delays and offsets."""
    from qfit.fit.driver import plot_times, trajectory_at

    problem, sol = _solve(bound, rtol)
    t, _ = plot_times(problem.nodes, per_interval)
    geometry = bound.project.geometry
    trajectory = trajectory_at(bound, sol, t, np.zeros(t.size, dtype=np.int64),
                               [g.delay_init for g in geometry], [g.offset_init for g in geometry])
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
