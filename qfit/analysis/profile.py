r"""Profile likelihoods of single unknowns (Raue et al. 2009; Data2Dynamics, pyPESTO).

Profile
    For a free unknown :math:`\theta_i` (a parameter, an initial state, a
    delay or an offset) the profile is

    .. math:: \mathrm{PL}_i(c) = \min_{y:\ y_i = c} \Phi(y),

    :math:`\Phi = \tfrac12\|r\|^2` the fit's objective (priors included): at
    every point :math:`c` a constrained Gauss–Newton fit of the same
    multiple-shooting problem with :math:`\theta_i` pinned at :math:`c` (its
    bounds closed there), warm-started from the neighbouring point.  One
    :class:`~qfit.fit.problem.Problem` and one
    :class:`~qfit.fit.shooting.Shooting` (the integrator's state) serve all
    points of a side.

Scale
    Reported as :math:`P_i(c) = 2\,(\mathrm{PL}_i(c) - \hat\Phi)/s^2` with
    :math:`s^2 = 2\hat\Phi/(n_r - n_\text{est})`, the objective's own
    variance factor, when the fit scales its covariance by the variance
    factor (:mod:`qfit.fit.stats`), else :math:`s^2 = 1`.  Without
    curvature weights :math:`s^2 = \hat\beta^2`.  In the
    linearised model :math:`\Phi(y) \approx \hat\Phi + \tfrac12 (y-\hat y)^\top
    C^{-1}(y-\hat y)` the minimum over the other unknowns is
    :math:`\tfrac12 (c-\hat\theta_i)^2 / C_{ii}`, so with the reported std dev
    :math:`\sigma_i^2 = s^2 C_{ii}`

    .. math:: P_i(c) \approx \big((c - \hat\theta_i)/\sigma_i\big)^2,

    the *linearised parabola*, exact for a model whose outputs are linear in
    its unknowns.

Threshold
    The fit's interval is :math:`\hat\theta_i \pm t\,\sigma_i`, :math:`t`
    Student's quantile at ``level`` with the fit's degrees of freedom when
    :math:`\hat\beta^2` is applied, else the normal one (then :math:`t^2`
    is the :math:`\chi^2_1` quantile at ``level``, and it tends to it for
    many degrees of freedom in either case).  The profile interval is
    :math:`\{c : P_i(c) \le t^2\}`, i.e. the objective may rise by
    :math:`\Delta = \tfrac12 s^2 t^2`: the same threshold, so for a linear
    model both intervals coincide and a difference measures the model's
    nonlinearity.  (With curvature weights the fit's std devs use the
    sandwich covariance and :math:`\hat\beta^2` of :math:`r/w`; the profile
    is the likelihood-ratio interval of the weighted objective the fit
    minimises, scaled by that objective's own variance factor, so the two
    differ even for a linear model.)

Steps
    Each side :math:`d = \pm 1` walks :math:`c_{k+1} = c_k + d\,h_{k+1}` from
    :math:`c_0 = \hat\theta_i`, aiming at the increase :math:`\delta =
    1.2\,t^2 / \min(4, N)` of :math:`P` per step (:math:`N` the points per
    side), so the threshold is crossed within the points when the parabola
    holds.  The first step is the parabola's, :math:`h_1 = \sigma_i
    \sqrt\delta` (:math:`0.1\max(|\hat\theta_i|, \text{scale})` when
    :math:`\sigma_i` is not finite).  Later steps solve :math:`m(c_k + d\,h)
    = P_k + \delta` for the quadratic :math:`m` through the last three points
    (through :math:`c_0` with zero slope and :math:`c_1` after one step);
    where :math:`m` does not rise, :math:`h = g\,h_k`.  Always :math:`h_k/g
    \le h \le g\,h_k` (growth :math:`g = 2`), and a step that would pass the
    bound lands on it.  The start of each fit is the previous point's nodes
    and global unknowns, extrapolated along the path (secant predictor).

Stop and interval
    A side stops at the first point above :math:`t^2` (the crossing is the
    root of the quadratic through that point and the two before it, exact on
    a parabola; linear interpolation where that root leaves the bracket), at
    the bound, after :math:`N` points, after ``--time-limit`` seconds, or
    when a fit fails; a crossing point
    above :math:`3t^2` first gets a point between it and the point before, at
    the predicted crossing (while points remain).  A side that does not cross has an open end (:math:`\mp\infty`) and makes the unknown
    *practically non-identifiable*; when in addition :math:`\max P - \min P
    < 0.01\,t^2` over every point explored (the optimum included if the fit
    converged), the profile is flat: *structurally
    non-identifiable* (the data determine only a combination).  A point
    below the optimum by more than :math:`10^{-3} t^2` means the fit had not
    found the optimum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

#: steps in which the parabola crosses the threshold (fewer with fewer points)
STEPS_TO_THRESHOLD = 4
#: the planned steps overshoot the threshold by this factor, so the last one crosses it
OVERSHOOT = 1.2
#: a step at most this many times the previous one, and at least its inverse
GROWTH = 2.0
#: a crossing point this many times above the threshold gets a point between it
#: and the point before (at the predicted crossing, kept this share of the gap
#: away from both ends)
REFINE = 3.0
REFINE_BRACKET = 0.25
#: a profile whose |P| stays below this fraction of t² is flat
FLAT = 0.01
#: a point this fraction of t² below the optimum means the fit had not found it
BETTER = 1e-3
#: step of an unknown without a finite std dev, as a fraction of max(|value|, scale)
FALLBACK_STEP = 0.1


@dataclass(frozen=True)
class ProfilePoint:
    value: float
    objective: float
    converged: bool


@dataclass(frozen=True, eq=False)
class Optimum:
    """What the profiles start from: a fit's solution and its statistics."""

    labels: tuple[str, ...]      # the free unknowns, in y order
    values: dict                 # label -> estimate
    std: dict                    # label -> reported std dev (NaN, inf allowed)
    units: dict                  # label -> unit
    scale: dict                  # label -> the solver's scale
    objective: float
    converged: bool
    variance_scale: float        # s² of the module doc
    quantile: float              # t of the module doc
    level: float
    nodes: np.ndarray
    q: np.ndarray

    @property
    def threshold(self) -> float:
        """t², the threshold of P."""
        return self.quantile ** 2

    @property
    def delta_objective(self) -> float:
        """½ s² t², the threshold of the objective's increase."""
        return 0.5 * self.variance_scale * self.threshold

    def profile_value(self, objective: float) -> float:
        """P of a point's objective."""
        return 2.0 * (objective - self.objective) / self.variance_scale

    def linear_interval(self, label: str) -> tuple[float, float]:
        value, std = self.values[label], self.std[label]
        if not math.isfinite(std):
            return (value, value) if math.isnan(std) else (-math.inf, math.inf)
        return value - self.quantile * std, value + self.quantile * std


def optimum_of(result, problem, level: float | None = None) -> Optimum:
    """The :class:`Optimum` of a :class:`~qfit.fit.result.FitResult` that
    carries its nodes and q, for intervals at ``level`` (default the fit's)."""
    level = result.confidence_level if level is None else level
    records = {u.label: u for u in result.unknowns}
    labels = tuple(problem.labels)
    scaled = bool(result.variance_factor_applied and result.variance_factor is not None)
    return Optimum(
        labels=labels, values={k: float(records[k].value) for k in labels},
        std={k: float(records[k].std) for k in labels},
        units={k: records[k].unit for k in labels},
        scale={k: float(records[k].scale) for k in labels},
        objective=float(result.objective), converged=bool(result.converged),
        variance_scale=_objective_scale(result) if scaled else 1.0,
        quantile=_quantile(result, level, scaled), level=float(level),
        nodes=np.array(result.nodes, dtype=float), q=np.array(result.q, dtype=float))


def _objective_scale(result) -> float:
    """s² of the Scale section: the objective's own variance factor 2Φ̂/(n_r -
    n_est), which is β̂² unless curvature weights make β̂² that of r/w."""
    if result.dof and result.dof > 0:
        return 2.0 * float(result.objective) / float(result.dof)
    return float(result.variance_factor)


def _quantile(result, level: float, scaled: bool) -> float:
    """t at ``level``: read off the fit's own intervals at its level (so the
    threshold is exactly the one its intervals use), else from scipy."""
    from scipy import special

    if level == result.confidence_level:
        for u in result.unknowns:
            if not u.fixed and u.std is not None and math.isfinite(u.std) and u.std > 0:
                return float((u.ci_upper - u.ci_lower) / (2.0 * u.std))
    tail = 1.0 - (1.0 - level) / 2.0
    if scaled and result.dof > 0:
        return float(special.stdtrit(result.dof, tail))
    return float(special.ndtri(tail))


# ----------------------------------------------------------------------------- one side


@dataclass(frozen=True, eq=False)
class SideTask:
    """One side of one unknown's profile: the payload of :func:`run_side`.
    ``source.problem()`` gives the Problem (a ProblemShipment on a worker)."""

    source: object
    label: str
    direction: int               # +1 up, -1 down
    optimum: Optimum
    points: int
    kkt_tol: float
    rtol: float
    max_iter: int
    #: seconds a side may take (None: no limit); then it ends with "time"
    time_limit: float | None = None


@dataclass(frozen=True)
class Side:
    points: tuple[ProfilePoint, ...]   # away from the optimum, the optimum excluded
    end: str                           # "threshold", "bound", "points", "time" or "failed"
    message: str = ""


class LoadedProblem:
    """A Problem already in this process, as a task's ``source`` (no pickling)."""

    def __init__(self, problem):
        self._problem = problem

    def problem(self):
        return self._problem


def run_side(task: SideTask) -> Side:
    """The points of one side of a profile (module doc: Steps, Stop)."""
    from qfit.errors import QfitError

    walk = _Walk(task.source.problem(), task)
    threshold = task.optimum.threshold
    while len(walk.points) < task.points:
        if walk.out_of_time():
            return walk.side("time")
        above = walk.first_above()
        try:
            if above is None and walk.at_bound():
                return walk.side("bound")
            if above is None:
                walk.advance()
            elif walk.profile[above] <= REFINE * threshold:
                return walk.side("threshold")
            else:
                walk.refine(above)
        except QfitError as exc:
            return walk.side("failed", str(exc).splitlines()[0])
    if walk.first_above() is not None:
        return walk.side("threshold")
    return walk.side("bound" if walk.at_bound() else "points")


class _Walk:
    """The state of one side: the points so far (by distance from the
    optimum, which is entry 0 of values, profile and solutions)."""

    def __init__(self, problem, task: SideTask):
        from qfit.fit.gauss_newton import Box, SolveOptions
        from qfit.fit.joint import shooting_for

        self.problem, self.task, self.optimum = problem, task, task.optimum
        self.shooting = shooting_for(problem, rtol=task.rtol)
        self.box = Box(problem.s0_free, problem.y_lower, problem.y_upper,
                       problem.s_scale, problem.q_scale)
        self.deadline = (None if task.time_limit is None
                         else time.monotonic() + task.time_limit)
        self.solve_options = SolveOptions(kkt_tol=task.kkt_tol, max_iter=task.max_iter,
                                          rtol=self.shooting.rtol, atol=self.shooting.atol,
                                          deadline=self.deadline)
        index = problem.labels.index(task.label)
        self.bound = float(problem.y_upper[index] if task.direction > 0
                           else problem.y_lower[index])
        opt = self.optimum
        self.values = [opt.values[task.label]]
        self.profile = [0.0]
        self.solutions = [(opt.nodes, opt.q)]
        self.points: list[ProfilePoint] = []
        self.delta = OVERSHOOT * opt.threshold / min(STEPS_TO_THRESHOLD, task.points)

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.monotonic() >= self.deadline

    def at_bound(self) -> bool:
        return self.values[-1] * self.task.direction >= self.bound * self.task.direction

    def first_above(self) -> int | None:
        """The index of the nearest point above the threshold."""
        above = [k for k, v in enumerate(self.profile) if v > self.optimum.threshold]
        return above[0] if above else None

    def side(self, end: str, message: str = "") -> Side:
        return Side(tuple(self.points), end, message)

    def advance(self) -> None:
        """A point one step beyond the farthest (or on the bound)."""
        d = self.task.direction
        value = self.values[-1] + d * self._next_step()
        if value * d >= self.bound * d:
            value = self.bound
        self._fit_at(value, self._predicted_start(value), len(self.values))

    def refine(self, above: int) -> None:
        """A point at the crossing predicted between the points ``above - 1``
        and ``above``, whose profile overshoots the threshold far."""
        near, far = self.values[above - 1], self.values[above]
        guess = crossing(self.values[:above + 1], self.profile[:above + 1],
                         self.optimum.threshold)
        share = min(max((guess - near) / (far - near), REFINE_BRACKET), 1.0 - REFINE_BRACKET)
        self._fit_at(near + share * (far - near), self.solutions[above - 1], above)

    def _fit_at(self, value: float, start, position: int) -> None:
        from qfit.fit.driver import StartPoint
        from qfit.fit.gauss_newton import solve

        pinned = StartPoint(pinned={self.task.label: value})
        box = pinned.box(self.problem, self.box)
        s, q = _with_pinned(self.problem, pinned, *start)
        result = solve(self.shooting.evaluate, self.shooting.linearize, s, q, box,
                       self.solve_options, noise=self.shooting.objective_noise)
        self.values.insert(position, value)
        self.profile.insert(position, self.optimum.profile_value(result.objective))
        self.solutions.insert(position, (result.s, result.q))
        self.points.insert(position - 1, ProfilePoint(value, float(result.objective),
                                                      bool(result.converged)))

    def _next_step(self) -> float:
        c, p = self.values, self.profile
        opt, label = self.optimum, self.task.label
        if len(c) == 1:
            std = opt.std[label]
            if math.isfinite(std) and std > 0:
                return std * math.sqrt(self.delta)
            return FALLBACK_STEP * max(abs(opt.values[label]), opt.scale[label])
        last = abs(c[-1] - c[-2])
        predicted = _quadratic_step(c[-3:], p[-3:], self.task.direction, self.delta)
        if predicted is None:
            return GROWTH * last
        return min(max(predicted, last / GROWTH), GROWTH * last)

    def _predicted_start(self, value: float):
        """The farthest solution extrapolated linearly along the path."""
        s1, q1 = self.solutions[-1]
        if len(self.solutions) < 2:
            return np.array(s1, dtype=float), np.array(q1, dtype=float)
        s0, q0 = self.solutions[-2]
        ratio = (value - self.values[-1]) / (self.values[-1] - self.values[-2])
        return s1 + ratio * (s1 - s0), q1 + ratio * (q1 - q0)


def _with_pinned(problem, start, s, q):
    """Nodes and q with the pinned unknown set (a state lives in node 0)."""
    s, q = np.array(s, dtype=float), np.array(q, dtype=float)
    free_states = np.flatnonzero(problem.s0_free)
    for index, value in start.y_values(problem).items():
        if index < problem.n_s0_free:
            s[0, free_states[index]] = value
        else:
            q[index - problem.n_s0_free] = value
    return s, q


def _local_quadratic(c, p):
    """(a, b, k) of m(x) = a h² + b h + k, h = x - c[-1], through the points
    (c, p); through two points the first is the optimum, with zero slope."""
    c, p = np.asarray(c, dtype=float), np.asarray(p, dtype=float)
    if len(c) == 2:
        a = (p[1] - p[0]) / (c[1] - c[0]) ** 2
        return float(a), float(2.0 * a * (c[1] - c[0])), float(p[1])
    a, b, k = np.polyfit(c - c[-1], p, 2)
    return float(a), float(b), float(k)


def _roots(a: float, b: float, k: float) -> list[float]:
    """The real roots of a h² + b h + k."""
    if a == 0.0:
        return [-k / b] if b != 0.0 else []
    disc = b * b - 4.0 * a * k
    if disc < 0.0:
        return []
    root = math.sqrt(disc)
    return [(-b + root) / (2.0 * a), (-b - root) / (2.0 * a)]


def _quadratic_step(c, p, direction: int, delta: float) -> float | None:
    """h > 0 with m(c_k + d h) = P_k + δ (None where m does not rise that way)."""
    a, b, _ = _local_quadratic(c, p)
    ahead = [h for h in _roots(a, b * direction, -delta) if h > 0]
    return min(ahead) if ahead else None


def crossing(c, p, threshold: float) -> float:
    """Where the profile crosses ``threshold`` between the last two points
    (the last one above it): the quadratic through the last three points
    (module doc), linear interpolation where its root leaves the bracket."""
    c, p = list(c[-3:]), list(p[-3:])
    a, b, k = _local_quadratic(c, p)
    gap = c[-2] - c[-1]
    inside = [h for h in _roots(a, b, k - threshold)
              if min(gap, 0.0) <= h <= max(gap, 0.0)]
    if inside:
        return c[-1] + min(inside, key=abs)
    weight = (threshold - p[-2]) / (p[-1] - p[-2])
    return c[-2] + weight * (c[-1] - c[-2])


# ----------------------------------------------------------------------------- per unknown


@dataclass(frozen=True, eq=False)
class UnknownProfile:
    """One unknown's profile: its points (lower side, the optimum, upper side,
    by value), both intervals and the verdicts."""

    label: str
    unit: str
    value: float
    std: float
    points: tuple[ProfilePoint, ...]
    profile: tuple[float, ...]             # P of each point
    linear_interval: tuple[float, float]
    profile_interval: tuple[float, float]  # ±inf: that side never crossed the threshold
    ends: tuple[str, str]                  # how the lower and the upper side ended
    practically_non_identifiable: bool
    structurally_non_identifiable: bool
    notes: tuple[str, ...] = field(default_factory=tuple)


def summarize(optimum: Optimum, label: str, lower: Side, upper: Side) -> UnknownProfile:
    """Intervals and verdicts of one unknown from its two sides (module doc)."""
    centre = ProfilePoint(optimum.values[label], optimum.objective, optimum.converged)
    points = (*reversed(lower.points), centre, *upper.points)
    profile = tuple(optimum.profile_value(pt.objective) for pt in points)
    limits = [_side_limit(optimum, label, side, sign) for side, sign in ((lower, -1), (upper, 1))]
    practical = any(side.end != "threshold" for side in (lower, upper))
    explored = [v for v, pt in zip(profile, points) if pt is not centre or optimum.converged]
    flat = practical and max(explored) - min(explored) < FLAT * optimum.threshold
    notes = [_side_note(optimum, label, side, name)
             for side, name in ((lower, "lower"), (upper, "upper")) if side.end != "threshold"]
    if flat:
        notes.append(f"{label}: the profile is flat (the objective changes by less than "
                     f"{FLAT:g} of the threshold over {_g(points[0].value)} .. "
                     f"{_g(points[-1].value)}): structurally non-identifiable, the data "
                     f"determine only a combination with other unknowns")
    lowest = min(profile)
    if lowest < -BETTER * optimum.threshold:
        best = points[profile.index(lowest)]
        notes.append(f"{label}: the point {_g(best.value)} has an objective "
                     f"{optimum.objective - best.objective:.4g} below the fit's: the fit had "
                     f"not found the optimum; fit again from there")
    unconverged = sum(not pt.converged for pt in points if pt is not centre)
    if unconverged:
        notes.append(f"{label}: {unconverged} profile fit{'s' if unconverged > 1 else ''} "
                     f"did not converge (their objectives bound the profile from above)")
    return UnknownProfile(
        label=label, unit=optimum.units[label], value=optimum.values[label],
        std=optimum.std[label], points=points, profile=profile,
        linear_interval=optimum.linear_interval(label), profile_interval=tuple(limits),
        ends=(lower.end, upper.end), practically_non_identifiable=practical,
        structurally_non_identifiable=flat, notes=tuple(notes))


def _side_limit(optimum: Optimum, label: str, side: Side, sign: int) -> float:
    """The crossing of one side; -inf below, +inf above where it never crossed."""
    if side.end != "threshold":
        return sign * math.inf
    values = [optimum.values[label]] + [pt.value for pt in side.points]
    profile = [0.0] + [optimum.profile_value(pt.objective) for pt in side.points]
    first = next(k for k, v in enumerate(profile) if v > optimum.threshold)
    return float(crossing(values[:first + 1], profile[:first + 1], optimum.threshold))


def _side_note(optimum: Optimum, label: str, side: Side, name: str) -> str:
    reached = side.points[-1].value if side.points else optimum.values[label]
    if side.end == "bound":
        why = f"stays below the threshold up to the {name} bound {_g(reached)}"
    elif side.end == "points":
        why = (f"stays below the threshold over {len(side.points)} points, up to "
               f"{_g(reached)} (more with --points)")
    elif side.end == "time":
        why = (f"stays below the threshold up to {_g(reached)}, where the side ran out of "
               f"time (more with --time-limit)")
    else:
        why = f"stops at {_g(reached)}: a fit failed ({side.message})"
    return f"{label}: the {name} side of the profile {why}: practically non-identifiable"


def _g(value: float) -> str:
    return f"{value:.6g}"


def profile_document(optimum: Optimum, profiles) -> dict:
    """The content of ``PROJECT.profile.yaml``."""
    return {
        "format": "qfit-profile-1",
        "level": optimum.level,
        "threshold": {"delta_objective": optimum.delta_objective,
                      "quantile": optimum.quantile, "variance_scale": optimum.variance_scale},
        "objective": optimum.objective,
        "unknowns": {p.label: _unknown_entry(p) for p in profiles},
    }


def _unknown_entry(p: UnknownProfile) -> dict:
    return {
        "unit": p.unit, "value": p.value, "std": p.std,
        "linear_interval": list(p.linear_interval),
        "profile_interval": list(p.profile_interval),
        "ends": list(p.ends),
        "practically_non_identifiable": p.practically_non_identifiable,
        "structurally_non_identifiable": p.structurally_non_identifiable,
        "notes": list(p.notes),
        "points": [{"value": pt.value, "objective": pt.objective, "converged": pt.converged}
                   for pt in p.points],
    }


# ----------------------------------------------------------------------------- all unknowns


def side_tasks(source, optimum: Optimum, labels, *, points: int, kkt_tol: float,
               rtol: float, max_iter: int = 100,
               time_limit: float | None = None) -> list[SideTask]:
    """The lower and the upper side of every unknown in ``labels``, in that order."""
    return [SideTask(source, label, direction, optimum, points, kkt_tol, rtol, max_iter,
                     time_limit)
            for label in labels for direction in (-1, 1)]


def profiles_of(optimum: Optimum, labels, sides) -> list[UnknownProfile]:
    """The profiles from the outcomes of :func:`side_tasks` (same order); a
    task that failed as a whole counts as a side that failed at the optimum."""
    def side(outcome):
        if isinstance(outcome, Side):
            return outcome
        return Side((), "failed", getattr(outcome, "message", str(outcome)))

    return [summarize(optimum, label, side(sides[2 * i]), side(sides[2 * i + 1]))
            for i, label in enumerate(labels)]
