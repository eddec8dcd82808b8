"""Forward simulation of a project and synthetic measurements.

``simulate(problem)`` integrates the model from the project's initial
values with its parameters and controls over the whole horizon (one
trajectory, :func:`qfit.fit.simulation.simulate_horizon`) and returns the
.plot :class:`Trajectory` (1000 samples per shooting interval).
``states_along(problem, times, ...)`` gives the states along that trajectory
or, from a restart file, along the fitted multiple-shooting trajectory.

``synthetic_measurements(...)`` samples every output at its own sample time
as the estimation would see it: with the project's delay d and offset o
taken as the truth, the measurement at :math:`\\tau_j = j\\,\\Delta t` is

.. math::  \\xi(\\tau_j) = z(\\tau_j + d) - o + \\varepsilon_j,\\qquad
           \\varepsilon_j \\sim N(0, (\\text{noise}\\cdot R)^2)

where :math:`R` is the peak-to-peak range of the clean signal (``--noise``
is relative to it) and :math:`\\tau_j + d` is clamped to the horizon
:math:`[t_0, t_0 + T]`; a file holds value / gain, so that reading it
back with the project's gain gives :math:`\\xi`.  One-value-per-line files
have the samples :math:`\\tau_j = j\\,\\Delta t` for
:math:`0 \\le \\tau_j \\le t_0 + T` (those before :math:`t_0` hold the
value at :math:`t_0`); a table (``--format csv``) has those from
:math:`t_0` on; an output whose file exists and gives its own times is
sampled at those inside the horizon.  The random generator is numpy's
PCG64 seeded with ``--seed``, so the files are reproducible.
"""

from __future__ import annotations

import numpy as np

from qfit.bind import BoundProject
from qfit.fit.problem import Problem
from qfit.fit.simulation import integrate_intervals, interval_of, simulate_horizon


def simulate(problem: Problem, rtol: float = 1e-8, per_interval: int = 1000):
    """(Trajectory, solution) of the forward simulation; the observations are
    shifted by the project's initial delays and offsets."""
    from qfit.fit.driver import plot_times, trajectory_at

    sol = simulate_horizon(problem, problem.s0_init, problem.p_init, rtol=rtol, atol=rtol)
    t, _ = plot_times(problem.nodes, per_interval)
    trajectory = trajectory_at(problem.bound, sol, t, np.zeros(t.size, dtype=np.int64),
                               problem.delays, problem.offsets)
    return trajectory, sol


def states_along(problem: Problem, times, rtol: float, restart: dict | None = None):
    """(x (nx, N), p (np,)) at ``times`` along the simulated trajectory or,
    with ``restart``, along the fitted one (its nodes and parameters)."""
    from qfit.fit.start import restart_point

    if restart is None:
        p = problem.p_init
        sol = simulate_horizon(problem, problem.s0_init, p, rtol=rtol, atol=rtol)
        k = np.zeros(times.size, dtype=np.int64)
    else:
        s, q = restart_point(problem, restart)
        p = problem.params(q)
        sol = integrate_intervals(problem, s, p, rtol=rtol, atol=rtol)
        k = interval_of(problem.nodes, times)
    return np.asarray(sol.states(times, k), dtype=float), p


def synthetic_measurements(bound: BoundProject, sol, noise: float = 0.0, seed: int = 0):
    """{project output index: values} sampled as the module docstring says."""
    return {i: values for i, (_, values) in
            synthetic_series(bound, sol, noise=noise, seed=seed).items()}


def measurement_times(project, row, series, table: bool = False) -> np.ndarray:
    """Where output ``row`` is sampled: the times of its file if it has its
    own, else ``i * sampletime`` from 0 (a one-value-per-line file) or, for
    a ``table``, from t0, up to the end of the horizon."""
    end = project.end
    if series is not None and series.timed:
        times = series.times() + project.t0     # back on the recording's clock
        eps = 1e-9 * max(project.horizon, 1.0)
        return times[(times >= project.start - eps) & (times <= end + eps)]
    dt = row.sample_time
    if dt == 0:
        raise project.error(row, "sampletime", f"output '{row.name}': sampletime 0 takes the "
                            f"times from {row.data_file}, which does not exist yet; give the "
                            "time between the samples to write")
    first = int(np.ceil(project.start / dt - 1e-9)) if table else 0
    last = int(np.floor(end / dt + 1e-9))
    return np.arange(first, last + 1) * dt


def synthetic_series(bound: BoundProject, sol, noise: float = 0.0, seed: int = 0,
                     table: bool = False):
    """{project output index: (times, values)} sampled as the module
    docstring says, at :func:`measurement_times`."""
    project = bound.project
    rng = np.random.Generator(np.random.PCG64(seed))
    model_outputs = list(bound.model.outputs)
    result = {}
    for i, (row, geo) in enumerate(zip(project.outputs, project.geometry)):
        tau = measurement_times(project, row, bound.outputs[i], table)
        n = tau.size
        t = np.clip(tau - project.t0 + geo.delay_init, 0.0, project.horizon)
        z = sol.outputs(t, np.zeros(n, dtype=np.int64))[model_outputs.index(row.name)]
        values = (z - geo.offset_init) / row.gain
        if noise > 0:
            spread = float(np.ptp(values)) or 1.0
            values = values + rng.normal(0.0, noise * spread, size=n)
        result[i] = (tau, values)
    return result


def format_series(values) -> str:
    """One value per line, shortest round-trip representation."""
    return "".join(f"{float(v)!r}\n" for v in values)
