r"""Joint fits of several experiments: shared and per-experiment unknowns, one solve.

Experiments :math:`e = 1..E` (drives) share one model and the *shared*
parameters :math:`p_\text{sh}`; each has its own shooting grid
:math:`t^e_0 < \dots < t^e_{m_e}`, nodes :math:`s^e_k`, controls
:math:`u^e`, data, *local* parameters :math:`p^e_\text{loc}`, delays
:math:`d^e` and offsets :math:`o^e` (:mod:`qfit.project.joint`).  The joint
problem is

.. math::

    \min \tfrac12 \sum_e \|r^e(s^e, p_\text{sh}, p^e_\text{loc}, d^e, o^e)\|^2
         + \tfrac12\|r_\text{prior}\|^2
    \quad\text{s.t.}\quad x^e(t^e_{k+1}; s^e_k, p^e) = s^e_{k+1},\quad
    \ell \le y \le u,

each :math:`r^e` formed exactly as for one project (:mod:`qfit.fit.problem`).

One chain
---------
The experiments' nodes are laid end to end into one chain
:math:`S = (s^1_0..s^1_{m_1}, s^2_0..s^2_{m_2}, \dots)` and the global
unknowns are

.. math::  q = (p_\text{sh},\; [p^e_\text{loc}, d^e, o^e]_{e=1..E},\;
               [s^e_0[\text{free}]]_{e=2..E}),

so :math:`y = (s^1_0[\text{free}], q)`.  Between the last node of experiment
e and the first of e+1 the chain has a *link* instead of an integration:

.. math::  c_\text{link} = \sigma^{e+1}(q) - s^{e+1}_0,\qquad G_\text{link} = 0,\qquad
           P_\text{link} = \partial\sigma^{e+1}/\partial q,

where :math:`\sigma^{e+1}(q)` is the initial state of experiment e+1: its
free components taken from q, its fixed ones from its project.  The
condensing recursion (:mod:`qfit.fit.condensing`,
:math:`\Delta s_{k+1} = c_k + G_k\Delta s_k + P_k\Delta q`) then starts each
experiment afresh from its own initial state, the matching conditions of
each experiment are eliminated per experiment, and the shared columns of q
couple the experiments' residual blocks.  The solver, its bounds, priors,
convergence test, warnings and statistics are those of one experiment; the
covariance, variance factor, intervals and Q are joint.

One batched integration
-----------------------
All shooting intervals of all experiments are integrated in one batched
call per iteration, each with its own parameter column (shared and local
values).  Each experiment keeps its own controls: experiment e lives on a
window :math:`[c_e, c_e + t^e_{m_e}]` of a joint clock
:math:`T = c_e + t` (:func:`clock_offsets`; :math:`c_1 = 0`, the windows
apart by a gap), the controls of all experiments are one sampled control on
that clock (each experiment's samples moved by :math:`c_e`), and the model
sees its own time :math:`t = T - c_e` (:func:`on_joint_clock`).  With one
experiment the clock is the model's own and every number is that of the
experiment's fit alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from qfit.errors import IntegrationError
from qfit.fit.condensing import ShootingEvaluation, ShootingLinearization
from qfit.fit.problem import Problem, UnknownLayout, build_problem
from qfit.fit.shooting import NotFiniteHere, ResidualRows, Shooting
from qfit.fit.simulation import interval_name
from qfit.integrate.control import step_limit

#: the gap between two experiments' windows on the joint clock, in units of
#: the longest horizon (at least 1 s): no trajectory, sample or kink of one
#: experiment comes near another's
CLOCK_GAP = 1.0


def clock_offsets(horizons, spans) -> np.ndarray:
    """c_e of each experiment (module doc): 0, then after the previous
    window (the horizon and its controls' samples ``spans`` [lo, hi] on the
    model's clock) and the gap, rounded up to a whole second."""
    gap = CLOCK_GAP * max(max(horizons), 1.0)
    offsets = [0.0]
    for e in range(1, len(horizons)):
        previous_end = offsets[-1] + max(horizons[e - 1], spans[e - 1][1])
        offsets.append(float(math.ceil(previous_end + gap - min(0.0, spans[e][0]))))
    return np.array(offsets)


#: methods of the Model besides its eval_* ones that the integrator calls with a time
CLOCKED_METHODS = ("algebraic_guess",)


def _local_time(offsets: np.ndarray, T) -> np.ndarray:
    """The experiment's own time T - c_e of joint times T."""
    T = np.asarray(T, dtype=float)
    index = np.clip(np.searchsorted(offsets, T, side="right") - 1, 0, None)
    return T - offsets[index]


def _shifted(method, position: int):
    """``method`` with its argument ``t`` (at ``position``) moved onto the
    experiment's own clock."""
    import functools

    @functools.wraps(method)
    def on_own_clock(self, *args, **options):
        args = list(args)
        args[position] = _local_time(self._clock_offsets, args[position])
        return method(self, *args, **options)

    return on_own_clock


def on_joint_clock(model, offsets):
    """A copy of ``model`` on the joint clock: every ``eval_*`` call of the
    integrator (and :data:`CLOCKED_METHODS`) at joint time T reaches the model at its experiment's own
    time T - c_e (module doc).  It is an instance of a subclass of the
    model's own class, named as it, so that what the integrator asks of the
    class (its jump(), its source file) is the model's."""
    import copy
    import inspect

    cls = type(model)
    namespace = {"__module__": cls.__module__, "__qualname__": cls.__qualname__}
    for name in dir(cls):
        method = getattr(cls, name)
        if not ((name.startswith("eval_") or name in CLOCKED_METHODS) and callable(method)):
            continue
        parameters = list(inspect.signature(method).parameters)[1:]
        if "t" in parameters:
            namespace[name] = _shifted(method, parameters.index("t"))
    shifted = type(cls.__name__, (cls,), namespace)
    clone = copy.copy(model)
    clone.__class__ = shifted
    clone._clock_offsets = np.asarray(offsets, dtype=float)
    return clone


def _control_samples(bound):
    """(times, values) of each of a bound project's controls in model order."""
    return [(bound.controls[j].times(), np.asarray(bound.controls[j].values, dtype=float))
            for j in bound.control_order]


def _window(times, horizon):
    """The samples of one control that the horizon [0, horizon] interpolates
    between: those inside and the nearest one outside each end."""
    first = max(int(np.searchsorted(times, 0.0, side="right")) - 1, 0)
    last = min(int(np.searchsorted(times, horizon, side="left")), times.size - 1)
    return slice(first, last + 1)


def joint_control(parts_samples, horizons, offsets):
    """One sampled control on the joint clock from every experiment's
    controls (module doc), or None for a model without controls."""
    from qfit.integrate import SampledControl

    if not parts_samples or not parts_samples[0]:
        return None
    n_controls = len(parts_samples[0])
    joined = []
    for j in range(n_controls):
        times, values = [], []
        for samples, horizon, offset in zip(parts_samples, horizons, offsets):
            t, v = samples[j]
            window = _window(t, horizon)
            times.append(t[window] + offset)
            values.append(v[window])
        joined.append((np.concatenate(times), np.concatenate(values)))
    return SampledControl.from_times(joined)


def _control_span(samples, horizon):
    if not samples:
        return (0.0, horizon)
    lows, highs = [], []
    for t, _ in samples:
        window = t[_window(t, horizon)]
        lows.append(window[0])
        highs.append(window[-1])
    return (min(lows), max(highs))


@dataclass(frozen=True, eq=False)
class ExperimentPart:
    """One experiment of a joint problem: its own problem (the shared rows in
    place), where it sits in the chain, the joint clock and the joint
    unknowns, and which joint q columns its own q and initial state take."""

    name: str
    problem: Problem
    offset: float               # c_e on the joint clock
    first_node: int             # chain index of its node 0
    first_traj: int             # index of its first interval among all trajectories
    q_columns: np.ndarray       # joint q column of each entry of its own q
    start_columns: np.ndarray   # joint q columns of its free initial states (none for e = 1)
    sens_columns: np.ndarray    # position of each of its free parameters among sens_params

    @property
    def n_intervals(self) -> int:
        return len(self.problem.nodes) - 1

    @property
    def traj(self) -> slice:
        return slice(self.first_traj, self.first_traj + self.n_intervals)

    @property
    def nodes(self) -> slice:
        return slice(self.first_node, self.first_node + self.n_intervals + 1)

    def q_of(self, q) -> np.ndarray:
        return np.asarray(q, dtype=float)[self.q_columns]

    def param_columns(self) -> np.ndarray:
        """The joint q columns of its free parameters (the head of its q)."""
        return self.q_columns[:len(self.problem.free_params)]

    def initial_state(self, q) -> np.ndarray:
        """sigma^e(q): its free initial states from q, the fixed ones from its project."""
        x = self.problem.s0_init.copy()
        x[self.problem.s0_free] = np.asarray(q, dtype=float)[self.start_columns]
        return x


@dataclass(frozen=True, eq=False)
class JointProblem(UnknownLayout):
    """Several experiments as one chain (module doc), laid out as the solver,
    the statistics and the restart files expect a problem to be."""

    project: object                    # the JointProject (path, model)
    parts: tuple[ExperimentPart, ...]
    model: object                      # the model on the joint clock
    control: object
    nodes: np.ndarray                  # (M,) node times on the joint clock
    unknowns: tuple
    y_order: tuple[int, ...]
    sens_params: np.ndarray            # model parameters free in some experiment
    #: the stepper of the one batched integration: the joint file's
    #: ``integrator`` key, else the first experiment's, or the command line's
    integrator: str = "rkf45"

    @property
    def first(self) -> Problem:
        return self.parts[0].problem

    @property
    def s0_free(self) -> np.ndarray:
        return self.first.s0_free

    @property
    def s0_init(self) -> np.ndarray:
        return self.first.s0_init

    @property
    def s_scale(self) -> np.ndarray:
        return self.first.s_scale

    @property
    def n_residuals(self) -> int:
        return sum(part.problem.n_residuals for part in self.parts)

    @property
    def n_trajectories(self) -> int:
        return sum(part.n_intervals for part in self.parts)

    def part_of(self, traj: int) -> ExperimentPart:
        """The experiment that trajectory ``traj`` of the joint integration belongs to."""
        for part in self.parts:
            if part.first_traj <= traj < part.first_traj + part.n_intervals:
                return part
        return self.parts[-1]

    def interval_name(self, traj: int) -> str:
        """How messages name trajectory ``traj`` of the joint integration."""
        part = self.part_of(traj)
        return (f"experiment '{part.name}', "
                f"{interval_name(part.problem.nodes, traj - part.first_traj)}")

    def failure_named(self, exc, part: ExperimentPart, where: str):
        """A TrajectoryError of the joint integration as the experiment sees
        it: named ``where``, at its own time."""
        from qfit.integrate.status import TrajectoryError

        local = exc.time - part.offset
        # the point's details repeat the time
        reason = exc.reason.replace(f"at t = {exc.time:.17g}", f"at t = {local:.17g}")
        return TrajectoryError(exc.status, exc.trajectory, local, reason, where)

    def trajectory_params(self, q) -> np.ndarray:
        """(np, N): the parameter column of every interval of every experiment."""
        p = np.empty((self.first.p_init.size, self.n_trajectories))
        for part in self.parts:
            p[:, part.traj] = part.problem.params(part.q_of(q))[:, None]
        return p

    def try_model(self) -> None:
        """Each experiment's model evaluation at its start (qfit.fit.simulation.try_model),
        a failure naming the experiment."""
        from qfit.errors import ModelError
        from qfit.fit.simulation import try_model

        for part in self.parts:
            try:
                try_model(part.problem)
            except ModelError as exc:
                raise ModelError(f"experiment '{part.name}' "
                                 f"({part.problem.project.path.name}): {exc}") from None

    def start_nodes(self, q, rtol: float, atol: float, start: str) -> np.ndarray:
        """The chain's start nodes: each experiment's own (qfit.fit.start);
        :meth:`with_start_states` puts their node 0 into q."""
        from qfit.fit.start import start_nodes

        simulated = self._simulated_nodes(q, rtol, atol)
        pieces = []
        for part, nodes in zip(self.parts, simulated):
            pieces.append(start_nodes(part.problem, part.q_of(q), rtol, atol, start, nodes))
        return np.concatenate(pieces)

    def simulate_horizons(self, x0, q, rtol: float, atol: float, **options):
        """One trajectory per experiment over its horizon from its initial
        state ``x0`` (nx, E), all in one batched integration, at most the
        steps of its longest experiment's intervals (raises IntegrationError)."""
        from qfit.integrate import integrate

        parts = self.parts
        first = np.array([part.first_node for part in parts])
        last = first + np.array([part.n_intervals for part in parts])
        p = np.stack([part.problem.params(part.q_of(q)) for part in parts], axis=1)
        most = max(part.n_intervals for part in parts)
        return integrate(self.model, self.nodes[first], self.nodes[last], x0, p,
                         control=self.control, rtol=rtol, atol=atol,
                         max_steps=step_limit(rtol, atol, intervals=most),
                         method=self.integrator, **options)

    def _simulated_nodes(self, q, rtol: float, atol: float) -> list:
        """Per experiment the nodes of qfit.fit.start.initial_nodes, all
        experiments simulated over their horizons in one batched call (None
        for each if that fails or is not finite: each then simulates alone,
        interval by interval where it must)."""
        from qfit.fit.start import INITIAL_TOL

        parts = self.parts
        x0 = np.stack([part.problem.s0_init for part in parts], axis=1)
        try:
            sol = self.simulate_horizons(x0, q, max(rtol, INITIAL_TOL), atol)
        except IntegrationError:
            return [None] * len(parts)
        out = []
        for e, part in enumerate(parts):
            times = self.nodes[part.nodes]
            nodes = np.empty((times.size, x0.shape[0]))
            nodes[0] = x0[:, e]
            nodes[1:-1] = sol.states(times[1:-1], np.full(times.size - 2, e)).T
            nodes[-1] = sol.x_end[:, e]
            out.append(nodes if np.isfinite(nodes).all() else None)
        return out

    def with_integrator(self, name: str) -> "JointProblem":
        """This problem integrated with ``name``, every experiment's own
        problem too (simulate and eig run those)."""
        parts = tuple(replace(part, problem=replace(part.problem, integrator=name))
                      for part in self.parts)
        return replace(self, integrator=name, parts=parts)

    def with_start_states(self, nodes, q) -> np.ndarray:
        """``q`` with the free initial states of experiments 2.. taken from
        their node 0 in ``nodes`` (as a fit of the experiment alone starts
        from its node 0: from the data where an output observes the state)."""
        q = np.array(q, dtype=float)
        for part in self.parts[1:]:
            q[part.start_columns] = nodes[part.first_node, part.problem.s0_free]
        return q

    def experiment_restarts(self, restart: dict) -> list[dict]:
        """A joint restart file (:func:`qfit.io.restart.read_restart`) as one
        restart dict per experiment, for its own problem (checked against
        this problem first)."""
        from qfit.fit.start import restart_point

        nodes, q = restart_point(self, restart)
        out = []
        for part in self.parts:
            own = part.problem
            own_nodes = nodes[part.nodes].copy()
            if part.first_node:
                own_nodes[0] = part.initial_state(q)
            out.append({**restart, "project": own.project.path.name,
                        "model": own.project.model, "unknowns": own.labels,
                        "nodes": own_nodes.tolist(), "q": part.q_of(q).tolist(),
                        "node_times": [float(t) for t in own.nodes]})
        return out


def build_joint_problem(joint, bounds, require_outputs: bool = True) -> JointProblem:
    """The joint problem of a :class:`qfit.project.joint.JointProject` whose
    experiments are bound (``bounds``, one BoundProject each, in order)."""
    _check_shared_names(joint, bounds[0].model)
    problems = [build_problem(bound, require_outputs=require_outputs) for bound in bounds]
    names = joint.names
    shared = set(joint.shared)
    layout = _JointLayout(problems, names, shared)
    horizons = [float(p.nodes[-1]) for p in problems]
    samples = [_control_samples(bound) for bound in bounds]
    spans = [_control_span(s, h) for s, h in zip(samples, horizons)]
    offsets = clock_offsets(horizons, spans) if len(problems) > 1 else np.zeros(1)
    model = problems[0].model
    sens = np.array(sorted(set().union(*(set(p.free_params.tolist()) for p in problems))),
                    dtype=np.int64)
    parts, node, traj = [], 0, 0
    for e, problem in enumerate(problems):
        parts.append(ExperimentPart(
            name=names[e], problem=problem, offset=float(offsets[e]), first_node=node,
            first_traj=traj, q_columns=layout.q_columns[e], start_columns=layout.start_columns[e],
            sens_columns=np.searchsorted(sens, problem.free_params)))
        node += len(problem.nodes)
        traj += len(problem.nodes) - 1
    if len(problems) > 1:
        model = on_joint_clock(model, offsets)
        control = joint_control(samples, horizons, offsets)
    else:
        control = problems[0].control
    problem = JointProblem(
        project=joint, parts=tuple(parts), model=model, control=control,
        nodes=np.concatenate([p.nodes + c for p, c in zip(problems, offsets)]),
        unknowns=tuple(layout.unknowns), y_order=tuple(layout.y_order), sens_params=sens)
    return problem.with_integrator(joint.file.integrator or problems[0].integrator)


def _check_shared_names(joint, model) -> None:
    from qfit.project.transform import suggest

    for row in joint.file.params:
        if row.name not in model.params:
            raise joint.error(row, "name", f"shared parameter '{row.name}' is not a parameter "
                              f"of model {model.name}{suggest(row.name, model.params)}")


class _JointLayout:
    """The joint unknown records and vector y (module doc): the shared
    parameters once, then per experiment its local parameters, initial
    states, delays and offsets, each labelled ``[experiment]``."""

    def __init__(self, problems, names, shared):
        self.unknowns = []
        self.index = {}                      # (experiment, its unknown position) -> joint index
        first = problems[0]
        for position, u in enumerate(first.unknowns):
            if u.kind == "param" and u.name in shared:
                self.index[0, position] = len(self.unknowns)
                self.unknowns.append(u)
        shared_index = {self.unknowns[i].name: i for i in self.index.values()}
        for e, problem in enumerate(problems):
            for position, u in enumerate(problem.unknowns):
                if u.kind == "param" and u.name in shared:
                    self.index[e, position] = shared_index[u.name]
                else:
                    self.index[e, position] = len(self.unknowns)
                    self.unknowns.append(replace(u, experiment=names[e]))
        q_order = [self.index[0, pos] for pos in first.y_order[first.n_s0_free:]
                   if self._is_shared(first, pos, shared)]
        for e, problem in enumerate(problems):
            own = problem.y_order[problem.n_s0_free:]
            q_order += [self.index[e, pos] for pos in own
                        if not self._is_shared(problem, pos, shared)]
            if e:
                q_order += [self.index[e, pos] for pos in problem.y_order[:problem.n_s0_free]]
        column = {joint_index: i for i, joint_index in enumerate(q_order)}
        self.q_columns = [np.array([column[self.index[e, pos]]
                                    for pos in p.y_order[p.n_s0_free:]], dtype=np.int64)
                          for e, p in enumerate(problems)]
        self.start_columns = [np.array([column[self.index[e, pos]]
                                        for pos in p.y_order[:p.n_s0_free]] if e else [],
                                       dtype=np.int64) for e, p in enumerate(problems)]
        self.y_order = [self.index[0, pos] for pos in first.y_order[:first.n_s0_free]] + q_order

    @staticmethod
    def _is_shared(problem, position, shared) -> bool:
        u = problem.unknowns[position]
        return u.kind == "param" and u.name in shared


class ExperimentView:
    """One experiment's part of a solution on the joint clock, read on the
    experiment's own clock and interval numbers (``traj_of`` maps them to
    the solution's trajectories)."""

    def __init__(self, solution, offset: float, traj_of):
        self.solution = solution
        self.offset = offset
        self.traj_of = traj_of

    def outputs(self, t, k, **options):
        return self.solution.outputs(np.asarray(t) + self.offset, self.traj_of(k), **options)

    def states(self, t, k, **options):
        return self.solution.states(np.asarray(t) + self.offset, self.traj_of(k), **options)


class Horizons:
    """The experiments' continuous trajectories (one per experiment) read
    like the multiple-shooting solution: a trajectory index of the joint
    integration means its experiment's trajectory."""

    def __init__(self, solution, parts):
        self.solution = solution
        self.experiment_of = np.concatenate([np.full(part.n_intervals, e, np.int64)
                                             for e, part in enumerate(parts)])

    def outputs(self, t, k, **options):
        return self.solution.outputs(t, self.experiment_of[np.asarray(k, np.int64)], **options)

    def states(self, t, k, **options):
        return self.solution.states(t, self.experiment_of[np.asarray(k, np.int64)], **options)

    def view(self, part: ExperimentPart) -> ExperimentView:
        """Experiment ``part``'s trajectory on its own clock."""
        e = int(self.experiment_of[part.first_traj])
        return ExperimentView(self.solution, part.offset,
                              lambda k: np.full(np.shape(k), e, dtype=np.int64))


def experiment_view(solution, part: ExperimentPart) -> ExperimentView:
    """Experiment ``part``'s piece of a joint solution (multiple shooting or
    :class:`Horizons`), on its own clock and interval numbers."""
    if isinstance(solution, Horizons):
        return solution.view(part)
    return ExperimentView(solution, part.offset,
                          lambda k: np.asarray(k, np.int64) + part.first_traj)


class _JointRows:
    """The residual rows of all experiments concatenated: per row its
    experiment, and the joint q columns of its delay and offset (-1: fixed)."""

    def __init__(self, parts, sets_of):
        self.parts = parts
        self.rows = [ResidualRows(sets_of(part.problem)) for part in parts]
        joined = lambda values, dtype=float: (np.concatenate(values) if values
                                              else np.zeros(0, dtype))
        self.experiment = joined([np.full(len(r.tau), e, np.int64)
                                  for e, r in enumerate(self.rows)], np.int64)
        self.model_output = joined([r.model_output for r in self.rows], np.int64)
        self.factor = joined([r.factor for r in self.rows])
        self.weight = joined([r.weight for r in self.rows])
        self.delay_column = joined([self._columns(part, r, part.problem.delay_column)
                                    for part, r in zip(parts, self.rows)], np.int64)
        self.offset_column = joined([self._columns(part, r, part.problem.offset_column)
                                     for part, r in zip(parts, self.rows)], np.int64)

    @staticmethod
    def _columns(part, rows, own_columns) -> np.ndarray:
        lookup = np.full(len(part.problem.project.outputs), -1, dtype=np.int64)
        for output, column in own_columns.items():
            lookup[output] = part.q_columns[column]
        return lookup[rows.output]

    def times(self, q):
        """Joint-clock times and trajectory indices of all rows."""
        t, k = [], []
        for part, rows in zip(self.parts, self.rows):
            te, ke = rows.times(part.problem, part.q_of(q))
            t.append(te + part.offset)
            k.append(ke + part.first_traj)
        return np.concatenate(t), np.concatenate(k)

    def raw(self, y, q, order):
        """z - xi - o of the rows ``order`` from the outputs ``y`` at their times."""
        out = np.empty(len(order))
        position = np.empty(len(order), dtype=np.int64)
        position[order] = np.arange(len(order))
        start = 0
        for part, rows in zip(self.parts, self.rows):
            n = len(rows.tau)
            mine = position[start:start + n]          # where these rows stand in y
            out[mine] = rows.raw(part.problem, y[:, mine], part.q_of(q), np.arange(n))
            start += n
        return out


class JointShooting(Shooting):
    """The evaluate/linearize callbacks of the solver for a JointProblem:
    one integration of every interval of every experiment, links between
    the experiments (module doc)."""

    def __init__(self, problem: JointProblem, rtol: float = 1e-8, atol: float | None = None):
        self.rows = _JointRows(problem.parts, lambda p: p.fitted_sets)
        self._set_up(problem, rtol, atol, weighted=bool(np.any(self.rows.weight != 1.0)))
        parts = problem.parts
        self.chain_of_traj = np.concatenate(
            [np.arange(part.n_intervals) + part.first_node for part in parts])
        self.links = [part.first_node - 1 for part in parts[1:]]

    # -- integration ----------------------------------------------------------
    def _integrate(self, s, q, sensitivities: bool):
        from qfit.integrate import integrate
        from qfit.integrate.status import TrajectoryError

        problem = self.problem
        start = self.chain_of_traj
        try:
            return integrate(problem.model, problem.nodes[start], problem.nodes[start + 1],
                             np.ascontiguousarray(s[start].T), problem.trajectory_params(q),
                             control=problem.control, rtol=self.rtol, atol=self.atol,
                             sensitivities=sensitivities,
                             sens_params=problem.sens_params if sensitivities else None,
                             max_steps=self.step_budget, method=problem.integrator)
        except TrajectoryError as exc:
            raise problem.failure_named(exc, problem.part_of(exc.trajectory),
                                        problem.interval_name(exc.trajectory)) from None

    def residual_times(self, q):
        return self.rows.times(q)

    def _split(self, values, chain):
        bounds = np.searchsorted(chain, np.arange(self.n_intervals + 1))
        return [values[bounds[i]:bounds[i + 1]] for i in range(self.n_intervals)]

    def _ordered_times(self, q):
        t, k = self.residual_times(q)
        order = np.argsort(k, kind="stable")
        chain = self.chain_of_traj[k[order]] if len(k) else k
        return t[order], k[order], order, chain

    def _residual(self, y, q, order):
        return self.rows.factor[order] * self.rows.raw(y, q, order)

    def _defect(self, sol, s, q) -> np.ndarray:
        defect = np.empty((self.n_intervals, s.shape[1]))
        defect[self.chain_of_traj] = sol.x_end.T - s[self.chain_of_traj + 1]
        for link, part in zip(self.links, self.problem.parts[1:]):
            defect[link] = part.initial_state(q) - s[part.first_node]
        return defect

    # -- the solver's callbacks -------------------------------------------------
    def evaluate(self, s, q) -> ShootingEvaluation:
        sol = self._integrate(s, q, sensitivities=False)
        t, k, order, chain = self._ordered_times(q)
        r = self._residual(sol.outputs(t, k), q, order)
        return ShootingEvaluation(residuals=self._split(r, chain), prior=self._prior(s, q),
                                  defect=self._defect(sol, s, q))

    def linearize(self, s, q) -> ShootingLinearization:
        sol = self._integrate(s, q, sensitivities=True)
        self._budget_from(sol)
        self.last_solution = sol
        self._last_point = (np.array(s, dtype=float), np.array(q, dtype=float))
        t, k, order, chain = self._ordered_times(q)
        y, hx, hp, dydt = sol.outputs(t, k, sensitivities=True, time_derivative=True)
        r = self._residual(y, q, order)
        dr_ds, dr_dq = self._residual_jacobians(hx, hp, dydt, order)
        G, P = self._transitions(sol)
        if not (np.isfinite(r).all() and np.isfinite(dr_ds).all() and np.isfinite(dr_dq).all()
                and np.isfinite(G).all() and np.isfinite(P).all()):
            raise NotFiniteHere("the model's outputs or sensitivities are not finite in "
                                f"{self._first_bad(r, k)}")
        prior_ds0, prior_dq = self._prior_jacobians()
        return ShootingLinearization(
            residuals=self._split(r, chain), prior=self._prior(s, q),
            defect=self._defect(sol, s, q), dr_ds=self._split(dr_ds, chain),
            dr_dq=self._split(dr_dq, chain), G=G, P=P, prior_ds0=prior_ds0, prior_dq=prior_dq,
            noise_scale=self._split(self.rows.weight[order], chain) if self.weighted else None)

    def _first_bad(self, r, k) -> str:
        bad = np.flatnonzero(~np.isfinite(r))
        return self.problem.interval_name(int(k[bad[0]])) if bad.size else "the sensitivities"

    def _residual_jacobians(self, hx, hp, dydt, order):
        rows = self.rows
        n = len(order)
        cols = np.arange(n)
        model_output = rows.model_output[order]
        factor = rows.factor[order]
        dr_ds = hx[model_output, :, cols] * factor[:, None]
        dr_dq = np.zeros((n, self.problem.nq))
        experiment = rows.experiment[order]
        if self.problem.sens_params.size:
            dz_dp = hp[model_output, :, cols] * factor[:, None]
            for e, part in enumerate(self.problem.parts):
                mine = np.flatnonzero(experiment == e)
                if part.sens_columns.size and mine.size:
                    dr_dq[np.ix_(mine, part.param_columns())] = \
                        dz_dp[np.ix_(mine, part.sens_columns)]
        delay = rows.delay_column[order]
        with_delay = np.flatnonzero(delay >= 0)
        dr_dq[with_delay, delay[with_delay]] = (dydt[model_output[with_delay], with_delay]
                                                * factor[with_delay])
        offset = rows.offset_column[order]
        with_offset = np.flatnonzero(offset >= 0)
        dr_dq[with_offset, offset[with_offset]] = -factor[with_offset]
        return dr_ds, dr_dq

    def _transitions(self, sol):
        """G (chain intervals, nx, nx) and P (chain intervals, nx, nq), links included."""
        problem = self.problem
        nx, nq = problem.model.n_states, problem.nq
        G = np.zeros((self.n_intervals, nx, nx))
        G[self.chain_of_traj] = np.moveaxis(sol.Gx_end, 2, 0)
        P = np.zeros((self.n_intervals, nx, nq))
        for part in problem.parts:
            chain = self.chain_of_traj[part.traj]
            if part.sens_columns.size:
                Gp = np.moveaxis(sol.Gp_end[:, :, part.traj], 2, 0)
                P[np.ix_(chain, np.arange(nx), part.param_columns())] = \
                    Gp[:, :, part.sens_columns]
        for link, part in zip(self.links, problem.parts[1:]):
            P[link, np.flatnonzero(part.problem.s0_free), part.start_columns] = 1.0
        return G, P

    # -- the continuous trajectories and the residuals at the solution ----------------
    def initial_states(self, s0, q) -> np.ndarray:
        """(E, nx): experiment 1 from ``s0``, the others sigma^e(q)."""
        return np.array([np.asarray(s0, dtype=float)] + [part.initial_state(q)
                                                         for part in self.problem.parts[1:]])

    def continuous_solution(self, s0, q):
        """One trajectory per experiment over its horizon from its initial
        state, all in one integration (:class:`Horizons`)."""
        from qfit.integrate.status import TrajectoryError

        problem = self.problem
        try:
            sol = problem.simulate_horizons(self.initial_states(s0, q).T, q, self.rtol,
                                            self.atol)
        except TrajectoryError as exc:
            part = problem.parts[exc.trajectory]
            raise problem.failure_named(
                exc, part, f"the simulation of experiment '{part.name}' over its horizon") \
                from None
        return Horizons(sol, problem.parts)

    def continuous_objective(self, solution, s, q) -> float:
        t, k = self.residual_times(q)
        order = np.arange(len(t))
        r = self._residual(solution.outputs(t, k), q, order) if len(t) else t
        prior = self._prior(s, q)
        return 0.5 * float(r @ r + prior @ prior)

    def experiment_shootings(self, solution):
        """Per experiment a Shooting of its own problem that reads ``solution``
        (of this joint problem: multiple shooting or continuous) on the
        experiment's clock, for its residuals and trajectory."""
        return [_ExperimentShooting(part, solution, self.rtol, self.atol)
                for part in self.problem.parts]

    def output_residuals(self, s, q):
        """The residuals of every output of every experiment with data,
        named ``output[experiment]``, numbered through all experiments."""
        out, number = [], 0
        solution = self.solution_at(s, q)
        for part, shooting in zip(self.problem.parts, self.experiment_shootings(solution)):
            for res in shooting.output_residuals(s[part.nodes], part.q_of(q)):
                out.append(replace(res, output=number + res.output,
                                   name=f"{res.name}[{part.name}]"))
            number += len(part.problem.project.outputs)
        return tuple(out)


def shooting_for(problem, rtol: float = 1e-8, atol: float | None = None) -> Shooting:
    """The solver's callbacks for a problem: a :class:`Shooting`, or for a
    joint problem of several experiments a :class:`JointShooting`."""
    kind = JointShooting if isinstance(problem, JointProblem) else Shooting
    return kind(problem, rtol=rtol, atol=atol)


class _ExperimentShooting(Shooting):
    """One experiment's own Shooting reading a joint solution (its residuals
    are formed by its own rows, exactly as in a fit of it alone)."""

    def __init__(self, part: ExperimentPart, joint_solution, rtol, atol):
        super().__init__(part.problem, rtol=rtol, atol=atol)
        self.part = part
        self.view = experiment_view(joint_solution, part)

    def solution_at(self, s, q):
        return self.view


__all__ = ["JointProblem", "JointShooting", "Horizons", "shooting_for", "ExperimentPart", "ExperimentView",
           "on_joint_clock", "build_joint_problem", "clock_offsets"]
