r"""Condensing of the multiple-shooting least-squares subproblem.

Unknowns (thesis 6.2.3): node states :math:`s_0,\dots,s_m \in \mathbb R^{n_x}`
at the shooting nodes :math:`t_0 < \dots < t_m` and global unknowns
:math:`q \in \mathbb R^{n_q}` (parameters, delays, offsets).  Only the
components of :math:`s_0` selected by the mask ``s0_free`` are unknown;
interior nodes are free and unbounded.  The problem (3.22) reads

.. math::

    \min \tfrac12 \|r(s, q)\|_2^2 \quad\text{s.t.}\quad
    c_k := x(t_{k+1}; s_k, q) - s_{k+1} = 0 \;(k = 0..m-1), \quad
    \ell \le y \le u ,

with :math:`r = (r_0, \dots, r_{m-1}, r_\text{prior})`, :math:`r_k` depending on
:math:`(s_k, q)` only (data in interval :math:`k`), :math:`r_\text{prior}` on
:math:`(s_0, q)` (priors, 5.1.6), and the bounded vector
:math:`y = (s_0[\text{free}], q) \in \mathbb R^{n_y}`.

Linearizing the matching conditions (3.23b) with
:math:`G_k = \partial x(t_{k+1})/\partial s_k`,
:math:`P_k = \partial x(t_{k+1})/\partial q` gives the recursion

.. math::

    \Delta s_0 = E\,\Delta y_{s_0}, \qquad
    \Delta s_{k+1} = c_k + G_k \Delta s_k + P_k \Delta q ,

(:math:`E` scatters the free components), hence
:math:`\Delta s_k = a_k + B_k \Delta y` with

.. math::

    a_0 = 0,\; B_0 = [E \;\; 0], \qquad
    a_{k+1} = c_k + G_k a_k, \qquad B_{k+1} = G_k B_k + [0 \;\; P_k].

Substituting into the linearized residuals
:math:`r_k + \partial_s r_k \Delta s_k + \partial_q r_k \Delta q` eliminates
all interior nodes and the equality constraints exactly; what is left is the
dense bounded linear least-squares problem in :math:`\Delta y`

.. math::

    \min_{\ell - y \le \Delta y \le u - y} \|b + A \Delta y\|_2^2, \qquad
    b_k = r_k + \partial_s r_k\, a_k, \quad
    A_k = \partial_s r_k B_k + [0 \;\; \partial_q r_k].

Every :math:`\Delta y` expands to a full step satisfying the linearized
matching conditions, so the condensed solution *is* the solution of (3.23).

:math:`A` has many rows and only :math:`n_y` columns.  It is never stored:
the row blocks :math:`[A_k \; b_k]` are folded into the triangular factor of a
QR decomposition as they are produced, :math:`[A\; b] = Q \begin{bmatrix} R & z
\\ 0 & \rho \end{bmatrix}`, so that
:math:`\|b + A\Delta y\|^2 = \|z + R\Delta y\|^2 + \rho^2` (orthogonal
reductions, no squared condition number as with normal equations).

Everything here works in *scaled* variables :math:`\tilde v = v / \text{scale}`
(so :math:`\tilde G_k = D_s^{-1} G_k D_s`, :math:`\tilde P_k = D_s^{-1} P_k D_q`,
:math:`\tilde c_k = D_s^{-1} c_k`, :math:`\widetilde{\partial_s r} =
\partial_s r\, D_s`, ...), which is what the solver's step norms and the
Levenberg–Marquardt term refer to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(eq=False)
class ShootingEvaluation:
    """Residuals and matching conditions at one iterate (no derivatives).

    ``residuals[k]`` are the weighted residuals of interval k (length may be
    0), ``prior`` extra residuals depending on (s_0, q), ``defect`` the
    (m, nx) matching conditions c_k = x(t_{k+1}; s_k, q) - s_{k+1}.
    """

    residuals: list
    prior: np.ndarray
    defect: np.ndarray

    def residual_vector(self) -> np.ndarray:
        parts = [np.asarray(r, dtype=float).ravel() for r in self.residuals]
        parts.append(np.asarray(self.prior, dtype=float).ravel())
        return np.concatenate(parts)

    def objective(self) -> float:
        """½‖r‖² including the prior residuals."""
        r = self.residual_vector()
        return 0.5 * float(r @ r)

    def infeasibility(self) -> float:
        """max |c_k| over all matching conditions (unscaled)."""
        d = np.asarray(self.defect, dtype=float)
        return float(np.max(np.abs(d))) if d.size else 0.0


@dataclass(eq=False)
class ShootingLinearization(ShootingEvaluation):
    """Evaluation plus the derivatives the condensing needs.

    dr_ds[k]: (n_k, nx), dr_dq[k]: (n_k, nq), G: (m, nx, nx), P: (m, nx, nq),
    prior_ds0: (n_prior, nx), prior_dq: (n_prior, nq).
    """

    dr_ds: list
    dr_dq: list
    G: np.ndarray
    P: np.ndarray
    prior_ds0: np.ndarray
    prior_dq: np.ndarray
    #: optional deliberate weights w of the residuals of each interval: the
    #: noise of residual i is w_i times the unit noise (curvature weighting);
    #: used by the statistics only
    noise_scale: list | None = None


@dataclass(eq=False)
class CondensedProblem:
    """The condensed subproblem in scaled y: ‖b + AΔỹ‖² = ‖z + RΔỹ‖² + rho2.

    ``node_offset`` (m+1, nx) and ``node_sensitivity`` (m+1, nx, ny) are a_k and
    B_k in scaled variables.  ``y_scale`` converts: Δy = y_scale · Δỹ.
    """

    R: np.ndarray
    z: np.ndarray
    rho2: float
    node_offset: np.ndarray
    node_sensitivity: np.ndarray
    n_residuals: int
    free_index: np.ndarray
    scale_s: np.ndarray
    scale_q: np.ndarray

    @property
    def n_y(self) -> int:
        return self.R.shape[1]

    @property
    def y_scale(self) -> np.ndarray:
        return np.concatenate([self.scale_s[self.free_index], self.scale_q])

    def jacobian_factor(self) -> np.ndarray:
        """R in *unscaled* y: Rᵀ R = Aᵀ A, the condensed Fisher matrix."""
        return self.R / self.y_scale[None, :]

    def expand(self, dy_scaled: np.ndarray):
        """Full unscaled step (Δs (m+1, nx), Δq) from a scaled Δỹ."""
        ds_scaled = self.node_offset + self.node_sensitivity @ dy_scaled
        n0 = self.free_index.size
        return ds_scaled * self.scale_s[None, :], dy_scaled[n0:] * self.scale_q


def _fold(raug: np.ndarray, rows: list) -> np.ndarray:
    """Triangular factor of vstack([raug, *rows]), shape (ncol, ncol)."""
    ncol = raug.shape[1]
    stacked = np.vstack([raug, *rows])
    r = np.linalg.qr(stacked, mode="r")
    if r.shape[0] < ncol:  # fewer rows than columns so far
        r = np.vstack([r, np.zeros((ncol - r.shape[0], ncol))])
    return r


def _block(res, d_s, d_q, sens, offset, scale_s, scale_q) -> np.ndarray:
    """Rows [A_k  b_k] of one residual block at a node with sensitivity B_k
    (``sens``) and offset a_k, in scaled variables."""
    res = np.asarray(res, dtype=float).ravel()
    nx, nq, ny = scale_s.size, scale_q.size, sens.shape[1]
    if res.size == 0:
        return np.empty((0, ny + 1))
    d_s = np.asarray(d_s, dtype=float).reshape(res.size, nx) * scale_s
    d_q = np.asarray(d_q, dtype=float).reshape(res.size, nq) * scale_q
    block = np.empty((res.size, ny + 1))
    block[:, :ny] = d_s @ sens
    block[:, ny - nq:ny] += d_q
    block[:, ny] = res + d_s @ offset
    return block


class _Folder:
    """Triangular factor of row blocks stacked as they come, folded by QR
    whenever ``fold_rows`` rows are pending."""

    def __init__(self, ncol: int, fold_rows: int):
        self.raug = np.zeros((0, ncol))
        self.pending: list = []
        self.pending_rows = 0
        self.rows = 0
        self.fold_rows = fold_rows

    def add(self, block: np.ndarray) -> None:
        if block.shape[0] == 0:
            return
        self.pending.append(block)
        self.pending_rows += block.shape[0]
        self.rows += block.shape[0]
        if self.pending_rows >= self.fold_rows:
            self.raug = _fold(self.raug, self.pending)
            self.pending, self.pending_rows = [], 0

    def factor(self) -> np.ndarray:
        """The (ncol, ncol) factor of every row added (zero rows padded)."""
        ncol = self.raug.shape[1]
        raug = self.raug
        if self.pending or raug.shape[0] == 0:
            raug = _fold(raug, self.pending)
        if raug.shape[0] < ncol:
            raug = np.vstack([raug, np.zeros((ncol - raug.shape[0], ncol))])
        return raug


def condense(lin: ShootingLinearization, s0_free: np.ndarray,
             scale_s: np.ndarray, scale_q: np.ndarray,
             fold_rows: int = 2048) -> CondensedProblem:
    """Eliminate the interior nodes and matching conditions (see module doc)."""
    s0_free = np.asarray(s0_free, dtype=bool)
    scale_s = np.asarray(scale_s, dtype=float)
    scale_q = np.asarray(scale_q, dtype=float)
    G = np.asarray(lin.G, dtype=float)
    P = np.asarray(lin.P, dtype=float)
    defect = np.asarray(lin.defect, dtype=float)
    m, nx = defect.shape if defect.ndim == 2 else (0, scale_s.size)
    nq = scale_q.size
    free_index = np.flatnonzero(s0_free)
    n0 = free_index.size
    ny = n0 + nq

    inv_s = 1.0 / scale_s
    offset = np.zeros((m + 1, nx))
    sens = np.zeros((m + 1, nx, ny))
    sens[0, free_index, np.arange(n0)] = 1.0
    for k in range(m):
        g_scaled = G[k] * (inv_s[:, None] * scale_s[None, :])
        offset[k + 1] = defect[k] * inv_s + g_scaled @ offset[k]
        sens[k + 1] = g_scaled @ sens[k]
        sens[k + 1, :, n0:] += P[k] * (inv_s[:, None] * scale_q[None, :])

    folder = _Folder(ny + 1, max(fold_rows, 4 * (ny + 1)))
    for k in range(m):
        folder.add(_block(lin.residuals[k], lin.dr_ds[k], lin.dr_dq[k], sens[k], offset[k],
                          scale_s, scale_q))
    folder.add(_block(lin.prior, lin.prior_ds0, lin.prior_dq, sens[0], offset[0],
                      scale_s, scale_q))
    raug = folder.factor()

    return CondensedProblem(
        R=raug[:ny, :ny].copy(), z=raug[:ny, ny].copy(),
        rho2=float(raug[ny, ny] ** 2), node_offset=offset,
        node_sensitivity=sens, n_residuals=folder.rows,
        free_index=free_index, scale_s=scale_s, scale_q=scale_q)


def weighted_rows(lin: ShootingLinearization, power: float = 1.0) -> ShootingLinearization:
    """The linearization with every data residual row multiplied by w**power,
    w its noise scale (priors unchanged): its condensed Gram matrix is
    A'W^(2 power)A."""
    from dataclasses import replace

    w = [np.asarray(x, dtype=float).ravel() ** power for x in lin.noise_scale]
    return replace(
        lin, residuals=[np.asarray(r) * wk for r, wk in zip(lin.residuals, w)],
        dr_ds=[np.asarray(d) * wk[:, None] for d, wk in zip(lin.dr_ds, w)],
        dr_dq=[np.asarray(d) * wk[:, None] for d, wk in zip(lin.dr_dq, w)],
        noise_scale=None)


def linearized_residual_change(lin: ShootingLinearization, ds: np.ndarray,
                               dq: np.ndarray) -> np.ndarray:
    """J Δ for an unscaled full step (Δs, Δq), stacked like residual_vector."""
    parts = []
    for k in range(len(lin.residuals)):
        n = np.asarray(lin.residuals[k]).size
        if n == 0:
            continue
        nx, nq = ds.shape[1], dq.size
        parts.append(np.asarray(lin.dr_ds[k]).reshape(n, nx) @ ds[k]
                     + np.asarray(lin.dr_dq[k]).reshape(n, nq) @ dq)
    n = np.asarray(lin.prior).size
    if n:
        parts.append(np.asarray(lin.prior_ds0).reshape(n, ds.shape[1]) @ ds[0]
                     + np.asarray(lin.prior_dq).reshape(n, dq.size) @ dq)
    return np.concatenate(parts) if parts else np.zeros(0)
