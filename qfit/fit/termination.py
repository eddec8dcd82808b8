r"""Termination of the Gauss–Newton iteration, in units that do not depend on
how the sigmas are scaled.

Stationarity
------------
At an iterate with residuals :math:`r`, Jacobian :math:`J` and Gauss–Newton
step :math:`\Delta` (the full step of the linearized subproblem (3.23),
without the Levenberg term),

.. math::

    \sigma = \frac{|r^\top J\Delta|}{\hat s^2},\qquad
    \hat s^2 = \frac{\|r\|^2}{\max(n_r - n_y, 1)} .

:math:`\hat s^2` is the variance factor (5.28) at the iterate, and
:math:`\hat s^2 (J^\top J)^{-1}` the covariance that the statistics report
(with the matching conditions condensed).  Because :math:`\Delta` minimizes
:math:`\|r + J\Delta\|^2` over a box that contains 0,
:math:`|r^\top J\Delta| \ge \tfrac12\|J\Delta\|^2`, so :math:`\sigma \le`
``tol`` means the next step would move the estimate by less than
:math:`\sqrt{2\,\text{tol}}` of its standard deviations (1.4e-3 at the
default 1e-6).  Multiplying every sigma (the priors' included) by a
constant multiplies :math:`r^\top J\Delta` and :math:`\hat s^2` by the same
factor and leaves :math:`\Delta` unchanged: :math:`\sigma` is invariant.  It
vanishes exactly at the KKT points of the bounded problem.

Feasibility
-----------
Converged also means the trajectory is continuous to the integrator's
accuracy: every matching condition (6.2) satisfies

.. math::

    |c_{k,i}| \le \text{rtol}\,|s_{k+1,i}| + \text{atol},

the error the integrator is asked to keep per step.  This does not depend on
the user's scales either.  The measure is the larger of
:math:`\sigma/\text{tol}` and the largest ratio :math:`|c|/(\text{rtol}|s| +
\text{atol})`; converged when it is at most 1.

A step below rounding
---------------------
On exact (noise-free) data :math:`\hat s^2` vanishes with the residuals and
:math:`\sigma` stays of order :math:`n_r` however close the iterate is.  So
an iterate is also converged when it is feasible and the Gauss–Newton step
changes no unknown by more than :data:`NEGLIGIBLE_STEP` relative to
:math:`\max(|y_i|, \text{scale}_i)`: no further digit of the estimate would
change.  Sigmas do not enter this test either.

The noise floor
---------------
The objective is computed by an adaptive integrator, so it carries an error
of its own.  When the remaining predicted decrease :math:`|r^\top J\Delta|`
is below that error, no line search can find a decrease and more iterations
only follow the noise.  The error is estimated by integrating once more with
tolerances 100 times tighter: with :math:`\delta r` the change of the
residuals,

.. math::

    \eta = \max\bigl(|r^\top\delta r|,\ \|r\|\,\|\delta r\|/\sqrt{n_r}\bigr)
           + \tfrac12\|\delta r\|^2 ,

the first-order change of :math:`\tfrac12\|r\|^2` and, in case that cancels
by chance, its size for residual errors of random sign.  A feasible iterate
whose predicted decrease is at most :math:`\eta` has *converged to the
integrator's accuracy* (status ``CONVERGED_AT_NOISE``).  The estimate costs
one integration without sensitivities; it is made once, at the first iterate
near the solution (:math:`\sigma \le 10^{-2}`: the step is within about 0.14
standard deviations), whose neighbours share its integration error, and again
where a line search fails, where a decrease up to :math:`10\eta` counts as
lost in the noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from qfit.fit.condensing import ShootingLinearization
from qfit.fit.descent import Iterate, Step
from qfit.fit.status import FitStatus

#: a Gauss-Newton step this small (relative to the unknowns) changes no digit that matters
NEGLIGIBLE_STEP = 1e-10
#: the noise floor is recognised only where the step is within ~0.14 standard deviations
NEAR_SOLUTION = 1e-2
#: after a failed line search, a predicted decrease up to this many times the
#: noise estimate counts as lost in the noise
FAILED_SEARCH_NOISE = 10.0


@dataclass(frozen=True)
class Measure:
    """The termination measure of one iterate (module doc)."""

    stationarity: float     # sigma = |r'JΔ| / s²
    infeasibility: float    # max |c| / (rtol |s| + atol)
    slope: float            # |r'JΔ|, the predicted decrease
    variance: float         # s², the variance factor at the iterate
    relative_step: float    # max |Δy_i| / max(|y_i|, scale_i)
    value: float            # max(sigma / tol, infeasibility): converged when <= 1


class Termination:
    """Measures iterates and decides when the iteration has converged.

    ``noise(s, q, lin)`` returns the integration error η of the objective at
    a point (module doc); without it the noise floor is never recognised.
    """

    def __init__(self, tol: float, rtol: float, atol: float, scale_y: np.ndarray,
                 noise: Callable[[np.ndarray, np.ndarray, ShootingLinearization], float]
                 | None = None):
        self.tol, self.rtol, self.atol = tol, rtol, atol
        self.scale_y = np.asarray(scale_y, dtype=float)
        self.noise = noise
        self.noise_level: float | None = None    # the last estimate of η
        self._noise_point: Iterate | None = None  # where it was made

    def measure(self, s: np.ndarray, y: np.ndarray, lin: ShootingLinearization,
                step: Step) -> Measure:
        """The measure at nodes ``s`` with bounded unknowns ``y``."""
        r = lin.residual_vector()
        dof = max(r.size - step.dy.size, 1)
        variance = float(r @ r) / dof
        slope = abs(step.gn_slope)
        stationarity = slope / variance if variance > 0.0 else 0.0
        defect = np.asarray(lin.defect, dtype=float)
        if defect.size:
            allowed = self.rtol * np.abs(s[1:]) + self.atol
            infeasibility = float(np.max(np.abs(defect) / allowed))
        else:
            infeasibility = 0.0
        change = np.abs(step.gn_dy) * self.scale_y
        relative_step = float(np.max(change / np.maximum(np.abs(y), self.scale_y),
                                     initial=0.0))
        return Measure(stationarity, infeasibility, slope, variance, relative_step,
                       max(stationarity / self.tol, infeasibility))

    def verdict(self, here: Iterate) -> FitStatus | None:
        """CONVERGED, CONVERGED_AT_NOISE, or None to go on."""
        m = here.measure
        if m.value <= 1.0 or (m.infeasibility <= 1.0 and m.relative_step <= NEGLIGIBLE_STEP):
            return FitStatus.CONVERGED
        if m.infeasibility <= 1.0 and m.stationarity <= NEAR_SOLUTION \
                and m.slope <= self._noise_near(here):
            return FitStatus.CONVERGED_AT_NOISE
        return None

    def after_failed_search(self, here: Iterate) -> FitStatus:
        """The status when no step length was accepted from ``here``."""
        m = here.measure
        if m.infeasibility <= 1.0 and m.slope <= FAILED_SEARCH_NOISE * self._noise_at(here):
            return FitStatus.CONVERGED_AT_NOISE
        return FitStatus.LINE_SEARCH_FAILED

    def _noise_near(self, here: Iterate) -> float:
        """η, estimated at ``here`` unless an estimate was made before."""
        if self.noise_level is None:
            return self._noise_at(here)
        return self.noise_level

    def _noise_at(self, here: Iterate) -> float:
        """η at ``here``, estimated once per point (0 without a noise callback)."""
        if self.noise is None:
            return 0.0
        if self._noise_point is not here:
            self.noise_level = float(self.noise(here.s, here.q, here.lin))
            self._noise_point = here
        return self.noise_level
