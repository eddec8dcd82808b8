"""Butcher tableaux, their order conditions, and the RKF4(5) interpolant.

The method is Fehlberg's embedded pair RKF4(5) of seed Fig. 4.1(b): stages

    k_i = f(t + alpha_i h, y + h sum_j B_ij k_j)          (seed eq. 4.4)

with the 4th-order weights ``c4`` and the 5th-order weights ``c5``.  As in
RKFSWT (seed Algorithm 4.2, Tab. 4.2 row "5 5 4") we *advance with the
5th-order step* and use ``h sum_j (c5_j - c4_j) k_j`` as the local error
estimate (eq. 4.14, "local extrapolation").

Dense output is the locally 5th-order C^1 Hermite-Birkhoff interpolant of
Enright et al. (seed eq. 4.55-4.58): with Horn's intermediate value

    eta_3/5 = y_k + h (1559/12500 k1 + 153856/296875 k3 + 68107/2612500 k4
                       - 243/31250 k5 - 2106/34375 k6)              (4.55)

the interpolant on [t_k, t_k + h] is, for tau in [0, 1],

    rho(t_k + tau h) = b0 y_k + b1 h k1^(k) + b2 y_{k+1} + b3 h k1^(k+1)
                       + b4 eta_3/5                                 (4.57)

with the base polynomials of eq. (4.58) (:func:`interpolant_weights`).
It matches value and derivative at both ends, so it is C^1 across steps.

:func:`order_conditions` checks the classical Butcher order conditions
Phi(tree) = 1/gamma(tree) over all rooted trees up to a given order; the tests
use it to verify the tableau typed in below.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit embedded Runge-Kutta pair (exact rational coefficients).

    ``alpha`` are the nodes, ``B`` the strictly lower-triangular stage matrix,
    ``c_low``/``c_high`` the weights of the embedded lower/higher order
    solutions, ``order_low``/``order_high`` their orders.
    """

    name: str
    alpha: tuple
    B: tuple
    c_low: tuple
    c_high: tuple
    order_low: int
    order_high: int

    @property
    def stages(self) -> int:
        return len(self.alpha)

    def as_float(self):
        """(alpha, B, c_low, c_high) as float arrays."""
        return (np.array([float(a) for a in self.alpha]),
                np.array([[float(b) for b in row] for row in self.B]),
                np.array([float(c) for c in self.c_low]),
                np.array([float(c) for c in self.c_high]))

    def check(self) -> None:
        """Raise ValueError unless the tableau is explicit, its rows sum to
        the nodes, and both weight vectors satisfy their order conditions."""
        s = self.stages
        if len(self.B) != s or any(len(row) != s for row in self.B):
            raise ValueError(f"{self.name}: B must be {s}x{s}")
        for i, row in enumerate(self.B):
            if any(row[j] != 0 for j in range(i, s)):
                raise ValueError(f"{self.name}: B is not strictly lower triangular")
            if sum(row) != self.alpha[i]:
                raise ValueError(f"{self.name}: row {i} of B does not sum to alpha_{i}")
        for weights, order in ((self.c_low, self.order_low), (self.c_high, self.order_high)):
            failed = [t for t, ok in order_conditions(self.B, weights, order) if not ok]
            if failed:
                raise ValueError(f"{self.name}: order {order} conditions fail for trees {failed}")


# The coefficients as exact fractions in text: the float arrays the stepper
# uses are made from them at import without the fractions module (int / int
# is correctly rounded, the same double as float(Fraction)); the exact
# tableau (RKF45, HORN_THREE_FIFTHS), which the order-condition tests check,
# is built on first use (module __getattr__), which keeps fractions and
# decimal out of a fit's start-up.
_RKF45_TEXT = dict(
    alpha=["0", "1/4", "3/8", "12/13", "1", "1/2"],
    B=[["0", "0", "0", "0", "0", "0"],
       ["1/4", "0", "0", "0", "0", "0"],
       ["3/32", "9/32", "0", "0", "0", "0"],
       ["1932/2197", "-7200/2197", "7296/2197", "0", "0", "0"],
       ["439/216", "-8", "3680/513", "-845/4104", "0", "0"],
       ["-8/27", "2", "-3544/2565", "1859/4104", "-11/40", "0"]],
    c_low=["25/216", "0", "1408/2565", "2197/4104", "-1/5", "0"],
    c_high=["16/135", "0", "6656/12825", "28561/56430", "-9/50", "2/55"],
)
#: weights of Horn's eta_3/5 (seed eq. 4.55), an O(h^5)-accurate value at 3/5 h
_HORN_TEXT = ["1559/12500", "0", "153856/296875", "68107/2612500", "-243/31250", "-2106/34375"]


def _ratio(text: str) -> float:
    numerator, _, denominator = text.partition("/")
    return int(numerator) / int(denominator or "1")


#: (alpha, B, c_low, c_high) of RKF4(5) and Horn's weights, as float arrays
RKF45_FLOAT = (np.array([_ratio(a) for a in _RKF45_TEXT["alpha"]]),
               np.array([[_ratio(b) for b in row] for row in _RKF45_TEXT["B"]]),
               np.array([_ratio(c) for c in _RKF45_TEXT["c_low"]]),
               np.array([_ratio(c) for c in _RKF45_TEXT["c_high"]]))
HORN_FLOAT = np.array([_ratio(w) for w in _HORN_TEXT])


@lru_cache(maxsize=None)
def _exact(name: str):
    from fractions import Fraction

    if name == "HORN_THREE_FIFTHS":
        return tuple(map(Fraction, _HORN_TEXT))
    text = _RKF45_TEXT
    return ButcherTableau(
        name="RKF4(5)",
        alpha=tuple(map(Fraction, text["alpha"])),
        B=tuple(tuple(map(Fraction, row)) for row in text["B"]),
        c_low=tuple(map(Fraction, text["c_low"])),
        c_high=tuple(map(Fraction, text["c_high"])),
        order_low=4,
        order_high=5,
    )


def __getattr__(name: str):
    if name in ("RKF45", "HORN_THREE_FIFTHS"):
        return _exact(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# -- order conditions over rooted trees ---------------------------------------
# A rooted tree is a sorted tuple of its children (each a tree); () is the leaf.

@lru_cache(maxsize=None)
def rooted_trees(order: int) -> tuple:
    """All rooted trees with ``order`` nodes."""
    if order == 1:
        return ((),)
    result = set()
    for children in _forests(order - 1, order - 1):
        result.add(tuple(sorted(children)))
    return tuple(sorted(result))


def _forests(nodes: int, max_child: int):
    """Multisets of trees with ``nodes`` nodes in total, each tree at most
    ``max_child`` nodes (generated in non-increasing size to avoid repeats)."""
    if nodes == 0:
        yield ()
        return
    for size in range(min(nodes, max_child), 0, -1):
        for tree in rooted_trees(size):
            for rest in _forests(nodes - size, size):
                if rest and _tree_size(rest[0]) == size and rest[0] < tree:
                    continue
                yield (tree,) + rest


def _tree_size(tree) -> int:
    return 1 + sum(_tree_size(c) for c in tree)


def _density(tree) -> int:
    """gamma(tree) = |tree| * prod gamma(children)."""
    g = _tree_size(tree)
    for child in tree:
        g *= _density(child)
    return g


def _stage_weights(B, tree):
    """g(tree)_i = prod over children u of (B g(u))_i  (exact fractions)."""
    from fractions import Fraction

    s = len(B)
    g = [Fraction(1)] * s
    for child in tree:
        gc = _stage_weights(B, child)
        bg = [sum(B[i][j] * gc[j] for j in range(s)) for i in range(s)]
        g = [g[i] * bg[i] for i in range(s)]
    return g


def order_conditions(B, weights, order: int, scale=1):
    """[(tree, satisfied)] for all trees up to ``order``:
    sum_i w_i g(tree)_i == scale**|tree| / gamma(tree).  ``scale`` checks a
    solution at t + scale*h (e.g. Horn's eta_3/5 with scale 3/5)."""
    from fractions import Fraction

    result = []
    for n in range(1, order + 1):
        for tree in rooted_trees(n):
            phi = sum(w * g for w, g in zip(weights, _stage_weights(B, tree)))
            result.append((tree, phi == Fraction(scale) ** n / _density(tree)))
    return result


# -- the interpolant (seed eq. 4.58) -------------------------------------------

def interpolant_weights(tau: np.ndarray) -> np.ndarray:
    """Base polynomials beta_0..beta_4 of eq. (4.58) at tau, shape (5, M).

    Multiply with (y_k, h k1^(k), y_{k+1}, h k1^(k+1), eta_3/5)."""
    tau = np.asarray(tau, dtype=float)
    tm1 = tau - 1.0
    tau2 = tau * tau
    return np.stack([
        tm1 * tm1 * (1.0 - 5.0 / 3.0 * tau) * (11.0 / 3.0 * tau + 1.0),
        tau * tm1 * tm1 * (1.0 - 5.0 / 3.0 * tau),
        tau2 * (0.75 - 1.25 * tau) * (9.0 * tau - 11.0),
        tau2 * tm1 * (2.5 * tau - 1.5),
        625.0 / 36.0 * tau2 * tm1 * tm1,
    ])


def interpolant_weight_derivatives(tau: np.ndarray) -> np.ndarray:
    """d beta_i / d tau of eq. (4.58), shape (5, M) (divide by h for d/dt)."""
    tau = np.asarray(tau, dtype=float)
    # polynomial coefficients (highest power first) of the five base polynomials
    polys = [
        np.polymul(np.polymul([1, -2, 1], [-5 / 3, 1]), [11 / 3, 1]),
        np.polymul(np.polymul([1, 0], [1, -2, 1]), [-5 / 3, 1]),
        np.polymul(np.polymul([1, 0, 0], [-1.25, 0.75]), [9, -11]),
        np.polymul(np.polymul([1, 0, 0], [1, -1]), [2.5, -1.5]),
        np.polymul([625 / 36, 0, 0], [1, -2, 1]),
    ]
    return np.stack([np.polyval(np.polyder(c), tau) for c in polys])
