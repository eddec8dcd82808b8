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

The tableau :data:`RKF45` holds exact fractions and is checked when this
module is imported (:meth:`ButcherTableau.check`): B strictly lower
triangular with rows summing to the nodes, and the classical Butcher order
conditions Phi(tree) = theta^|tree| / gamma(tree) over all rooted trees
(theta = 1 for the step, 3/5 for eta_3/5), each weight vector of exactly its
stated order.  The stepper's float coefficients are ``RKF45.as_float()``,
made from that same object (float(Fraction) is the correctly rounded
double).

The linearly implicit method is the Rosenbrock method RODAS5P of
Steinebach (BIT Numer. Math. 63, 27, 2023): s = 8 stages

    (I - h gamma J) k_i = h f(t + alpha_i h, y + sum_j A_ij k_j)
                          + h J sum_{j<i} Gamma_ij k_j + gamma_i h^2 f_t,

y1 = y + sum_i b_i k_i (order 5), the embedded b_hat (order 4), with J the
Jacobian f_y itself, and a continuous extension of order 4.  It is
published in the transformed form (gamma, a, C, the weights m and m_hat on
u_i = sum_j Gamma_ij k_j, and the rows H of the continuous extension)
with 16 to 17 digits; :meth:`RosenbrockTableau.from_transformed` takes
those decimals as exact fractions and recovers A, Gamma, b and b_hat
exactly from them.  :meth:`RosenbrockTableau.check` verifies the classical
Rosenbrock order conditions to ROUNDING (Hairer & Wanner, Solving ODEs II,
Sec. IV.7: per rooted tree, Phi summed over its colourings with J,
:func:`rosenbrock_residuals`), each weight vector of exactly its stated
order, the index-1 DAE condition of order 3 (ibid. Sec. VI.4, sum b_i
w_ij alpha_j^2 = 1, w = (A + Gamma)^-1), and the continuous extension's
conditions of order 4 at theta = 3/5, where the store samples it (to
DENSE_ROUNDING).  RODAS5P is stiffly accurate: b_i = A_si + Gamma_si, y1
is the last stage and R(inf) = 0.

:data:`ROS34PW2` (Rang & Angermann, BIT 45, 2005, Tab. 4.4) is a
Rosenbrock-W method of order 3(2): its order holds for an *arbitrary*
matrix T in place of J, checked with the W-trees (vertices f ("meagre")
or T ("fat", exactly one son), Phi = 1/gamma(tree) for trees without fat
vertices and 0 for the others).  qfit's implicit integrator ran it before
RODAS5P; the tests use it as the W-method beside RODAS5P.
The stepper uses the transformed form of :meth:`RosenbrockTableau.transformed`.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit embedded Runge-Kutta pair (exact rational coefficients).

    ``alpha`` are the nodes, ``B`` the strictly lower-triangular stage matrix,
    ``c_low``/``c_high`` the weights of the embedded lower/higher order
    solutions, ``order_low``/``order_high`` their orders.  ``c_mid`` (may be
    empty) are the weights of an intermediate value y_k + h sum_j c_mid_j k_j
    at t_k + ``tau_mid`` h of order ``order_mid`` (Horn's eta_3/5).
    """

    name: str
    alpha: tuple
    B: tuple
    c_low: tuple
    c_high: tuple
    order_low: int
    order_high: int
    c_mid: tuple = ()
    tau_mid: Fraction = Fraction(0)
    order_mid: int = 0

    @property
    def stages(self) -> int:
        return len(self.alpha)

    def as_float(self):
        """(alpha, B, c_low, c_high, c_mid) as float arrays (correctly rounded)."""
        def floats(values):
            return np.array([float(v) for v in values])
        return (floats(self.alpha), np.array([floats(row) for row in self.B]),
                floats(self.c_low), floats(self.c_high), floats(self.c_mid))

    def check(self) -> None:
        """Raise ValueError unless the tableau is explicit, its rows sum to
        the nodes, and every weight vector has exactly its order."""
        s = self.stages
        if len(self.B) != s or any(len(row) != s for row in self.B):
            raise ValueError(f"{self.name}: B must be {s}x{s}")
        for i, row in enumerate(self.B):
            if any(row[j] != 0 for j in range(i, s)):
                raise ValueError(f"{self.name}: B is not strictly lower triangular")
            if sum(row) != self.alpha[i]:
                raise ValueError(f"{self.name}: row {i} of B does not sum to alpha_{i}")
        solutions = [("c_low", self.c_low, self.order_low, 1),
                     ("c_high", self.c_high, self.order_high, 1)]
        if self.c_mid:
            solutions.append(("c_mid", self.c_mid, self.order_mid, self.tau_mid))
        memo = {}
        for label, weights, order, scale in solutions:
            if len(weights) != s:
                raise ValueError(f"{self.name}: {label} must have {s} weights")
            conditions = order_conditions(self.B, weights, order + 1, scale, memo)
            failed = [t for t, ok in conditions if not ok and _tree_size(t) <= order]
            if failed:
                raise ValueError(f"{self.name}: {label} fails the order {order} conditions "
                                 f"for trees {failed}")
            if all(ok for _, ok in conditions):
                raise ValueError(f"{self.name}: {label} is of order {order + 1}, "
                                 f"not {order} as stated")


_F = Fraction

#: Fehlberg's RKF4(5) (seed Fig. 4.1(b)) with Horn's eta_3/5 (seed eq. 4.55)
RKF45 = ButcherTableau(
    name="RKF4(5)",
    alpha=(_F(0), _F(1, 4), _F(3, 8), _F(12, 13), _F(1), _F(1, 2)),
    B=((_F(0), _F(0), _F(0), _F(0), _F(0), _F(0)),
       (_F(1, 4), _F(0), _F(0), _F(0), _F(0), _F(0)),
       (_F(3, 32), _F(9, 32), _F(0), _F(0), _F(0), _F(0)),
       (_F(1932, 2197), _F(-7200, 2197), _F(7296, 2197), _F(0), _F(0), _F(0)),
       (_F(439, 216), _F(-8), _F(3680, 513), _F(-845, 4104), _F(0), _F(0)),
       (_F(-8, 27), _F(2), _F(-3544, 2565), _F(1859, 4104), _F(-11, 40), _F(0))),
    c_low=(_F(25, 216), _F(0), _F(1408, 2565), _F(2197, 4104), _F(-1, 5), _F(0)),
    c_high=(_F(16, 135), _F(0), _F(6656, 12825), _F(28561, 56430), _F(-9, 50), _F(2, 55)),
    order_low=4,
    order_high=5,
    c_mid=(_F(1559, 12500), _F(0), _F(153856, 296875), _F(68107, 2612500), _F(-243, 31250),
           _F(-2106, 34375)),
    tau_mid=_F(3, 5),
    order_mid=4,
)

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


def _stage_weights(B, tree, memo):
    """g(tree)_i = prod over children u of (B g(u))_i  (exact fractions);
    ``memo`` holds the trees of this B done so far (subtrees recur)."""
    if tree in memo:
        return memo[tree]
    s = len(B)
    g = [Fraction(1)] * s
    for child in tree:
        gc = _stage_weights(B, child, memo)
        bg = [sum(B[i][j] * gc[j] for j in range(s) if B[i][j]) for i in range(s)]
        g = [g[i] * bg[i] for i in range(s)]
    memo[tree] = g
    return g


def order_conditions(B, weights, order: int, scale=1, memo=None):
    """[(tree, satisfied)] for all trees up to ``order``:
    sum_i w_i g(tree)_i == scale**|tree| / gamma(tree).  ``scale`` checks a
    solution at t + scale*h (e.g. Horn's eta_3/5 with scale 3/5).  ``memo``:
    a dict kept between calls with the same B (the g(tree) are shared)."""
    memo = {} if memo is None else memo
    result = []
    for n in range(1, order + 1):
        for tree in rooted_trees(n):
            phi = sum(w * g for w, g in zip(weights, _stage_weights(B, tree, memo)))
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


# -- Rosenbrock-W methods -----------------------------------------------------------

#: order conditions of an irrational tableau given to 17 digits hold to this
ROUNDING = 1e-14
#: and those of a continuous extension to this: RODAS5P's rows H have
#: coefficients up to 80 given to 16 digits (its order-1 residual is 1.8e-14)
DENSE_ROUNDING = 1e-13


def _decimals(rows):
    """Strings (a row or rows of them) as exact fractions of the decimals."""
    if isinstance(rows, str):
        return Fraction(rows)
    return tuple(_decimals(r) for r in rows)


#: where the store samples a step's dense output (seed eq. 4.55: eta_3/5)
MID = Fraction(3, 5)


class RosenbrockCoefficients(NamedTuple):
    """The floats a Rosenbrock stepper runs (RosenbrockTableau.transformed()):
    gamma, a (s, s), c (s, s), m, m_hat (s,), alpha and gamma_sum (s,) (the
    stage times and the factors of h f_t), ``dense`` (r, s) or None: the
    continuous extension y(theta) = (1 - theta) y0 + theta (y1 + (1 - theta)
    (w_1 + theta (w_2 + theta w_3 ...))) with w_r = sum_i dense_ri u_i;
    ``w_method``; and what the stepper derives from them once:

    * ``outputs`` (2 or 5, s): the weights on the stages u_i of y1 - y0 (m)
      and of the error estimate (m - m_hat), and with a continuous extension
      of y(3/5) - y0 and of h times its slopes at the ends,
      dy/dtheta(0) = y1 - y0 + P(0) and dy/dtheta(1) = y1 - y0 - P(1)
      (P = w_1 + theta w_2 + ..., a quartic y(theta) for three rows w);
    * ``chained`` (s,): stage i starts from stage i-1's point plus a
      multiple of u_{i-1} (its row of a is the last one's, RODAS5P's
      stages 7 and 8);
    * ``y1_from_last``: y1 is the last stage's point plus a multiple of
      its increment (a stiffly accurate method)."""

    gamma: float
    a: np.ndarray
    c: np.ndarray
    m: np.ndarray
    m_hat: np.ndarray
    alpha: np.ndarray
    gamma_sum: np.ndarray
    dense: np.ndarray | None
    w_method: bool
    outputs: np.ndarray
    chained: tuple
    y1_from_last: bool


@dataclass(frozen=True)
class RosenbrockTableau:
    """A Rosenbrock(-W) method: strictly lower triangular ``A`` (the stage
    points), lower triangular ``Gamma`` with the constant diagonal gamma,
    weights ``b`` (order ``order``) and ``b_hat`` (order ``order_low``);
    ``w_method``: its order holds for any matrix T in place of f_y; ``dense``:
    the rows H of the continuous extension in the transformed form
    (RosenbrockCoefficients), of order ``dense_order`` (empty: none)."""

    name: str
    A: tuple
    Gamma: tuple
    b: tuple
    b_hat: tuple
    order: int
    order_low: int
    w_method: bool
    dense: tuple = ()
    dense_order: int = 0

    @property
    def stages(self) -> int:
        return len(self.b)

    @property
    def gamma(self) -> Fraction:
        return self.Gamma[0][0]

    def transformed(self) -> RosenbrockCoefficients:
        """Floats of the form with u_i = sum_j Gamma_ij k_j (Hairer & Wanner
        IV.7, (7.25)): a = A Gamma^-1, c = diag(1/gamma) - Gamma^-1,
        m = b Gamma^-1, m_hat = b_hat Gamma^-1, alpha_i and gamma_i the row
        sums of A and Gamma.  The stages are then

            (M/(h gamma) - T) u_i = f(t + alpha_i h, y + sum_j a_ij u_j)
                                    + sum_{j<i} c_ij/h M u_j + gamma_i h f_t

        and y1 = y + sum m_i u_i, the error estimate sum (m_i - m_hat_i) u_i.
        Row sums within ROUNDING of 0 or 1 are made exact (a stage at the
        end of the step sees the controls there)."""
        s = self.stages
        inv = _lower_inverse(self.Gamma)
        a = [self._on_stages(row, inv) for row in self.A]
        c = [[(1 / self.gamma if i == j else 0) - inv[i][j] for j in range(s)] for i in range(s)]
        m, m_hat = self._on_stages(self.b, inv), self._on_stages(self.b_hat, inv)
        outputs = [m, [x - y for x, y in zip(m, m_hat)]]
        if self.dense:
            outputs += [self._dense_u_weights(MID, m),
                        [m[i] + self.dense[0][i] for i in range(s)],
                        [m[i] - sum(row[i] for row in self.dense) for i in range(s)]]
        floats = np.vectorize(float, otypes=[float])
        return RosenbrockCoefficients(
            float(self.gamma), floats(np.array(a, dtype=object)),
            floats(np.array(c, dtype=object)), floats(np.array(m, dtype=object)),
            floats(np.array(m_hat, dtype=object)),
            np.array([_snapped(sum(row)) for row in self.A]),
            np.array([_snapped(sum(row)) for row in self.Gamma]),
            floats(np.array(self.dense, dtype=object)) if self.dense else None,
            self.w_method, floats(np.array(outputs, dtype=object)),
            tuple(i > 1 and a[i][:i - 1] == a[i - 1][:i - 1] for i in range(s)),
            m[:-1] == a[-1][:-1])

    def _residuals(self, weights, order, theta=1):
        if self.w_method:
            return w_order_residuals(self.A, self.Gamma, weights, order)
        return rosenbrock_residuals(self.A, self.Gamma, weights, order, theta)

    def check(self) -> None:
        """Raise ValueError unless the shapes are right, and b and b_hat
        satisfy the (W-)order conditions of their orders, b not those of
        the next order, to ROUNDING; for a method called stiffly accurate
        (b = last row of A + Gamma) also the index-1 condition of order 3;
        the continuous extension the conditions of its order at theta =
        3/5, where the dense output is sampled (Store)."""
        s = self.stages
        for label, M, strict in (("A", self.A, True), ("Gamma", self.Gamma, False)):
            if len(M) != s or any(len(row) != s for row in M):
                raise ValueError(f"{self.name}: {label} must be {s}x{s}")
            for i, row in enumerate(M):
                if any(row[j] != 0 for j in range(i if strict else i + 1, s)):
                    raise ValueError(f"{self.name}: {label} is not lower triangular")
        if any(self.Gamma[i][i] != self.gamma for i in range(s)):
            raise ValueError(f"{self.name}: the diagonal of Gamma is not constant")
        for label, weights, order in (("b", self.b, self.order),
                                      ("b_hat", self.b_hat, self.order_low)):
            residuals = self._residuals(weights, order + 1)
            failed = [t for t, r in residuals if abs(r) > ROUNDING and w_tree_size(t) <= order]
            if failed:
                raise ValueError(f"{self.name}: {label} fails the order {order} conditions "
                                 f"for trees {failed}")
            if all(abs(r) <= ROUNDING for _, r in residuals):
                raise ValueError(f"{self.name}: {label} is of order {order + 1}, "
                                 f"not {order} as stated")
        beta_last = [self.A[-1][j] + self.Gamma[-1][j] for j in range(s)]
        if all(abs(x - y) <= ROUNDING for x, y in zip(self.b, beta_last)):
            r = dae_residual(self.A, self.Gamma, self.b)
            if self.order >= 3 and abs(r) > ROUNDING:
                raise ValueError(f"{self.name}: fails the index-1 order 3 condition by {r}")
        if self.dense:
            weights = self.dense_weights(MID)
            failed = [t for t, r in self._residuals(weights, self.dense_order, MID)
                      if abs(r) > DENSE_ROUNDING]
            if failed:
                raise ValueError(f"{self.name}: the dense output fails the order "
                                 f"{self.dense_order} conditions for trees {failed}")

    def _on_stages(self, weights, inv) -> list:
        """Weights on the k_i (a row of A, b, b_hat) as weights on the
        u_i = sum_j Gamma_ij k_j: the row times Gamma^-1 (``inv``)."""
        s = self.stages
        return [sum(weights[k] * inv[k][j] for k in range(s)) for j in range(s)]

    def _dense_u_weights(self, theta, m) -> list:
        """beta(theta) (exact) with y(theta) = y0 + sum_i beta_i u_i; m: b
        on the u_i."""
        return [theta * m[i] + theta * (1 - theta)
                * sum(theta ** r * row[i] for r, row in enumerate(self.dense))
                for i in range(self.stages)]

    def dense_weights(self, theta) -> list:
        """b(theta) (exact, in the form of b) of the continuous extension:
        its u-weights beta(theta) times Gamma."""
        m = self._on_stages(self.b, _lower_inverse(self.Gamma))
        beta = self._dense_u_weights(theta, m)
        s = self.stages
        return [sum(beta[k] * self.Gamma[k][j] for k in range(s)) for j in range(s)]

    @classmethod
    def from_transformed(cls, name, gamma, a, C, m, m_hat, order, order_low, dense=(),
                         dense_order=0):
        """The tableau of a method published in the transformed form (decimal
        strings: gamma, the rows of a and C below the diagonal, m, m_hat,
        dense rows H): Gamma^-1 = diag(1/gamma) - C, A = a Gamma, b = m Gamma,
        b_hat = m_hat Gamma, all exact in the fractions of the decimals."""
        s = len(m)
        g = Fraction(gamma)

        def lower(rows):
            return [[Fraction(rows[i - 1][j]) if 0 < i and j < i else Fraction(0)
                     for j in range(s)] for i in range(s)]
        a_full, c_full = lower(a), lower(C)
        gamma_inverse = [[(1 / g if i == j else 0) - c_full[i][j] for j in range(s)]
                         for i in range(s)]
        Gamma = _lower_inverse(gamma_inverse)

        def times_gamma(row):
            return tuple(sum(row[k] * Gamma[k][j] for k in range(s)) for j in range(s))
        return cls(name=name, A=tuple(times_gamma(row) for row in a_full),
                   Gamma=tuple(tuple(row) for row in Gamma),
                   b=times_gamma([Fraction(x) for x in m]),
                   b_hat=times_gamma([Fraction(x) for x in m_hat]),
                   order=order, order_low=order_low, w_method=False,
                   dense=tuple(tuple(Fraction(x) for x in row) for row in dense),
                   dense_order=dense_order)


def _snapped(x) -> float:
    """float(x), exactly 0 or 1 if within ROUNDING of it."""
    for exact in (0, 1):
        if abs(x - exact) <= ROUNDING:
            return float(exact)
    return float(x)


def _lower_inverse(L):
    """The inverse of a lower triangular matrix of fractions."""
    s = len(L)
    inv = [[Fraction(0)] * s for _ in range(s)]
    for i in range(s):
        inv[i][i] = 1 / L[i][i]
        for j in range(i):
            inv[i][j] = -sum(L[i][k] * inv[k][j] for k in range(j, i)) / L[i][i]
    return inv


# A W-tree is ("f", children) (a meagre vertex, children a sorted tuple) or
# ("T", child) (a fat vertex: the matrix T applied to its one son).
_LEAF = ("f", ())


@lru_cache(maxsize=None)
def w_trees(order: int, fat: bool = True) -> tuple:
    """All W-trees with ``order`` vertices (only meagre ones if not ``fat``)."""
    if order == 1:
        return (_LEAF,)
    result = set()
    for children in _w_forests(order - 1, fat):
        result.add(("f", children))
    if fat:
        for child in w_trees(order - 1, fat):
            result.add(("T", child))
    return tuple(sorted(result, key=repr))


def _w_forests(nodes: int, fat: bool):
    """Sorted tuples of W-trees with ``nodes`` vertices in total."""
    out = set()
    if nodes == 0:
        return {()}
    for size in range(1, nodes + 1):
        for tree in w_trees(size, fat):
            for rest in _w_forests(nodes - size, fat):
                out.add(tuple(sorted((tree,) + rest, key=repr)))
    return out


def w_tree_size(tree) -> int:
    kind, rest = tree
    return 1 + (w_tree_size(rest) if kind == "T" else sum(w_tree_size(c) for c in rest))


def _w_density(tree):
    """gamma(tree) of a tree of meagre vertices, None if it has a fat one."""
    kind, rest = tree
    if kind == "T":
        return None
    g = w_tree_size(tree)
    for child in rest:
        d = _w_density(child)
        if d is None:
            return None
        g *= d
    return g


def _w_stage_weights(A, Gamma, tree, memo):
    """Phi_i(tree) of the stages: prod_children (A Phi(child))_i for a
    meagre root, (Gamma Phi(child))_i for a fat one."""
    if tree in memo:
        return memo[tree]
    s = len(A)
    kind, rest = tree
    if kind == "T":
        child = _w_stage_weights(A, Gamma, rest, memo)
        g = [sum(Gamma[i][j] * child[j] for j in range(i + 1)) for i in range(s)]
    else:
        g = [Fraction(1)] * s
        for c in rest:
            gc = _w_stage_weights(A, Gamma, c, memo)
            g = [g[i] * sum(A[i][j] * gc[j] for j in range(i)) for i in range(s)]
    memo[tree] = g
    return g


def w_order_residuals(A, Gamma, weights, order: int, fat: bool = True):
    """[(tree, sum_i w_i Phi_i(tree) - target)] over the W-trees up to
    ``order`` (target 1/gamma(tree), 0 with a fat vertex); without ``fat``
    only the trees of meagre vertices."""
    memo = {}
    out = []
    for n in range(1, order + 1):
        for tree in w_trees(n, fat):
            phi = sum(w * g for w, g in zip(weights, _w_stage_weights(A, Gamma, tree, memo)))
            d = _w_density(tree)
            out.append((tree, phi - (Fraction(1, d) if d else 0)))
    return out


def _fat_colourings(tree):
    """The W-trees that J = f_y in place of T makes equal to ``tree`` (of
    meagre vertices): each vertex with one son meagre or fat."""
    kind, children = tree
    sub = [list(_fat_colourings(c)) for c in children]
    combos = [()]
    for options in sub:
        combos = [c + (o,) for c in combos for o in options]
    for combo in combos:
        yield ("f", tuple(sorted(combo, key=repr)))
        if len(combo) == 1:
            yield ("T", combo[0])


def rosenbrock_residuals(A, Gamma, weights, order: int, theta=1):
    """[(tree, residual)] of the classical Rosenbrock conditions (T = f_y,
    Hairer & Wanner IV.7): per tree of meagre vertices, the sum of Phi over
    its fat colourings minus theta^|tree| / gamma(tree) (theta < 1: the
    weights of a continuous extension at theta)."""
    memo = {}
    out = []
    for n in range(1, order + 1):
        for tree in w_trees(n, False):
            phi = sum(sum(w * g for w, g in zip(weights, _w_stage_weights(A, Gamma, c, memo)))
                      for c in _fat_colourings(tree))
            out.append((tree, phi - Fraction(theta) ** n / _w_density(tree)))
    return out


def dae_residual(A, Gamma, b):
    """sum_ij b_i w_ij alpha_j^2 - 1, w = (A + Gamma)^-1 (the index-1
    condition of order 3, Hairer & Wanner VI.4)."""
    s = len(b)
    inv = _lower_inverse([[A[i][j] + Gamma[i][j] for j in range(s)] for i in range(s)])
    alpha = [sum(row) for row in A]
    return sum(b[i] * inv[i][j] * alpha[j] ** 2 for i in range(s) for j in range(s)) - 1


_G = "0.43586652150845900"

#: ROS34PW2 (Rang & Angermann 2005, Tab. 4.4): L-stable W-method of order 3(2)
ROS34PW2 = RosenbrockTableau(
    name="ROS34PW2",
    A=_decimals((("0", "0", "0", "0"),
                 ("0.87173304301691801", "0", "0", "0"),
                 ("0.84457060015369423", "-0.11299064236484185", "0", "0"),
                 ("0", "0", "1", "0"))),
    Gamma=_decimals(((_G, "0", "0", "0"),
                     ("-0.87173304301691801", _G, "0", "0"),
                     ("-0.90338057013044082", "0.054180672388095326", _G, "0"),
                     ("0.24212380706095346", "-1.2232505839045147", "0.54526025533510214", _G))),
    b=_decimals(("0.24212380706095346", "-1.2232505839045147", "1.5452602553351020", _G)),
    b_hat=_decimals(("0.37810903145819369", "-0.096042292212423178", "0.5",
                     "0.21793326075422950")),
    order=3,
    order_low=2,
    w_method=True,
)


#: RODAS5P (Steinebach, "Construction of Rosenbrock-Wanner method Rodas5P
#: and numerical benchmarks within the Julia Differential Equations
#: package", BIT Numer. Math. 63, 27 (2023)): a stiffly accurate Rosenbrock
#: method of order 5(4) with 8 stages, L-stable, of order 5 for index-1
#: DAEs, with a continuous extension of order 4.  It needs the exact
#: Jacobian (not a W-method).  Its published transformed coefficients (the
#: digits of the paper, as in OrdinaryDiffEq.jl's Rodas5PTableau): stages 7
#: and 8 start from the previous stage's point plus its increment, and the
#: error estimate is the last increment u_8.
_R5_A6 = ("-7.502846399306121", "2.561846144803919", "-11.627539656261098",
          "-0.18268767659942256", "0.030198172008377946")
RODAS5P = RosenbrockTableau.from_transformed(
    name="RODAS5P",
    gamma="0.21193756319429014",
    a=(("3.0",),
       ("2.849394379747939", "0.45842242204463923"),
       ("-6.954028509809101", "2.489845061869568", "-10.358996098473584"),
       ("2.8029986275628964", "0.5072464736228206", "-0.3988312541770524",
        "-0.04721187230404641"),
       _R5_A6,
       _R5_A6 + ("1",),
       _R5_A6 + ("1", "1")),
    C=(("-14.155112264123755",),
       ("-17.97296035885952", "-2.859693295451294"),
       ("147.12150275711716", "-1.41221402718213", "71.68940251302358"),
       ("165.43517024871676", "-0.4592823456491126", "42.90938336958603",
        "-5.961986721573306"),
       ("24.854864614690072", "-3.0009227002832186", "47.4931110020768",
        "5.5814197821558125", "-0.6610691825249471"),
       ("30.91273214028599", "-3.1208243349937974", "77.79954646070892",
        "34.28646028294783", "-19.097331116725623", "-28.087943162872662"),
       ("37.80277123390563", "-3.2571969029072276", "112.26918849496327",
        "66.9347231244047", "-40.06618937091002", "-54.66780262877968",
        "-9.48861652309627")),
    m=_R5_A6 + ("1", "1", "1"),
    m_hat=_R5_A6 + ("1", "1", "0"),
    dense=(("25.948786856663858", "-2.5579724845846235", "10.433815404888879",
            "-2.3679251022685204", "0.524948541321073", "1.1241088310450404",
            "0.4272876194431874", "-0.17202221070155493"),
           ("-9.91568850695171", "-0.9689944594115154", "3.0438037242978453",
            "-24.495224566215796", "20.176138334709044", "15.98066361424651",
            "-6.789040303419874", "-6.710236069923372"),
           ("11.419903575922262", "2.8879645146136994", "72.92137995996029",
            "80.12511834622643", "-52.072871366152654", "-59.78993625266729",
            "-0.15582684282751913", "4.883087185713722")),
    order=5, order_low=4, dense_order=4)


RKF45.check()  # the stepper runs this very tableau (rkf45 takes its floats)
ROS34PW2.check()  # the W-method the tests run beside RODAS5P
RODAS5P.check()  # rodas runs RODAS5P.transformed()
