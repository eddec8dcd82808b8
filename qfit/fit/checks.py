r"""Checks of a finished fit: the continuous trajectory, and warnings on fits
that converged but look wrong.

The continuous trajectory
-------------------------
Multiple shooting (6.2) reaches a solution whose trajectory is continuous
only to the accuracy with which the matching conditions hold.  After the
last iteration the whole horizon is integrated once from the estimated
initial state :math:`s_0` with the estimated parameters (single shooting,
switches included, the fit's tolerances), and its objective
:math:`\varphi_c = \tfrac12\|r_c\|^2` is compared with the multiple-shooting
objective :math:`\varphi`.  The difference allowed is

.. math::

    |\varphi_c - \varphi| \le \max(\text{tol}\cdot\hat s^2,\ 10\,\eta,\
    10^{-10}\varphi),

with ``tol`` the convergence tolerance (:mod:`qfit.fit.termination`: a
change of the objective by :math:`\text{tol}\,\hat s^2` moves the estimate
by about :math:`\sqrt{2\,\text{tol}}` standard deviations), :math:`\hat s^2`
the variance factor and :math:`\eta` the integration error of the objective.
A larger difference means the trajectory the estimates describe is not the
one that was fitted: the matching conditions were left open, or the model
amplifies the integration error over the horizon so much that its solution
from :math:`s_0` is not reproducible.

Warnings
--------
A fit may converge to a point that is not a good estimate.  It warns when

* the goodness of fit :math:`Q` (5.16) is below :data:`MIN_Q`,
* the variance factor (5.28) is outside :data:`VARIANCE_FACTOR_RANGE`
  (the sigmas, or the model, are off by more than a factor of about 3),
* a free unknown ends at a bound it did not start at,
* the data do not determine some directions (non-identifiable unknowns),
* the continuous-trajectory check fails, or the continuous trajectory cannot
  be integrated,
* the integration error :math:`\eta` of the objective exceeds
  :data:`MAX_NOISE` :math:`\hat s^2`: a change of the estimate by
  :math:`\sqrt{2\eta/\hat s^2}` standard deviations is then hidden in it, so the
  integrator's tolerance, not the data, limits the estimate.

The warnings go to the console and into the result files; they do not change
the exit status unless ``--strict`` is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MIN_Q = 1e-3
VARIANCE_FACTOR_RANGE = (0.1, 10.0)
MAX_NOISE = 0.1      # η / ŝ²: the estimate is then uncertain to ~0.45 standard deviations


@dataclass(frozen=True)
class ContinuityCheck:
    """The continuous trajectory's objective against the fit's."""

    objective: float               # φ of the multiple-shooting solution
    continuous: float              # φ_c, NaN if the integration failed
    allowed: float                 # the largest difference allowed
    failure: str = ""              # the integrator's message when it failed

    @classmethod
    def of(cls, objective: float, continuous: float, tol: float, variance: float,
           noise: float | None) -> ContinuityCheck:
        allowed = max(tol * variance, 10.0 * (noise or 0.0), 1e-10 * abs(objective))
        return cls(objective, continuous, allowed)

    @property
    def holds(self) -> bool:
        return math.isfinite(self.continuous) and \
            abs(self.continuous - self.objective) <= self.allowed

    def warning(self) -> str | None:
        if self.failure:
            return ("the continuous trajectory from the estimated initial state could not "
                    f"be integrated ({self.failure}); the .plot shows the multiple-shooting "
                    "trajectory")
        if self.holds:
            return None
        return (f"the continuous trajectory from the estimated initial state has objective "
                f"{self.continuous:.10g}, not {self.objective:.10g} (difference "
                f"{abs(self.continuous - self.objective):.3g}, allowed {self.allowed:.3g}): "
                "the matching conditions are not closed to the integrator's accuracy, or the "
                "model's solution is too sensitive to its initial state to be reproduced")


def fit_warnings(unknowns, variance_factor: float | None, goodness_of_fit: float | None,
                 null_directions, continuity: ContinuityCheck | None,
                 noise: float | None = None) -> tuple[str, ...]:
    """The warnings of a fit (module doc), in a fixed order; ``noise`` is
    η / ŝ² (None when it was not estimated)."""
    out = []
    if goodness_of_fit is not None and goodness_of_fit < MIN_Q:
        out.append(f"goodness of fit Q = {goodness_of_fit:.3g} < {MIN_Q:g}: the residuals are "
                   "larger than the sigmas explain (a model error, or sigmas too small)")
    low, high = VARIANCE_FACTOR_RANGE
    if variance_factor is not None and not low <= variance_factor <= high:
        out.append(f"variance factor {variance_factor:.4g} outside [{low:g}, {high:g}]: the "
                   "sigmas do not describe the residuals (the standard deviations are scaled "
                   "by it)")
    for u in unknowns:
        if u.fixed or not u.at_bound:
            continue
        bound = u.lower if u.value <= u.lower else u.upper
        if u.init != bound:
            side = "lower" if bound == u.lower else "upper"
            out.append(f"{u.label} ended at its {side} bound {bound:g}, which it did not start "
                       "at: the optimum may lie beyond it, or the fit went astray")
    for names in null_directions:
        out.append(f"not identifiable from the data together: {', '.join(names)}")
    if continuity is not None:
        text = continuity.warning()
        if text:
            out.append(text)
    if noise is not None and noise > MAX_NOISE:
        out.append(f"the integration error of the objective hides changes of the estimate up "
                   f"to {math.sqrt(2.0 * noise):.2g} standard deviations: tighten -t")
    return tuple(out)
