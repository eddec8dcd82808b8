r"""The search of the Gauss–Newton iteration as an adaptive Levenberg–Marquardt
method on the exact L1 merit function.

At an iterate :math:`x` the trial step :math:`\Delta(\lambda)` solves the
condensed subproblem (3.23) with the Levenberg term
:math:`\lambda\|\Delta\tilde y\|^2` of (3.30) in scaled variables
(:meth:`qfit.fit.descent.GaussNewtonDescent.damped`); the interior nodes
follow from the linearized matching conditions, so the step satisfies
:math:`c + C\Delta = 0`.  With the merit function of the line search,
:math:`\varphi_\mu = \tfrac12\|r\|^2 + \mu\|D_s^{-1}c\|_1`, and its model
:math:`m_\mu(\Delta) = \tfrac12\|r + J\Delta\|^2` (the linearized defects
vanish), the trial is judged by the gain ratio

.. math::

    \rho = \frac{\varphi_\mu(x) - \varphi_\mu(x + \Delta)}
                {\varphi_\mu(x) - m_\mu(\Delta)},\qquad
    \varphi_\mu(x) - m_\mu(\Delta) = -r^\top J\Delta - \tfrac12\|J\Delta\|^2
    + \mu\|D_s^{-1}c\|_1 > 0 .

The penalty weight :math:`\mu` follows the Nocedal–Wright rule of the line
search for the trial step, so the predicted decrease is positive.  A trial
with :math:`\rho \ge 10^{-4}` is accepted; near the solution of a
large-residual problem, where the decrease is lost in rounding, the
undamped step is also accepted when the termination measure contracts
(natural monotonicity, as in the line search).

:math:`\lambda` is adapted as by Nielsen (1999): after an accepted step
:math:`\lambda \leftarrow \lambda\max(\tfrac13, 1 - (2\rho - 1)^3)`,
:math:`\nu \leftarrow 2`; after a rejected one (also a trial the integrator
cannot handle, or one whose sensitivities are not finite)
:math:`\lambda \leftarrow \nu\lambda`, :math:`\nu \leftarrow 2\nu`.  It is
measured in units of :math:`d = \max_j \|R_{:,j}\|^2`, the largest diagonal
entry of the condensed Gauss–Newton matrix, so that the iteration does not
change when all sigmas are scaled.  It starts at 0, a pure Gauss–Newton
step, and the first rejection sets it to :data:`FIRST_DAMPING` :math:`d`;
it returns to 0 when it falls below :data:`NO_DAMPING` :math:`d`, so that
the local convergence is that of Gauss–Newton.  The search fails after
:data:`MAX_REJECTIONS` rejections in a row.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import IntegrationError
from qfit.fit.descent import GaussNewtonDescent, Iterate, Step
from qfit.fit.linesearch import SearchOutcome, scaled_l1

_ACCEPT = 1e-4
_PENALTY_RHO = 0.5
_ROUNDING_SLACK = 1e-12
_CONTRACTION = 0.9
FIRST_DAMPING = 1e-3
NO_DAMPING = 1e-10
MAX_REJECTIONS = 30


class LevenbergMarquardtSearch:
    """Adaptive Levenberg–Marquardt steps on φ_μ (module doc); the same
    interface as :class:`qfit.fit.linesearch.MeritLineSearch`."""

    def __init__(self, evaluate, linearize, descent: GaussNewtonDescent, examine, scale_s):
        self.evaluate, self.linearize = evaluate, linearize
        self.descent, self.examine = descent, examine
        self.scale_s = scale_s
        self.mu = 0.0
        self.damping = 0.0          # λ / d
        self._growth = 2.0          # ν
        self._first_trial_accepted = True
        self.relaxed_steps = 0      # the line search's watchdog counters; none here
        self.watchdog_returns = 0

    def step(self, here: Iterate, last_iteration: bool = False) -> SearchOutcome:
        unit = _damping_unit(here.step)
        failures = trials = 0
        while trials < MAX_REJECTIONS:
            trials += 1
            step = here.step if self.damping == 0.0 else \
                self.descent.damped(here, self.damping * unit)
            merit, predicted, c1 = self._merit(here, step)
            optimistic = trials == 1 and self._first_trial_accepted
            try:
                point, gain = self._try(here, step, merit, predicted, optimistic)
            except IntegrationError:
                failures += 1
                point, gain = None, -np.inf
            if point is not None:
                self._accepted(gain, trials == 1)
                return SearchOutcome(point, True, _length(step, here.step), failures, trials)
            self._rejected()
        return SearchOutcome(here, False, 0.0, failures, trials)

    def _merit(self, here: Iterate, step: Step):
        """φ_μ at ``here`` and the decrease its model predicts along ``step``,
        after raising μ as the step requires (N&W 18.36)."""
        c1 = scaled_l1(here.lin.defect, self.scale_s)
        model_change = step.slope + 0.5 * step.curvature
        if c1 > 0.0:
            mu_required = model_change / ((1.0 - _PENALTY_RHO) * c1)
            if self.mu < mu_required:
                self.mu = 1.5 * mu_required
        return here.lin.objective() + self.mu * c1, self.mu * c1 - model_change, c1

    def _try(self, here: Iterate, step: Step, merit: float, predicted: float,
             optimistic: bool):
        """The next iterate if the trial along ``step`` is accepted, else None;
        and the gain ratio.  Raises IntegrationError."""
        s, q = self.descent.trial_point(here, 1.0, step)
        evaluation = (self.linearize if optimistic else self.evaluate)(s, q)
        trial = evaluation.objective() + self.mu * scaled_l1(evaluation.defect, self.scale_s)
        if not np.isfinite(trial):
            return None, -np.inf
        gain = (merit - trial) / predicted if predicted > 0.0 else -np.inf
        if gain >= _ACCEPT and trial < merit:
            return self.examine(s, q, self._linearized(evaluation, s, q)), gain
        if step is here.step and trial <= merit + _ROUNDING_SLACK * abs(merit):
            # the decrease is lost in rounding: accept if the step contracts
            successor = self.examine(s, q, self._linearized(evaluation, s, q))
            if successor.measure.value <= _CONTRACTION * here.measure.value:
                return successor, 1.0
        return None, gain

    def _linearized(self, evaluation, s, q):
        from qfit.fit.condensing import ShootingLinearization

        if isinstance(evaluation, ShootingLinearization):
            return evaluation
        return self.linearize(s, q)

    def _accepted(self, gain: float, first_trial: bool) -> None:
        self._first_trial_accepted = first_trial
        self._growth = 2.0
        if self.damping > 0.0:
            self.damping *= max(1.0 / 3.0, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3)
            if self.damping < NO_DAMPING:
                self.damping = 0.0

    def _rejected(self) -> None:
        self._first_trial_accepted = False
        if self.damping == 0.0:
            self.damping = FIRST_DAMPING
        else:
            self.damping *= self._growth
            self._growth *= 2.0


def _damping_unit(step: Step) -> float:
    """d = the largest squared column norm of the condensed R (module doc)."""
    R = step.condensed.R
    if R.size == 0:
        return 1.0
    d = float(np.max(np.sum(R * R, axis=0)))
    return d if d > 0.0 and np.isfinite(d) else 1.0


def _length(step: Step, undamped: Step) -> float:
    """The step's scaled max-norm relative to the Gauss–Newton step's (1 undamped)."""
    if step is undamped or undamped.step_norm == 0.0:
        return 1.0
    return min(step.step_norm / undamped.step_norm, 1.0)
