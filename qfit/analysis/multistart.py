r"""Multistart: many local fits from spread-out starts, and the distinct optima they reach.

**Starts.**  Start 0 is the project's own start (its initial guesses).
Starts 1 … N−1 are a Latin hypercube over the free unknowns y_1 … y_d
(``scipy.stats.qmc.LatinHypercube``, scrambled, drawn from
``numpy.random.default_rng(seed)``): N−1 points u_k ∈ [0, 1)^d such that
each of the N−1 equal slices of every axis holds exactly one point.  Each
coordinate is mapped onto the unknown's sampling range [ℓ_i, h_i]:

    linear:  y_i = ℓ_i + u_i (h_i − ℓ_i)
    log:     y_i = ℓ_i (h_i / ℓ_i)^{u_i}      when ℓ_i > 0 and h_i / ℓ_i > 10

so a positive unknown whose range spans more than a decade gets as many
starts in [0.01, 0.1] as in [1, 10].  The sampling range is the unknown's
bounds [lower, upper]; an infinite bound is replaced by
init ∓ :data:`INFINITE_SPAN` · scale (the ``sca`` column: the size of change
the project calls typical), clipped to the other bound.  A start gives
values for the free unknowns only; the shooting nodes start, as in a fit,
from the data (or a simulation with those values, ``FitOptions.start``).

**Fits.**  Every start is a full local fit (:func:`qfit.fit.driver.fit_problem`).  A fit
that raises (an integration failure from a start where the model is not
defined) or that ends without converging is reported with its start and
takes no part in the optima.

**Optima.**  The converged fits are sorted by (objective f, start index) and
assigned greedily: a fit joins the first optimum, in that order, whose
representative r (its first, lowest member) satisfies

    |f − f_r| ≤ ε_f = max(:data:`OBJECTIVE_RTOL`, 100 · rtol) · max(f_best, 1)
    |y_i − y_{r,i}| ≤ :data:`PARAMETER_TOL` · σ_i        for every i,

else it founds a new optimum.  ε_f is relative to the best objective, with
a floor of 1 since f = ½ χ² (a difference of 10⁻⁶ in χ² means nothing
statistically), and grows with the integrator tolerance rtol, whose error
moves the objective of one optimum from start to start.  σ_i is the best
fit's standard deviation of y_i where it is finite and positive, else the
unknown's scale: fits within one standard deviation of each other in every
unknown are statistically the same point.  Optima are numbered 1, 2, … by
objective; the best optimum's representative is the winning start; its
frequency is the number of fits that reached it.  All of this depends on the
start indices and the fits alone, never on which worker finished first.
A flat valley (non-identifiable unknowns) shows up as several optima with
the same objective at different values.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from qfit.errors import OptionError, QfitError

#: an infinite bound is replaced by init -/+ this many scales of the unknown
INFINITE_SPAN = 3.0
#: a positive range is sampled on a log scale when upper / lower exceeds this
LOG_RATIO = 10.0
#: the objectives of one optimum agree to this fraction of max(best objective, 1)
OBJECTIVE_RTOL = 1e-6
#: the values of one optimum agree to this many standard deviations (or scales)
PARAMETER_TOL = 1.0


@dataclass(frozen=True, eq=False)
class StartDesign:
    """The starts of a multistart: ``values[k]`` the free unknowns of start k
    (row 0: the project's start), in the order of ``labels``; per unknown the
    sampling range and whether it was sampled on a log scale."""

    labels: tuple[str, ...]
    values: np.ndarray          # (N, d)
    lower: np.ndarray           # (d,) sampling range
    upper: np.ndarray
    log_scaled: tuple[bool, ...]
    seed: int

    def start_values(self, index: int) -> dict[str, float]:
        return {label: float(v) for label, v in zip(self.labels, self.values[index])}


def sampling_range(unknown) -> tuple[float, float]:
    """[lower, upper] of an unknown, an infinite side replaced by init -/+ INFINITE_SPAN scales."""
    span = INFINITE_SPAN * abs(unknown.scale) if math.isfinite(unknown.scale) else 0.0
    lower, upper = float(unknown.lower), float(unknown.upper)
    if not math.isfinite(lower):
        lower = min(unknown.init - span, upper)
    if not math.isfinite(upper):
        upper = max(unknown.init + span, lower)
    return lower, upper


def start_design(problem, n_starts: int, seed: int = 0) -> StartDesign:
    """The project's start and n_starts - 1 Latin-hypercube starts (module doc)."""
    from scipy.stats import qmc

    if n_starts < 1:
        raise OptionError(f"-n (number of starts) must be >= 1, got {n_starts}")
    if seed < 0:
        raise OptionError(f"--seed must be >= 0, got {seed}")
    estimated = problem.estimated
    if not estimated:
        raise QfitError(f"{problem.project.path.name}: no free unknown to start from "
                        "elsewhere (every parameter, initial state, delay and offset is fixed)")
    ranges = np.array([sampling_range(u) for u in estimated])
    lower, upper = ranges[:, 0], ranges[:, 1]
    log = (lower > 0) & (upper > LOG_RATIO * lower)
    values = np.array([[u.init for u in estimated]])
    if n_starts > 1:
        generator = np.random.default_rng(seed)
        try:
            sampler = qmc.LatinHypercube(d=len(estimated), rng=generator)
        except TypeError:   # scipy < 1.15 calls it seed
            sampler = qmc.LatinHypercube(d=len(estimated), seed=generator)
        u = sampler.random(n_starts - 1)
        linear = lower + u * (upper - lower)
        with np.errstate(divide="ignore", invalid="ignore"):
            logged = np.exp(np.log(lower) + u * (np.log(upper) - np.log(lower)))
        values = np.vstack([values, np.clip(np.where(log, logged, linear), lower, upper)])
    return StartDesign(labels=tuple(problem.labels), values=values, lower=lower, upper=upper,
                       log_scaled=tuple(bool(b) for b in log), seed=int(seed))


# ----------------------------------------------------------------------------- the tasks

@dataclass(frozen=True, eq=False)
class StartTask:
    """One local fit, as shipped to a worker: the problem, the start and the options."""

    shipment: object            # qfit.parallel.ProblemShipment
    index: int
    values: dict                # label -> start value; empty: the project's start
    options: object             # qfit.api.FitOptions


@dataclass(frozen=True)
class StartOutcome:
    """What one start's fit gave: light enough to send back from a worker."""

    index: int
    status: str                 # the fit's status name, or "failed" when it raised
    converged: bool
    iterations: int
    objective: float            # NaN when failed
    estimate: tuple[float, ...] = ()   # the free unknowns at the end, in label order
    std: tuple[float, ...] = ()
    message: str = ""


def run_start(task: StartTask) -> StartOutcome:
    """The fit of one start (the worker's function)."""
    from qfit.fit.driver import StartPoint, fit_problem

    problem = task.shipment.problem()
    try:
        result = fit_problem(problem, task.options, start=StartPoint(values=task.values))
    except QfitError as exc:
        # a worker's copy of the project lies in a folder of its own: name
        # files relative to the project, so the report is the same everywhere
        folder = str(problem.project.path.parent.resolve())
        return failed_outcome(task.index, str(exc).replace(folder + os.sep, ""))
    return outcome_of(task.index, result, problem.labels)


def failed_outcome(index: int, message: str) -> StartOutcome:
    line = next((s.strip() for s in str(message).splitlines() if s.strip()), "failed")
    return StartOutcome(index=index, status="failed", converged=False, iterations=0,
                        objective=math.nan, message=line)


def outcome_of(index: int, result, labels) -> StartOutcome:
    by_label = {u.label: u for u in result.unknowns}
    chosen = [by_label[label] for label in labels]
    return StartOutcome(index=index, status=result.status, converged=bool(result.converged),
                        iterations=int(result.iterations), objective=float(result.objective),
                        estimate=tuple(float(u.value) for u in chosen),
                        std=tuple(float(u.std) for u in chosen),
                        message="" if result.converged else result.message)


# ----------------------------------------------------------------------------- the optima

@dataclass(frozen=True)
class Optimum:
    number: int                 # 1: the best
    objective: float            # of its representative
    representative: int         # the start index of its lowest member
    starts: tuple[int, ...]     # the members' start indices, ascending
    values: tuple[float, ...]   # the representative's estimate

    @property
    def frequency(self) -> int:
        return len(self.starts)


def parameter_units(best: StartOutcome, scales) -> np.ndarray:
    """σ_i of the module doc: the best fit's std dev where finite and > 0, else the scale."""
    std = np.array(best.std, dtype=float)
    scales = np.abs(np.asarray(scales, dtype=float))
    return np.where(np.isfinite(std) & (std > 0), std, scales)


def cluster_optima(outcomes, scales, rtol: float = 1e-8) -> tuple[Optimum, ...]:
    """The distinct optima of the converged outcomes (module doc), best first."""
    converged = sorted((o for o in outcomes if o.converged), key=lambda o: (o.objective, o.index))
    if not converged:
        return ()
    best = converged[0]
    eps_f = max(OBJECTIVE_RTOL, 100.0 * rtol) * max(abs(best.objective), 1.0)
    units = parameter_units(best, scales)
    groups: list[list[StartOutcome]] = []
    for outcome in converged:
        y = np.array(outcome.estimate)
        for members in groups:
            r = members[0]
            if (abs(outcome.objective - r.objective) <= eps_f
                    and np.all(np.abs(y - np.array(r.estimate)) <= PARAMETER_TOL * units)):
                members.append(outcome)
                break
        else:
            groups.append([outcome])
    return tuple(Optimum(number=k + 1, objective=members[0].objective,
                         representative=members[0].index,
                         starts=tuple(sorted(o.index for o in members)),
                         values=members[0].estimate)
                 for k, members in enumerate(groups))


@dataclass(frozen=True, eq=False)
class Multistart:
    """The outcome of a multistart: the design, every start's outcome (in
    start order) and the optima (best first)."""

    design: StartDesign
    outcomes: tuple[StartOutcome, ...]
    optima: tuple[Optimum, ...]
    rtol: float = 1e-8
    optimum_of: dict = field(default_factory=dict)   # start index -> optimum number

    @classmethod
    def of(cls, design: StartDesign, outcomes, scales, rtol: float) -> Multistart:
        outcomes = tuple(sorted(outcomes, key=lambda o: o.index))
        optima = cluster_optima(outcomes, scales, rtol)
        optimum_of = {i: opt.number for opt in optima for i in opt.starts}
        return cls(design, outcomes, optima, rtol, optimum_of)

    def count(self, what: str) -> int:
        """The number of starts that 'converged', were 'not_converged' or 'failed'."""
        test = {"converged": lambda o: o.converged,
                "failed": lambda o: o.status == "failed",
                "not_converged": lambda o: not o.converged and o.status != "failed"}[what]
        return sum(1 for o in self.outcomes if test(o))

    @property
    def best_start(self) -> int | None:
        """The start whose fit is written as the results: the best optimum's
        representative, or without a converged fit the lowest finite
        objective (ties: the lower start index); None if every start failed."""
        if self.optima:
            return self.optima[0].representative
        finished = [o for o in self.outcomes if math.isfinite(o.objective)]
        if not finished:
            return None
        return min(finished, key=lambda o: (o.objective, o.index)).index

    def section(self) -> dict:
        """The ``multistart`` section of the best fit's result files (.yaml and .m)."""
        return {"n_starts": len(self.outcomes), "seed": self.design.seed,
                "best_start": self.best_start, "converged": self.count("converged"),
                "not_converged": self.count("not_converged"), "failed": self.count("failed"),
                "labels": list(self.design.labels),
                "optima": {f"optimum_{o.number}": {"objective": float(o.objective),
                                                   "frequency": o.frequency,
                                                   "starts": list(o.starts),
                                                   "values": [float(v) for v in o.values]}
                           for o in self.optima}}

    def file_data(self, project: str, model: str) -> dict:
        """The content of ``PROJECT.multistart.yaml`` (qfit.commands.multistart)."""
        d = self.design
        sampled = {label: {"lower": float(lo), "upper": float(hi), "log": log}
                   for label, lo, hi, log in zip(d.labels, d.lower, d.upper, d.log_scaled)}
        starts = []
        for o in self.outcomes:
            entry = {"start": o.index, "optimum": self.optimum_of.get(o.index),
                     "status": o.status, "iterations": o.iterations,
                     "objective": None if math.isnan(o.objective) else o.objective,
                     "values": [float(v) for v in d.values[o.index]],
                     "estimate": [float(v) for v in o.estimate]}
            if o.message:
                entry["message"] = o.message
            starts.append(entry)
        section = self.section()
        optima = [{"optimum": o.number, **section["optima"][f"optimum_{o.number}"]}
                  for o in self.optima]
        return {"project": project, "model": model,
                **{k: v for k, v in section.items() if k != "optima"},
                "sampled": sampled, "optima": optima, "starts": starts}


def tasks(shipment, design: StartDesign, options) -> list[StartTask]:
    """One task per start; start 0 with no values, so it is exactly the project's fit."""
    return [StartTask(shipment, k, design.start_values(k) if k else {}, options)
            for k in range(len(design.values))]


def run_multistart(problem, shipment, options, n_starts: int, seed: int, pool,
                   on_result=None) -> Multistart:
    """The multistart of ``problem``: the fits of every start as tasks of
    ``pool`` (a :class:`qfit.parallel.Executor`; ``shipment`` rebuilds the
    problem on its workers); ``on_result(index, outcome)`` as each finishes,
    in whatever order they finish.  A task that raised (a
    ``qfit.parallel.TaskFailure``) is a failed start."""
    design = start_design(problem, n_starts, seed)

    def as_outcome(index, value):
        if isinstance(value, StartOutcome):
            return value
        return failed_outcome(index, getattr(value, "message", str(value)))

    def received(index, value):
        if on_result is not None:
            on_result(index, as_outcome(index, value))

    results = pool.map(run_start, tasks(shipment, design, options), received)
    outcomes = [as_outcome(k, v) for k, v in enumerate(results)]
    scales = [u.scale for u in problem.estimated]
    return Multistart.of(design, outcomes, scales, options.rtol)
