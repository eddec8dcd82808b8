r"""Residuals, matching conditions and their derivatives over multiple shooting.

One Gauss–Newton iteration integrates all m shooting intervals in **one**
batched integrator call: trajectory k starts at node time :math:`t_k` from
:math:`s_k` with parameters :math:`p(q)` and ends at :math:`t_{k+1}`, giving

.. math::

    c_k = x(t_{k+1}; s_k, p) - s_{k+1}, \quad
    G_k = \partial x(t_{k+1})/\partial s_k, \quad
    P_k = \partial x(t_{k+1})/\partial q

(:math:`P_k` is zero in the delay and offset columns: they do not enter the
dynamics).  Every residual (see :mod:`qfit.fit.problem`) lies at model time
:math:`t = \tau + d` and belongs to the interval that contains it; the dense
output of that interval gives :math:`z`, :math:`\partial z/\partial s_k`,
:math:`\partial z/\partial p` and :math:`\dot z` in one vectorized call, so

.. math::

    \partial r/\partial s_k = \tfrac{w}{\sigma}\,\partial z/\partial s_k,\quad
    \partial r/\partial p = \tfrac{w}{\sigma}\,\partial z/\partial p,\quad
    \partial r/\partial d = \tfrac{w}{\sigma}\,\dot z,\quad
    \partial r/\partial o = -\tfrac{w}{\sigma}.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import EXIT_BAD_INPUT, IntegrationError
from qfit.fit.condensing import ShootingEvaluation, ShootingLinearization
from qfit.fit.problem import Problem
from qfit.fit.result import OutputResiduals
from qfit.fit.simulation import (integrate_intervals, interval_name, interval_of,
                                 simulate_horizon)
from qfit.integrate.control import step_limit
from qfit.integrate.failure import model_origin, point_context

#: a point may cost this many times the steps per interval of the last
#: linearization (at least MIN_STEP_BUDGET, at most the integrator's own limit,
#: qfit.integrate.control.step_limit): a trial that needs more lies where the
#: model is far stiffer or wilder than where the iteration stands, and failing
#: it fast shortens the step at once
STEP_BUDGET_FACTOR = 50
MIN_STEP_BUDGET = 10_000
#: the noise estimate integrates once more with tolerances this much tighter
NOISE_TIGHTENING = 100.0
#: but never tighter than the integrator accepts
TIGHTEST_TOL = 1e-14


class NotFiniteHere(IntegrationError):
    """The model's outputs or sensitivities are not finite at a point (a trial
    point of the search is shortened; at the start the model is to blame)."""

    exit_status = EXIT_BAD_INPUT


class Shooting:
    """The evaluate/linearize callbacks of the Gauss–Newton solver for a Problem."""

    def __init__(self, problem: Problem, rtol: float = 1e-8, atol: float | None = None):
        self.rows = ResidualRows(problem.fitted_sets)
        self._set_up(problem, rtol, atol, weighted=bool(np.any(self.rows.weight != 1.0)))

    def _set_up(self, problem, rtol, atol, weighted: bool) -> None:
        """What every kind of shooting keeps: tolerances, priors, the step budget."""
        self.problem = problem
        self.rtol = rtol
        self.atol = rtol if atol is None else atol
        self.n_intervals = len(problem.nodes) - 1
        self.weighted = weighted
        prior_rows = [i for i, u in enumerate(problem.estimated) if u.has_prior]
        self.prior_index = np.array(prior_rows, dtype=np.int64)
        self.prior_init = np.array([problem.estimated[i].init for i in prior_rows])
        self.prior_sigma = np.array([problem.estimated[i].sigma for i in prior_rows])
        self.last_solution = None
        self._last_point = None
        self._precise: Shooting | None = None
        self.max_step_budget = step_limit(self.rtol, self.atol)
        self.step_budget = self.max_step_budget

    def _budget_from(self, sol) -> None:
        """The step budget of the next trial points from a linearization's steps."""
        steps = int(np.max(sol.steps_per_trajectory, initial=0))
        self.step_budget = int(np.clip(STEP_BUDGET_FACTOR * steps,
                                       min(MIN_STEP_BUDGET, self.max_step_budget),
                                       self.max_step_budget))

    def _prior_jacobians(self):
        """(d prior / d s_0 (n_prior, nx), d prior / d q (n_prior, nq))."""
        problem = self.problem
        n0, nq, nx = problem.n_s0_free, problem.nq, problem.model.n_states
        prior_y = np.zeros((len(self.prior_index), n0 + nq))
        prior_y[np.arange(len(self.prior_index)), self.prior_index] = 1.0 / self.prior_sigma
        prior_ds0 = np.zeros((len(self.prior_index), nx))
        prior_ds0[:, np.flatnonzero(problem.s0_free)] = prior_y[:, :n0]
        return prior_ds0, prior_y[:, n0:]

    # -- integration ----------------------------------------------------------
    def _integrate(self, s, q, sensitivities: bool):
        return integrate_intervals(self.problem, s, self.problem.params(q), rtol=self.rtol,
                                   atol=self.atol, sensitivities=sensitivities,
                                   max_steps=self.step_budget)

    def solution_at(self, s, q):
        """The integration at (s, q): the last linearization's if it was made
        there (its nominal trajectory is the same: step sizes and switches
        follow the nominal solution only), else a new nominal one."""
        if self._last_point is not None and np.array_equal(self._last_point[0], s) \
                and np.array_equal(self._last_point[1], q):
            return self.last_solution
        return self._integrate(s, q, sensitivities=False)

    def residual_times(self, q):
        """Model times of all residuals and the interval each belongs to."""
        return self.rows.times(self.problem, q)

    def _prior(self, s, q):
        y = np.concatenate([s[0, self.problem.s0_free], q])
        return (y[self.prior_index] - self.prior_init) / self.prior_sigma

    def _split(self, values, k):
        """Per-interval pieces of residual arrays ordered by interval."""
        bounds = np.searchsorted(k, np.arange(self.n_intervals + 1))
        return [values[bounds[i]:bounds[i + 1]] for i in range(self.n_intervals)]

    # -- the solver's callbacks -------------------------------------------------
    def evaluate(self, s, q) -> ShootingEvaluation:
        sol = self._integrate(s, q, sensitivities=False)
        t, k = self.residual_times(q)
        order = np.argsort(k, kind="stable")
        t, k = t[order], k[order]
        y = sol.outputs(t, k)
        r = self._residual(y, q, order)
        defect = sol.x_end.T - s[1:]
        return ShootingEvaluation(residuals=self._split(r, k), prior=self._prior(s, q),
                                  defect=defect)

    def _residual(self, y, q, order):
        return self.rows.factor[order] * self.rows.raw(self.problem, y, q, order)

    def linearize(self, s, q) -> ShootingLinearization:
        problem = self.problem
        sol = self._integrate(s, q, sensitivities=True)
        self._budget_from(sol)
        self.last_solution = sol
        self._last_point = (np.array(s, dtype=float), np.array(q, dtype=float))
        t, k = self.residual_times(q)
        order = np.argsort(k, kind="stable")
        t, k = t[order], k[order]
        y, hx, hp, dydt = sol.outputs(t, k, sensitivities=True, time_derivative=True)
        r = self._residual(y, q, order)
        cols = np.arange(len(order))
        rows = self.rows.model_output[order]
        factor = self.rows.factor[order]
        dr_ds = (hx[rows, :, cols] * factor[:, None])
        nq, npf = problem.nq, len(problem.free_params)
        dr_dq = np.zeros((len(order), nq))
        if npf:
            dr_dq[:, :npf] = hp[rows, :, cols] * factor[:, None]
        outputs = self.rows.output[order]
        for output, column in problem.delay_column.items():
            mask = outputs == output
            dr_dq[mask, column] = dydt[rows[mask], cols[mask]] * factor[mask]
        for output, column in problem.offset_column.items():
            mask = outputs == output
            dr_dq[mask, column] = -factor[mask]

        m, nx = self.n_intervals, problem.model.n_states
        G = np.moveaxis(sol.Gx_end, 2, 0)
        P = np.zeros((m, nx, nq))
        if npf:
            P[:, :, :npf] = np.moveaxis(sol.Gp_end, 2, 0)
        if not (np.isfinite(dr_ds).all() and np.isfinite(dr_dq).all()
                and np.isfinite(G).all() and np.isfinite(P).all()):
            # a trial point like any the integrator cannot handle: the search shortens the step
            raise self._not_finite(sol, q, r, t, k, order)
        prior_ds0, prior_dq = self._prior_jacobians()
        return ShootingLinearization(
            residuals=self._split(r, k), prior=self._prior(s, q), defect=sol.x_end.T - s[1:],
            dr_ds=self._split(dr_ds, k), dr_dq=self._split(dr_dq, k), G=G, P=P,
            prior_ds0=prior_ds0, prior_dq=prior_dq,
            noise_scale=self._split(self.rows.weight[order], k) if self.weighted else None)

    def _not_finite(self, sol, q, r, t, k, order) -> NotFiniteHere:
        """The error of a linearization that is not finite: the first output
        that is not, by name, time and values there, else the sensitivities."""
        bad = np.flatnonzero(~np.isfinite(r))
        if not bad.size:
            return NotFiniteHere("the sensitivities of the model are not finite here")
        i = int(bad[0])
        problem, model = self.problem, self.problem.model
        name = model.outputs[int(self.rows.model_output[order][i])]
        x = sol.states(t[i:i + 1], k[i:i + 1], sensitivities=False)[:, 0]
        u = problem.control(t[i:i + 1])[:, 0] if problem.control is not None else None
        return NotFiniteHere(
            f"{interval_name(problem.nodes, int(k[i]))} at t = {t[i]:.17g}: output() of "
            f"{model_origin(model)} is not finite in {name}, so its residuals cannot be "
            f"formed; check the model's output() there"
            + point_context(model, float(t[i]), x, problem.params(q), u))

    def objective_noise(self, s, q, lin: ShootingEvaluation) -> float:
        """The integration error η of ½‖r‖² at (s, q) (:mod:`qfit.fit.termination`):
        the residuals integrated again with tighter tolerances against ``lin``'s.
        0 if that integration fails (no noise floor is claimed then)."""
        if self._precise is None:
            self._precise = type(self)(self.problem,
                                     rtol=max(self.rtol / NOISE_TIGHTENING, TIGHTEST_TOL),
                                     atol=max(self.atol / NOISE_TIGHTENING, TIGHTEST_TOL))
        try:
            precise = self._precise.evaluate(s, q).residual_vector()
        except IntegrationError:
            return 0.0
        r = lin.residual_vector()
        change = precise - r
        if not np.isfinite(change).all():
            return 0.0
        random_signs = float(np.linalg.norm(r) * np.linalg.norm(change)) / np.sqrt(max(r.size, 1))
        first_order = max(abs(float(r @ change)), random_signs)
        return first_order + 0.5 * float(change @ change)

    # -- the continuous trajectory at the solution ------------------------------------
    def continuous_solution(self, s0, q):
        """One trajectory from ``s0`` over the whole horizon (single shooting) at
        the fit's tolerances, as a solution whose every interval is that
        trajectory.  Raises IntegrationError."""
        sol = simulate_horizon(self.problem, s0, self.problem.params(q), rtol=self.rtol,
                               atol=self.atol)
        return _WholeHorizon(sol)

    def continuous_objective(self, solution, s, q) -> float:
        """½‖r‖² (priors included) of the residuals along ``solution``."""
        t, k = self.residual_times(q)
        r = self._residual(solution.outputs(t, k), q, np.arange(len(t))) if len(t) else t
        prior = self._prior(s, q)
        return 0.5 * float(r @ r + prior @ prior)

    # -- the residuals at the solution ------------------------------------------------
    def output_residuals(self, s, q) -> tuple[OutputResiduals, ...]:
        """The residuals of every output with data at (s, q), computed by the
        objective's own rows (:class:`ResidualRows`): the used outputs'
        weighted residuals are the fit's r."""
        problem = self.problem
        rows = ResidualRows(problem.residual_sets)
        t, k = rows.times(problem, q)
        order = np.arange(len(t))
        y = self.solution_at(s, q).outputs(t, k) if len(t) else np.zeros((0, 0))
        raw = rows.raw(problem, y, q, order) if len(t) else t
        weighted = rows.factor * raw
        out, start = [], 0
        for rs in problem.residual_sets:
            piece = slice(start, start + len(rs.tau))
            start = piece.stop
            row = problem.project.outputs[rs.output]
            out.append(OutputResiduals(output=rs.output, name=row.name, unit=row.unit,
                                       used=rs.used,
                                       sample_rate=_sample_rate(problem.bound.outputs[rs.output]),
                                       time=t[piece], raw=raw[piece], weighted=weighted[piece]))
        return tuple(out)


class _WholeHorizon:
    """A single-shooting solution read like a multiple-shooting one: every
    interval index means the one trajectory."""

    def __init__(self, solution):
        self.solution = solution

    def outputs(self, t, k, **options):
        return self.solution.outputs(t, np.zeros(len(t), np.int64), **options)

    def states(self, t, k, **options):
        return self.solution.states(t, np.zeros(len(t), np.int64), **options)


class ResidualRows:
    """The residual rows of some outputs concatenated: where (tau + d) and
    how (z - xi - o) a residual is formed, in one place for the objective,
    its Jacobian and the reported residuals."""

    def __init__(self, sets):
        def joined(values, dtype=float):
            return np.concatenate(values) if values else np.zeros(0, dtype)

        self.output = joined([np.full(len(r.tau), r.output, np.int64) for r in sets], np.int64)
        self.model_output = joined([np.full(len(r.tau), r.model_output, np.int64) for r in sets],
                                   np.int64)
        self.tau = joined([r.tau for r in sets])
        self.observed = joined([r.observed for r in sets])
        self.factor = joined([r.factor for r in sets])
        self.weight = joined([r.weight for r in sets])

    def times(self, problem: Problem, q):
        """Model times tau + d (clipped to the horizon) and their intervals."""
        nodes = problem.nodes
        t = np.clip(self.tau + problem.delay_values(q)[self.output], nodes[0], nodes[-1])
        return t, interval_of(nodes, t)

    def raw(self, problem: Problem, y, q, order):
        """z - xi - o of the rows ``order``, from the model outputs ``y`` at
        their times (column j of y belongs to row order[j])."""
        z = y[self.model_output[order], np.arange(len(order))]
        offsets = problem.offset_values(q)[self.output[order]]
        return z - self.observed[order] - offsets


def _sample_rate(series) -> float:
    """Samples per second: 1 / sample time, or 1 / the median interval of
    a channel with its own times (NaN for a single sample)."""
    spacing = series.spacing
    return 1.0 / spacing if spacing > 0 else float("nan")
