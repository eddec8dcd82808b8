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

import math

import numpy as np

from qfit.errors import IntegrationError
from qfit.fit.condensing import ShootingEvaluation, ShootingLinearization
from qfit.fit.problem import Problem


#: relative tolerance of the forward simulation that makes the starting nodes: they
#: are a guess, which the first iteration's integration at the fit's
#: tolerance replaces; a defect of ~1e-6 at the start is far below the error
#: of the initial parameters (the demo's start simulation: 6.5 s at 1e-8,
#: 5 s at rtol 1e-6 with atol 1e-8, the same 7 iterations)
INITIAL_TOL = 1e-6


class Shooting:
    """The evaluate/linearize callbacks of the Gauss–Newton solver for a Problem."""

    def __init__(self, problem: Problem, rtol: float = 1e-8, atol: float | None = None):
        self.problem = problem
        self.rtol = rtol
        self.atol = rtol if atol is None else atol
        model = problem.model
        self.n_intervals = len(problem.nodes) - 1
        sets = problem.residual_sets
        self.res_output = np.concatenate([np.full(len(r.tau), r.output, dtype=np.int64)
                                          for r in sets]) if sets else np.zeros(0, np.int64)
        self.res_model_output = np.concatenate([np.full(len(r.tau), r.model_output, np.int64)
                                                for r in sets]) if sets else np.zeros(0, np.int64)
        self.res_tau = np.concatenate([r.tau for r in sets]) if sets else np.zeros(0)
        self.res_observed = np.concatenate([r.observed for r in sets]) if sets else np.zeros(0)
        self.res_factor = np.concatenate([r.factor for r in sets]) if sets else np.zeros(0)
        self.res_weight = np.concatenate([r.weight for r in sets]) if sets else np.zeros(0)
        self.weighted = bool(np.any(self.res_weight != 1.0))
        self.n_outputs_model = model.n_outputs
        prior_rows = [i for i, u in enumerate(problem.unknowns) if math.isfinite(u.sigma)]
        self.prior_index = np.array(prior_rows, dtype=np.int64)
        self.prior_init = np.array([problem.unknowns[i].init for i in prior_rows])
        self.prior_sigma = np.array([problem.unknowns[i].sigma for i in prior_rows])
        self.last_solution = None
        self._last_point = None

    # -- integration ----------------------------------------------------------
    def _integrate(self, s, q, sensitivities: bool):
        from qfit.integrate import integrate

        problem = self.problem
        nodes = problem.nodes
        p = problem.params(q)
        m = self.n_intervals
        return integrate(problem.model, nodes[:-1], nodes[1:], np.ascontiguousarray(s[:-1].T),
                         np.repeat(p[:, None], m, axis=1), control=problem.control,
                         rtol=self.rtol, atol=self.atol, sensitivities=sensitivities,
                         sens_params=problem.free_params if sensitivities else None)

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
        delays = self.problem.delay_values(q)
        t = self.res_tau + delays[self.res_output]
        nodes = self.problem.nodes
        t = np.clip(t, nodes[0], nodes[-1])
        k = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, self.n_intervals - 1)
        return t, k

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
        cols = np.arange(len(order))
        z = y[self.res_model_output[order], cols]
        offsets = self.problem.offset_values(q)[self.res_output[order]]
        return self.res_factor[order] * (z - self.res_observed[order] - offsets)

    def linearize(self, s, q) -> ShootingLinearization:
        problem = self.problem
        sol = self._integrate(s, q, sensitivities=True)
        self.last_solution = sol
        self._last_point = (np.array(s, dtype=float), np.array(q, dtype=float))
        t, k = self.residual_times(q)
        order = np.argsort(k, kind="stable")
        t, k = t[order], k[order]
        y, hx, hp, dydt = sol.outputs(t, k, sensitivities=True, time_derivative=True)
        r = self._residual(y, q, order)
        cols = np.arange(len(order))
        rows = self.res_model_output[order]
        factor = self.res_factor[order]
        dr_ds = (hx[rows, :, cols] * factor[:, None])
        nq, npf = problem.nq, len(problem.free_params)
        dr_dq = np.zeros((len(order), nq))
        if npf:
            dr_dq[:, :npf] = hp[rows, :, cols] * factor[:, None]
        outputs = self.res_output[order]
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
        n0 = problem.n_s0_free
        prior_y = np.zeros((len(self.prior_index), n0 + nq))
        prior_y[np.arange(len(self.prior_index)), self.prior_index] = 1.0 / self.prior_sigma
        prior_ds0 = np.zeros((len(self.prior_index), nx))
        prior_ds0[:, np.flatnonzero(problem.s0_free)] = prior_y[:, :n0]
        return ShootingLinearization(
            residuals=self._split(r, k), prior=self._prior(s, q), defect=sol.x_end.T - s[1:],
            dr_ds=self._split(dr_ds, k), dr_dq=self._split(dr_dq, k), G=G, P=P,
            prior_ds0=prior_ds0, prior_dq=prior_y[:, n0:],
            noise_scale=self._split(self.res_weight[order], k) if self.weighted else None)

    # -- starting nodes -----------------------------------------------------------
    def initial_nodes(self, q) -> np.ndarray:
        """Nodes from a forward simulation with the initial guesses: one
        trajectory over the whole horizon, read at the node times; if that
        fails, interval by interval, where an interval that cannot be
        integrated restarts the next node from the previous node's values.
        Relative tolerance :data:`INITIAL_TOL` (or the fit's, if looser),
        absolute tolerance the fit's."""
        from qfit.integrate import integrate

        problem = self.problem
        nodes = problem.nodes
        p = problem.params(q)[:, None]
        # only the relative tolerance is loosened: the absolute one keeps
        # small states (a user's -t for states of size 1e-6) accurate
        rtol, atol = max(self.rtol, INITIAL_TOL), self.atol
        s = np.empty((len(nodes), problem.model.n_states))
        s[0] = problem.s0_init
        try:
            sol = integrate(problem.model, nodes[:1], nodes[-1:], s[0][:, None], p,
                            control=problem.control, rtol=rtol, atol=atol,
                            max_steps=100_000 * self.n_intervals)
            s[1:-1] = sol.states(nodes[1:-1], np.zeros(len(nodes) - 2, dtype=np.int64)).T
            s[-1] = sol.x_end[:, 0]
            if np.isfinite(s).all():
                return s
        except IntegrationError:
            pass
        sign = None
        for k in range(self.n_intervals):
            try:
                sol = integrate(problem.model, nodes[k:k + 1], nodes[k + 1:k + 2], s[k][:, None],
                                p, control=problem.control, sign0=sign, rtol=rtol, atol=atol,
                                dense=False)
                s[k + 1] = sol.x_end[:, 0]
                sign = sol.sign_end if problem.model.n_switches else None
            except IntegrationError:
                s[k + 1] = s[k]
                sign = None
        return s
