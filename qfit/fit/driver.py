"""Run a fit end to end: Problem -> Gauss–Newton -> statistics -> checks -> FitResult.

The start nodes (:mod:`qfit.fit.start`) come from a forward simulation with
the initial guesses or from the smoothed data (``FitOptions.start``), or for
a warm start from a previous solution.  At the solution the
unknown records get their estimates and statistics, and the residuals of
every output with data are evaluated once, as the objective defines them;
the norms and the result files read those.  Then the whole horizon is
integrated once from the estimated initial state (:mod:`qfit.fit.checks`):
its objective is reported beside the fit's, the .plot shows that continuous
trajectory, and the warnings are collected.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from qfit import __version__
from qfit.errors import IntegrationError
from qfit.fit.checks import ContinuityCheck, fit_warnings
from qfit.fit.problem import Problem
from qfit.fit.result import FitResult, IterationRecord, Trajectory
from qfit.fit.shooting import Shooting
from qfit.fit.unknowns import Unknown

#: samples per shooting interval in the .plot trajectory (seed A.4.2)
PLOT_SAMPLES_PER_INTERVAL = 1000


@dataclass(frozen=True)
class FitOptions:
    kkt_tol: float = 1e-6
    max_iter: int = 100
    levenberg: float = 0.0
    rtol: float = 1e-8
    plot_samples: int = PLOT_SAMPLES_PER_INTERVAL
    #: the start nodes without a restart: "data" or "simulation" (qfit.fit.start);
    #: data, as the robustness benchmark measured (README, Robustness)
    start: str = "data"
    #: seconds the run may take (None: no limit), counted from ``started``
    #: (time.monotonic(); None: the start of the fit); the fit then ends as
    #: after max_iter, with status TIME_LIMIT (qfit.fit.gauss_newton)
    time_limit: float | None = None
    started: float | None = None
    #: the stepper, overriding the project's ``integrator`` key (None: the
    #: project's; qfit.integrate.solve.METHODS)
    integrator: str | None = None

    def as_dict(self) -> dict:
        limit = {} if self.time_limit is None else {"time_limit": self.time_limit}
        return {"kkt_tol": self.kkt_tol, "max_iter": self.max_iter,
                "levenberg": self.levenberg, "integrator_tol": self.rtol,
                "start": self.start, **limit}

    def deadline(self) -> float | None:
        """The time.monotonic() at which the fit ends (None: no limit)."""
        if self.time_limit is None:
            return None
        return (time.monotonic() if self.started is None else self.started) + self.time_limit


@dataclass(frozen=True, eq=False)
class StartPoint:
    """Where a fit starts, beyond the project's initial guesses.

    ``values``: start values of free unknowns by label (``k``,
    ``x_v(0)``... as :attr:`Problem.labels`), for multistarts; ``pinned``:
    free unknowns held at a value for the whole fit (their bounds closed
    there), for profiles; ``nodes`` (m+1, nx) and ``q``: a warm start from a
    previous solution of the same problem (``values`` and ``pinned`` are
    applied on top)."""

    values: dict = field(default_factory=dict)
    pinned: dict = field(default_factory=dict)
    nodes: np.ndarray | None = None
    q: np.ndarray | None = None

    def y_values(self, problem: Problem) -> dict[int, float]:
        """Index into y -> value, of ``values`` and then ``pinned``."""
        labels = problem.labels
        chosen = {}
        for label, value in {**self.values, **self.pinned}.items():
            if label not in labels:
                from qfit.errors import QfitError

                raise QfitError(f"no free unknown '{label}' in {problem.project.path.name} "
                                f"(free: {', '.join(labels)})")
            chosen[labels.index(label)] = float(value)
        return chosen

    def box(self, problem: Problem, box):
        """``box`` with the bounds of the pinned unknowns closed at their values."""
        if not self.pinned:
            return box
        lower, upper = box.lower.copy(), box.upper.copy()
        for label, value in self.pinned.items():
            index = problem.labels.index(label)
            lower[index] = upper[index] = float(value)
        return replace(box, lower=lower, upper=upper)


def _start_point(problem: Problem, start: StartPoint,
                 q_init: np.ndarray) -> tuple[np.ndarray, dict[int, float]]:
    """q with the start point's values; the state values to put into node 0."""
    q = np.array(q_init if start.q is None else start.q, dtype=float)
    n_s0 = problem.n_s0_free
    states = {}
    free_states = np.flatnonzero(problem.s0_free)
    for index, value in start.y_values(problem).items():
        if index < n_s0:
            states[int(free_states[index])] = value
        else:
            q[index - n_s0] = value
    return q, states


def fit_problem(problem: Problem, options: FitOptions = FitOptions(), restart: dict | None = None,
                on_iteration=None, on_phase=None, start: StartPoint | None = None) -> FitResult:
    """The fit of ``problem``; ``on_iteration(info)`` after every Gauss–Newton
    iteration, ``on_phase(label)`` as each phase of the work begins (for
    progress lines: the start, each iteration, the statistics); ``start``
    moves or pins unknowns, or warm-starts (:class:`StartPoint`)."""
    from qfit.fit.gauss_newton import Box, SolveOptions, solve
    from qfit.fit.start import restart_point
    from qfit.fit.simulation import try_model
    from qfit.fit.stats import statistics_of

    phase = on_phase or (lambda label: None)
    deadline = options.deadline()
    if options.integrator is not None:
        problem = (problem.with_integrator(options.integrator) if _is_joint(problem)
                   else replace(problem, integrator=options.integrator))
    phase("checking the model")
    from qfit.fit.joint import shooting_for

    joint = _is_joint(problem)
    if joint:
        problem.try_model()
    else:
        try_model(problem)
    shooting = shooting_for(problem, rtol=options.rtol)
    start = start or StartPoint()
    if restart is not None:
        s_init, q_init = restart_point(problem, restart)
    else:
        q_init, pinned_states = _start_point(problem, start, problem.q_init)
        if start.nodes is not None:
            s_init = np.array(start.nodes, dtype=float)
        else:
            phase(f"start nodes from the {options.start}")
            s_init = _start_nodes(problem, q_init, shooting, options.start)
            q_init = _start_point(problem, start, _q_at(problem, s_init))[0]
        for state, value in pinned_states.items():
            s_init[0, state] = value
    history = []

    def record(info):
        history.append(IterationRecord(info.iteration, info.objective, info.infeasibility,
                                       info.step_norm, info.step_length, info.n_active))
        if on_iteration is not None:
            on_iteration(info)
        phase(f"iteration {info.iteration + 1}")

    box = start.box(problem, Box(problem.s0_free, problem.y_lower, problem.y_upper,
                                 problem.s_scale, problem.q_scale))
    search = SolveOptions(kkt_tol=options.kkt_tol, max_iter=options.max_iter,
                          levenberg=options.levenberg, rtol=shooting.rtol, atol=shooting.atol,
                          deadline=deadline)
    def run(s_start):
        phase("linearizing at the start")
        return solve(shooting.evaluate, shooting.linearize, s_start, q_init, box, search,
                     on_iteration=record, noise=shooting.objective_noise)

    try:
        result = run(s_init)
    except IntegrationError:
        if restart is not None or options.start != "data":
            raise
        # nodes smoothed from noisy data may leave the region where the model is
        # defined (a concentration below 0); the simulated start does not
        history.clear()
        s_simulated = _start_nodes(problem, q_init, shooting, "simulation")
        q_init = _start_point(problem, start, _q_at(problem, s_simulated))[0]
        for state, value in pinned_states.items():
            s_simulated[0, state] = value
        result = run(s_simulated)
    phase("statistics and the continuous trajectory")
    labels = problem.labels
    stats = statistics_of(result, labels)
    keep = np.flatnonzero(stats.identifiable)
    residuals = shooting.output_residuals(result.s, result.q)
    continuity, solution = _continuity(shooting, result, options.kkt_tol)
    if joint:
        trajectory = None
        experiments = _experiment_results(shooting, solution, result, options.plot_samples)
    else:
        trajectory = _trajectory(problem, solution, result.s, result.q, options.plot_samples)
        experiments = ()
    unknowns = _fitted_unknowns(problem, result.y, stats)
    warnings = fit_warnings(unknowns, stats.variance_factor, stats.goodness_of_fit,
                            stats.null_names(), continuity, _noise_in_variances(result))
    return FitResult(
        project=problem.project.path.name, model=problem.project.model, version=__version__,
        status=result.status.name.lower(), message=result.status.message,
        converged=result.converged, iterations=result.iterations, objective=result.objective,
        objective_continuous=continuity.continuous, warnings=warnings, chi2=stats.chi2,
        n_residuals=stats.n_residuals, n_estimated=stats.n_estimated,
        dof=stats.dof, variance_factor=stats.variance_factor,
        variance_factor_applied=stats.variance_factor_applied,
        goodness_of_fit=stats.goodness_of_fit, confidence_level=stats.confidence_level,
        unknowns=unknowns,
        covariance_names=tuple(labels[i] for i in keep),
        covariance=stats.covariance[np.ix_(keep, keep)],
        correlation=stats.correlation[np.ix_(keep, keep)],
        null_directions=tuple(tuple(n) for n in stats.null_names()),
        outputs=tuple(r.norms() for r in residuals), residuals=residuals,
        trajectory=trajectory, history=tuple(history),
        options={**options.as_dict(), "warm_start": restart is not None},
        nodes=result.s, node_times=problem.nodes, q=result.q, experiments=experiments,
        integrator=_integrator_report(problem, shooting))


def _q_at(problem, nodes) -> np.ndarray:
    """The project's start of q for start nodes ``nodes``: in a joint fit the
    initial states of experiments 2.. (columns of q) at their node 0, as
    node 0 of the first experiment is (a start point's values go on top)."""
    return problem.with_start_states(nodes, problem.q_init) if _is_joint(problem) \
        else problem.q_init


def _is_joint(problem) -> bool:
    from qfit.fit.joint import JointProblem

    return isinstance(problem, JointProblem)


def _start_nodes(problem, q, shooting, start: str) -> np.ndarray:
    from qfit.fit.start import start_nodes

    if _is_joint(problem):
        return problem.start_nodes(q, shooting.rtol, shooting.atol, start)
    return start_nodes(problem, q, shooting.rtol, shooting.atol, start)


def _experiment_results(shooting, solution, result, per_interval: int):
    """Per experiment of a joint fit: its norms, residuals and trajectory
    along ``solution`` (the continuous one, or the multiple-shooting one)."""
    from qfit.fit.result import ExperimentResult

    problem = shooting.problem
    shared = [u.label for u in problem.unknowns if u.experiment is None]
    out = []
    mine = shooting.experiment_shootings(solution)
    own = shooting.experiment_shootings(shooting.solution_at(result.s, result.q))
    files = [row.file for row in problem.project.file.experiments]
    for part, along, at_nodes, file in zip(problem.parts, mine, own, files):
        s, q = result.s[part.nodes], part.q_of(result.q)
        residuals = at_nodes.output_residuals(s, q)
        out.append(ExperimentResult(
            name=part.name, project=file,
            labels=tuple(shared + [u.label for u in problem.unknowns
                                   if u.experiment == part.name]),
            outputs=tuple(r.norms() for r in residuals), residuals=residuals,
            trajectory=_trajectory(part.problem, along.view, s, q, per_interval),
            node_times=part.problem.nodes, nodes=s))
    return tuple(out)


def _integrator_report(problem: Problem, shooting: Shooting) -> dict:
    """The stepper and the accepted steps per method of the last linearization."""
    solution = shooting.last_solution
    steps = {} if solution is None else solution.steps_by_method
    return {"method": problem.integrator, "steps": {k: int(v) for k, v in steps.items()}}


def _continuity(shooting: Shooting, result, tol: float):
    """The continuous-trajectory check at the solution and the solution the
    .plot is drawn from (the continuous one unless it cannot be integrated)."""
    variance = result.variance
    try:
        solution = shooting.continuous_solution(result.s[0], result.q)
    except IntegrationError as exc:
        check = ContinuityCheck(result.objective, float("nan"), 0.0, failure=str(exc))
        return check, shooting.solution_at(result.s, result.q)
    continuous = shooting.continuous_objective(solution, result.s, result.q)
    noise = result.noise_level
    if abs(continuous - result.objective) > tol * variance and noise is None:
        noise = shooting.objective_noise(result.s, result.q, result.linearization)
    return ContinuityCheck.of(result.objective, continuous, tol, variance, noise), solution


def _noise_in_variances(result) -> float | None:
    """η / ŝ² at the solution: the integration error of the objective in units
    of the variance factor (None without an estimate)."""
    if result.noise_level is None or result.variance <= 0.0:
        return None
    return result.noise_level / result.variance


def _fitted_unknowns(problem: Problem, y, stats) -> tuple[Unknown, ...]:
    """The problem's unknown records with the estimates and statistics of the free ones."""
    column = {position: i for i, position in enumerate(problem.y_order)}
    out = []
    for position, u in enumerate(problem.unknowns):
        i = column.get(position)
        if i is None:
            u = u.kept()
        else:
            u = u.estimated(y[i], at_bound=stats.at_bound[i],
                            identifiable=stats.identifiable[i], std=stats.std_dev[i],
                            rel_std_percent=stats.rel_std_dev_percent[i],
                            ci_lower=stats.confidence_lower[i], ci_upper=stats.confidence_upper[i])
        out.append(u)
    return tuple(out)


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


def _trajectory(problem: Problem, sol, s, q, per_interval: int) -> Trajectory:
    """The .plot trajectory of solution ``sol`` (the continuous one, or the
    multiple-shooting solution at (s, q))."""
    t, k = plot_times(problem.nodes, per_interval)
    return trajectory_at(problem.bound, sol, t, k, problem.delay_values(q),
                         problem.offset_values(q))
