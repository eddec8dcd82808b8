"""Step-size control, separate from the stepper (diffrax style).

Error norm (seed Sec. 4.2.3): the scaled maximum norm

    err = max_i |est_i| / (atol + rtol * max(|y_i^(k)|, |y_i^(k+1)|)),

where est is the embedded difference h sum_j (c5_j - c4_j) k_j (eq. 4.14).
A step is accepted when err <= 1 (eq. 4.15 with TOL folded into the scale).

New step (Algorithm 4.2, "adjust step size"):

    h_new = h * clip(safety * err**(-1/5), factor_min, factor_max).

The exponent is 1/5 because est is the local error of the embedded 4th-order
solution, O(h^5); for the implicit method (:mod:`qfit.integrate.rodas`,
embedded order 2, est = O(h^3)) it is 1/3 (:meth:`StepSizeController.for_order`).  After a rejection the step is not allowed to grow.
Only the nominal trajectory of a group is controlled; its sensitivity
directions follow its steps (internal numerical differentiation, seed 4.4.2).

Work limit (:func:`step_limit`).  At the tolerance tol = min(rtol, atol) the
error control takes steps h ~ tol^(1/5) / L, L the solution's rate of change,
so the step count of a trajectory grows like tol^(-1/5).  A trajectory over
one shooting interval may take

    max_steps = max(ceil(100,000 (1e-8 / tol)^(1/5)), 20,000)    (tol >= 1e-14)

steps (100,000 at 1e-8, 1.58 million at 1e-14, 39,811 at 1e-6, 20,000 from
3.1e-5 up: steps held by stability rather than by the tolerance do not get
fewer with a looser one), plus KINK_STEPS per kink of the controls inside
its interval (every kink ends a step); a trajectory over m intervals may
take m times as many.  The problems of the test suite and of the benchmarks
take at most about 1 % of it; a trajectory that needs more is stiff,
blows up or goes round a limit cycle far faster than its interval, and
:mod:`qfit.integrate.failure` stops the stiff ones sooner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


#: the step limit at the reference tolerance REFERENCE_TOL, and its least value (module doc)
STEPS_AT_REFERENCE = 100_000
REFERENCE_TOL = 1e-8
FEWEST_STEPS = 20_000
#: the tightest tolerance the limit's formula takes (qfit's -t range starts there)
TIGHTEST_TOL = 1e-14
#: extra steps per kink of the controls inside a trajectory's interval
KINK_STEPS = 4


def step_limit(rtol: float, atol: float | None = None, intervals: int = 1) -> int:
    """max_steps of a trajectory over ``intervals`` shooting intervals at the
    tolerances rtol, atol (module doc), without the kinks of the controls."""
    tol = max(rtol if atol is None else min(rtol, atol), TIGHTEST_TOL)
    steps = math.ceil(STEPS_AT_REFERENCE * (REFERENCE_TOL / tol) ** 0.2)
    return intervals * max(steps, FEWEST_STEPS)


def scaled_error_norm(est, y_old, y_new, rtol, atol) -> np.ndarray:
    """err (N,) from est, y_old, y_new of shape (n_states, N)."""
    if est.shape[0] == 0:
        return np.zeros(est.shape[1])
    scale = np.abs(y_old)
    np.maximum(scale, np.abs(y_new), out=scale)
    scale *= rtol
    scale += atol
    q = np.abs(est)
    q /= scale
    return q.max(axis=0)


@dataclass(frozen=True)
class StepSizeController:
    """Elementary (integral) controller of Algorithm 4.2."""

    safety: float = 0.9
    factor_min: float = 0.2
    factor_max: float = 5.0
    exponent: float = 1.0 / 5.0

    def for_order(self, order_low: int) -> "StepSizeController":
        """This controller for an error estimate of order ``order_low``
        (local error O(h^(order_low + 1))): exponent 1/(order_low + 1)."""
        return replace(self, exponent=1.0 / (order_low + 1))

    def factor(self, err: np.ndarray, accepted: np.ndarray, all_accepted=None) -> np.ndarray:
        """Factor for the next step size from the error norms err (N,);
        ``all_accepted``: accepted.all() if the caller knows it."""
        # err > 0 after the where (no division by zero; inf ** -a is 0)
        raw = np.power(np.where(err > 0, err, 1e-300), -self.exponent)
        raw *= self.safety
        # np.minimum/np.maximum, not np.clip: the same result without its
        # Python wrapper, which costs more than the arithmetic on small batches
        fac = np.minimum(np.maximum(raw, self.factor_min, out=raw), self.factor_max, out=raw)
        if all_accepted is None:
            all_accepted = bool(accepted.all())
        if all_accepted:
            return fac
        return np.where(accepted, fac, np.minimum(fac, self.safety))


def initial_step(f0, y0, f1_of, span, rtol, atol, order=5):
    """Starting step size (Hairer, Norsett & Wanner, Sec. II.4), vectorized.

    ``f1_of(h)`` returns the rhs at y0 + h f0 (used for a 2nd-derivative
    estimate).  Result is clipped to the interval length ``span`` (N,)."""
    scale = atol + rtol * np.abs(y0)
    if y0.shape[0] == 0:
        return np.abs(span)
    d0 = np.sqrt(np.mean((y0 / scale) ** 2, axis=0))
    d1 = np.sqrt(np.mean((f0 / scale) ** 2, axis=0))
    h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.maximum(d1, 1e-300))
    h0 = np.minimum(h0, np.abs(span))
    f1 = f1_of(h0)
    d2 = np.sqrt(np.mean(((f1 - f0) / scale) ** 2, axis=0)) / h0
    dmax = np.maximum(d1, d2)
    h1 = np.where(dmax <= 1e-15, np.maximum(1e-6, h0 * 1e-3),
                  (0.01 / np.maximum(dmax, 1e-300)) ** (1.0 / order))
    h = np.minimum(np.minimum(100 * h0, h1), np.abs(span))
    # a rhs that is not finite near y0 gives no estimate: start small and let the
    # error control shrink the step until it fails with NOT_FINITE at h_min
    return np.where(np.isfinite(h), h, np.minimum(1e-6, np.abs(span)))
