r"""Termination of the Gauss–Newton iteration: the KKT measure.

.. math::

    \kappa = |r^\top J\Delta_\text{GN}| + \|D_s^{-1} c\|_\infty ,

the predicted change of :math:`\tfrac12\|r\|^2` along the full Gauss–Newton
step (without the Levenberg term) plus the scaled infeasibility; converged
when :math:`\kappa \le` ``tol``.  Why this measure: :mod:`qfit.fit.gauss_newton`.
The merit line search also compares it between points (natural
monotonicity), so another criterion replaces this class only.
"""

from __future__ import annotations

import numpy as np

from qfit.fit.condensing import ShootingLinearization
from qfit.fit.descent import Step


class KKTMeasure:
    """κ at a point from its linearization and its descent step."""

    def __init__(self, scale_s: np.ndarray, tol: float):
        self.scale_s = np.asarray(scale_s, dtype=float)
        self.tol = tol

    def measure(self, lin: ShootingLinearization, step: Step) -> float:
        d = np.asarray(lin.defect, dtype=float)
        infeasibility = float(np.max(np.abs(d / self.scale_s[None, :]))) if d.size else 0.0
        return abs(step.gn_slope) + infeasibility

    def converged(self, measure: float) -> bool:
        return measure <= self.tol
