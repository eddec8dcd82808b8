"""One batched RKF4(5) step and the evaluation of the rhs for a batch.

Batch layout: a *group* is one nominal trajectory plus ``nd`` sensitivity
directions.  Nominal arrays are (n_states, n); directions (n_states, nd, n).

Sensitivities are computed from the variational equations (seed 4.39a/c)
with *directional finite differences of the rhs*:

    d/dt D = f_x D + f_p e  ~=  (f(t, x + eps D, p + eps e) - f(t, x, p)) / eps

for each direction (D, e) -- columns of G_x (e = 0, D(t0) = I) and of G_p
(e = unit vector of the parameter, D(t0) = 0).  The augmented system is
integrated by the *same* RK step as the nominal solution, with stage
directions D_i = D + h sum_j B_ij KD_j, so this equals internal numerical
differentiation (seed 4.4.2, eq. 4.38) of the RK scheme while storing the
directions themselves (no cancellation in x_perturbed - x_nominal).  Step
sizes and switching decisions come from the nominal trajectory only.
``eps`` is chosen per stage and column so the perturbation is about
sqrt(machine eps) relative to each component:

    eps = FD_STEP / max( max_i |D_i| / (1 + |x_i|), max_j |e_j| / (1 + |p_j|) ).

Every model call gets the nominal columns followed by all direction columns
of the batch, so one call per stage serves all trajectories and directions.
"""

from __future__ import annotations

import numpy as np

from qfit.integrate.tableau import HORN_THREE_FIFTHS, RKF45

FD_STEP = 1.4901161193847656e-08  # sqrt(machine epsilon)

ALPHA, B, C4, C5 = RKF45.as_float()
C_ERR = C5 - C4
W35 = np.array([float(w) for w in HORN_THREE_FIFTHS])


def direction_eps(x, D, p_term):
    """eps (nd, n) for directions D (nx, nd, n) at nominal x (nx, n);
    ``p_term`` (nd, n) = max_j |e_j|/(1+|p_j|) of each direction."""
    if D.shape[0]:
        size = np.max(np.abs(D) / (1.0 + np.abs(x))[:, None, :], axis=0)
        size = np.maximum(size, p_term)
    else:
        size = p_term
    return FD_STEP / np.where(size > 0, size, 1.0)


class BatchRHS:
    """f and its directional derivatives for a batch, one model call.

    ``p`` (np, N) and ``E`` (np, nd) are fixed for an integration; calls take
    ``cols`` (indices of the trajectories in the call) to select from them.
    """

    def __init__(self, model, control, p, E):
        self.model = model
        self.control = control
        self.p = p
        self.E = E  # (np, nd) parameter part of each direction, or None
        self.nd = 0 if E is None else E.shape[1]
        self.n_calls = 0
        if E is not None and self.nd:
            self.p_term = np.max(np.abs(E)[:, :, None] / (1.0 + np.abs(p))[:, None, :], axis=0) \
                if p.shape[0] else np.zeros((self.nd, p.shape[1]))
        else:
            self.p_term = None

    def controls(self, t):
        if self.control is None:
            return np.zeros((self.model.n_controls, t.shape[0]))
        return np.asarray(self.control(t), dtype=float).reshape(-1, t.shape[0])

    def perturbed(self, cols, x, D, t):
        """Columns for one model call: (t, x, p, u, eps) with nominal columns
        first, then the nd*n direction columns (direction-major)."""
        n = x.shape[1]
        p = self.p[:, cols]
        u = self.controls(t)
        if self.nd == 0:
            return t, x, p, u, None
        nd = self.nd
        eps = direction_eps(x, D, self.p_term[:, cols])
        xd = x[:, None, :] + eps[None] * D
        pd = p[:, None, :] + eps[None] * self.E[:, :, None]
        tt = np.concatenate([t, np.tile(t, nd)])
        xx = np.concatenate([x, xd.reshape(x.shape[0], nd * n)], axis=1)
        pp = np.concatenate([p, pd.reshape(p.shape[0], nd * n)], axis=1)
        uu = np.concatenate([u, np.tile(u, (1, nd))], axis=1)
        return tt, xx, pp, uu, eps

    def __call__(self, cols, t, x, D, sign):
        """(f (nx, n), FD (nx, nd, n) or None)."""
        n = x.shape[1]
        nominal_only = D is None or self.nd == 0
        if nominal_only:
            tt, xx, pp, uu, ss = t, x, self.p[:, cols], self.controls(t), sign
        else:
            tt, xx, pp, uu, eps = self.perturbed(cols, x, D, t)
            ss = None if sign is None else np.concatenate([sign, np.tile(sign, (1, self.nd))], axis=1)
        self.n_calls += 1
        F = self.model.eval_rhs(tt, xx, pp, uu, ss)
        if nominal_only:
            return F, None
        f = F[:, :n]
        FD = (F[:, n:].reshape(x.shape[0], self.nd, n) - f[:, None, :]) / eps[None]
        return f, FD


def rk_step(rhs, cols, t, h, x, k1, D, KD1, sign):
    """One RKF4(5) step of length h (n,) for the trajectories ``cols``.

    Returns (x5, D5, est, x35, D35): the 5th-order solution, its directions,
    the embedded error estimate (eq. 4.14) and Horn's eta_3/5 (eq. 4.55)."""
    K = [k1]
    KD = [KD1]
    with_d = D is not None
    hd = h[None, None, :] if with_d else None
    for i in range(1, 6):
        acc = B[i, 0] * K[0]
        for j in range(1, i):
            if B[i, j] != 0.0:
                acc = acc + B[i, j] * K[j]
        xi = x + h * acc
        Di = None
        if with_d:
            accd = B[i, 0] * KD[0]
            for j in range(1, i):
                if B[i, j] != 0.0:
                    accd = accd + B[i, j] * KD[j]
            Di = D + hd * accd
        ki, kdi = rhs(cols, t + ALPHA[i] * h, xi, Di, sign)
        K.append(ki)
        KD.append(kdi)

    def combine(weights, base, stages, hh):
        acc = None
        for w, k in zip(weights, stages):
            if w != 0.0:
                acc = w * k if acc is None else acc + w * k
        return acc if base is None else base + hh * acc

    x5 = combine(C5, x, K, h)
    est = combine(C_ERR, None, K, h) * h
    x35 = combine(W35, x, K, h)
    D5 = D35 = None
    if with_d:
        D5 = combine(C5, D, KD, hd)
        D35 = combine(W35, D, KD, hd)
    return x5, D5, est, x35, D35
