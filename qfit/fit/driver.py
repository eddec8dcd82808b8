"""Run a fit end to end: Problem -> Gauss–Newton -> statistics -> FitResult.

Start: nodes from a forward simulation with the initial guesses
(:meth:`Shooting.initial_nodes`), or, for a warm start, the nodes and global
unknowns of a previous solution (the restart file written beside the
results; its layout must match the project's unknowns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qfit import __version__
from qfit.errors import QfitError
from qfit.fit.problem import Problem
from qfit.fit.result import (Estimate, FitResult, IterationRecord, OutputNorms, Trajectory)
from qfit.fit.shooting import Shooting

#: samples per shooting interval in the .plot trajectory (seed A.4.2)
PLOT_SAMPLES_PER_INTERVAL = 1000


@dataclass(frozen=True)
class FitOptions:
    kkt_tol: float = 1e-6
    max_iter: int = 100
    levenberg: float = 0.0
    rtol: float = 1e-8
    plot_samples: int = PLOT_SAMPLES_PER_INTERVAL

    def as_dict(self) -> dict:
        return {"kkt_tol": self.kkt_tol, "max_iter": self.max_iter,
                "levenberg": self.levenberg, "integrator_tol": self.rtol}


def unknown_labels(problem: Problem) -> list[str]:
    return [u.name if u.kind in ("state", "param") else f"{u.kind}({u.name})"
            for u in problem.unknowns]


def fit_problem(problem: Problem, options: FitOptions = FitOptions(), restart: dict | None = None,
                on_iteration=None) -> FitResult:
    from qfit.fit.gauss_newton import solve
    from qfit.fit.stats import statistics_of

    shooting = Shooting(problem, rtol=options.rtol)
    if restart is not None:
        s_init, q_init = _check_restart(problem, restart)
    else:
        q_init = problem.q_init
        s_init = shooting.initial_nodes(q_init)
    history = []

    def record(info):
        history.append(IterationRecord(info.iteration, info.objective, info.infeasibility,
                                       info.step_norm, info.step_length, info.n_active))
        if on_iteration is not None:
            on_iteration(info)

    result = solve(shooting.evaluate, shooting.linearize, s_init, q_init, problem.s0_free,
                   problem.y_lower, problem.y_upper, problem.s_scale, problem.q_scale,
                   kkt_tol=options.kkt_tol, max_iter=options.max_iter,
                   levenberg=options.levenberg, on_iteration=record)
    labels = unknown_labels(problem)
    stats = statistics_of(result, labels)
    estimates = _estimates(problem, result, stats)
    keep = np.flatnonzero(stats.identifiable)
    norms = _output_norms(problem, shooting, result)
    trajectory = _trajectory(problem, shooting, result.s, result.q, options.plot_samples)
    return FitResult(
        project=problem.project.path.name, model=problem.project.model, version=__version__,
        status=result.status.name.lower(), message=result.status.message,
        converged=result.converged, iterations=result.iterations, objective=result.objective,
        chi2=stats.chi2, n_residuals=stats.n_residuals, n_estimated=stats.n_estimated,
        dof=stats.dof, variance_factor=stats.variance_factor,
        variance_factor_applied=stats.variance_factor_applied,
        goodness_of_fit=stats.goodness_of_fit, confidence_level=stats.confidence_level,
        estimates=estimates, covariance_names=tuple(labels[i] for i in keep),
        covariance=stats.covariance[np.ix_(keep, keep)],
        correlation=stats.correlation[np.ix_(keep, keep)],
        null_directions=tuple(tuple(n) for n in stats.null_names()), outputs=norms,
        trajectory=trajectory, history=tuple(history),
        options={**options.as_dict(), "warm_start": restart is not None},
        nodes=result.s, node_times=problem.nodes, q=result.q)


def _estimates(problem: Problem, result, stats) -> tuple[Estimate, ...]:
    """Every parameter, initial state, delay and offset; fixed ones flagged."""
    project = problem.project
    y = result.y
    free = {}
    for i, u in enumerate(problem.unknowns):
        free[(u.kind, u.name)] = i
    out = []

    def make(kind, name, unit, value, init, lo, hi):
        i = free.get((kind, name))
        if i is None:
            return Estimate(kind, name, unit, float(value), float(init), float(lo), float(hi),
                            fixed=True, std=0.0, rel_std_percent=0.0, ci_lower=float(value),
                            ci_upper=float(value))
        return Estimate(kind, name, unit, float(y[i]), float(init), float(lo), float(hi),
                        fixed=False, at_bound=bool(stats.at_bound[i]),
                        identifiable=bool(stats.identifiable[i]), std=float(stats.std_dev[i]),
                        rel_std_percent=float(stats.rel_std_dev_percent[i]),
                        ci_lower=float(stats.confidence_lower[i]),
                        ci_upper=float(stats.confidence_upper[i]))

    p = problem.params(result.q)
    model_params = list(problem.model.params)
    for row in project.params:
        out.append(make("param", row.name, row.unit, p[model_params.index(row.name)], row.init,
                        row.min, row.max))
    model_states = list(problem.model.states)
    for row in project.states:
        out.append(make("state", row.name, row.unit,
                        result.s[0, model_states.index(row.name)], row.init, row.min, row.max))
    delays, offsets = problem.delay_values(result.q), problem.offset_values(result.q)
    for i, (row, geo) in enumerate(zip(project.outputs, project.geometry)):
        out.append(make("delay", row.name, "s", delays[i], geo.delay_init, geo.delay_min,
                        geo.delay_max))
    for i, (row, geo) in enumerate(zip(project.outputs, project.geometry)):
        out.append(make("offset", row.name, row.unit, offsets[i], geo.offset_init,
                        geo.offset_min, geo.offset_max))
    return tuple(out)


def _output_norms(problem: Problem, shooting: Shooting, result) -> tuple[OutputNorms, ...]:
    """Residual norms per output at the solution, for every output with data
    (unused outputs too: users compare them, as the seed's Tab. 5.5 does)."""
    from qfit.fit.problem import curvature_weights, residual_samples

    project, bound = problem.project, problem.bound
    sol = shooting.solution_at(result.s, result.q)
    delays = problem.delay_values(result.q)
    offsets = problem.offset_values(result.q)
    nodes = problem.nodes
    model_outputs = list(problem.model.outputs)
    norms = []
    for i, (row, series) in enumerate(zip(project.outputs, bound.outputs)):
        index = residual_samples(project, i, series)
        values = np.asarray(series.values, dtype=float)
        t = np.clip(index * series.sample_time + delays[i], nodes[0], nodes[-1])
        k = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, len(nodes) - 2)
        z = sol.outputs(t, k)[model_outputs.index(row.name)] if len(t) else np.zeros(0)
        raw = z - values[index] - offsets[i]
        weighted = raw * curvature_weights(values, row.curvature)[index] / row.sigma
        norms.append(OutputNorms(
            name=row.name, unit=row.unit, used=row.use, n=len(index),
            sample_rate=1.0 / row.sample_time,
            weighted_l1=float(np.abs(weighted).sum()), weighted_l2=float(np.sqrt(weighted @ weighted)),
            unweighted_l1=float(np.abs(raw).sum()), unweighted_l2=float(np.sqrt(raw @ raw))))
    return tuple(norms)


def plot_times(nodes: np.ndarray, per_interval: int):
    """``per_interval`` equidistant times per shooting interval plus the final
    time, and the interval each belongs to (the .plot rows, seed A.4.2)."""
    m = len(nodes) - 1
    frac = np.arange(per_interval) / per_interval
    t = np.concatenate([(nodes[:-1, None] + np.diff(nodes)[:, None] * frac[None, :]).ravel(),
                        nodes[-1:]])
    k = np.concatenate([np.repeat(np.arange(m), per_interval), [m - 1]])
    return t, k


def trajectory_at(bound, sol, t, traj, delays, offsets) -> Trajectory:
    """The Tab. A.10 columns at times ``t`` of trajectories ``traj`` of a
    solution: states, the project's model outputs, and the observations
    shifted by the delays and offsets (xi(t - d) + o, linear interpolation
    for display, NaN without data)."""
    project, model = bound.project, bound.model
    states = sol.states(t, traj, sensitivities=False)
    y = sol.outputs(t, traj)
    model_outputs = list(model.outputs)
    order = [model_outputs.index(o.name) for o in project.outputs]
    observed = np.full((len(project.outputs), len(t)), np.nan)
    for i, series in enumerate(bound.outputs):
        if series is None:
            continue
        tau = t - delays[i]
        samples = series.times()
        inside = (tau >= samples[0]) & (tau <= samples[-1])
        observed[i, inside] = np.interp(tau[inside], samples, np.asarray(series.values)) + offsets[i]
    units = {row.name: row.unit for row in project.states}
    return Trajectory(time=t, states=states, outputs=y[order], observed=observed,
                      state_names=tuple(model.states),
                      state_units=tuple(units.get(n, "-") for n in model.states),
                      output_names=tuple(o.name for o in project.outputs),
                      output_units=tuple(o.unit for o in project.outputs))


def _trajectory(problem: Problem, shooting: Shooting, s, q, per_interval: int) -> Trajectory:
    """The .plot trajectory of the multiple-shooting solution (s, q)."""
    sol = shooting.solution_at(s, q)
    t, k = plot_times(problem.nodes, per_interval)
    return trajectory_at(problem.bound, sol, t, k, problem.delay_values(q),
                         problem.offset_values(q))


def _check_restart(problem: Problem, restart: dict):
    """Nodes and q of a restart file that belongs to this project's layout.

    Fixed initial states come from the project, not the file: a changed fixed
    value must take effect on a warm start."""
    where = restart.get("path", "the restart file")
    once = restart.get("advice") or "run without -c/-w once"
    anew = restart.get("advice") or "run without -c/-w"
    project = problem.project
    for key, expected in (("project", project.path.name), ("model", project.model)):
        if key in restart and restart[key] != expected:
            raise QfitError(f"{where} belongs to {key} {restart[key]!r}, not {expected!r}; "
                            f"{once}")
    try:
        nodes = np.asarray(restart.get("nodes"), dtype=float)
        q = np.asarray(restart.get("q"), dtype=float)
    except (TypeError, ValueError):
        raise QfitError(f"{where} is damaged (nodes or unknowns are not numbers); "
                        f"{anew}") from None
    labels = unknown_labels(problem)
    expected_shape = (len(problem.nodes), problem.model.n_states)
    if (list(restart.get("unknowns", [])) != labels or nodes.shape != expected_shape
            or q.shape != (problem.nq,)
            or list(restart.get("node_times", [])) != [float(x) for x in problem.nodes]):
        raise QfitError(f"the restart file {where} does not match this "
                        f"project's unknowns or shooting grid; {once}")
    if not (np.all(np.isfinite(nodes)) and np.all(np.isfinite(q))):
        raise QfitError(f"{where} is damaged (values that are not finite); {anew}")
    nodes = nodes.copy()
    fixed = ~problem.s0_free
    nodes[0, fixed] = problem.s0_init[fixed]
    return nodes, q
