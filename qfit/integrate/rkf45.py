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
directions themselves (no cancellation in x_perturbed - x_nominal).  The
stage states are formed in the perturbed form x_i + eps D_i = (x + eps D) +
h sum_j B_ij (k_j + eps KD_j), together with the nominal ones (see
:func:`_rk_step_with_directions`); the directions at the step end come from
the difference quotients KD_j, D5 = D + h sum_j c_j KD_j.  Step
sizes and switching decisions come from the nominal trajectory only.
``eps`` is chosen per step and column, from the directions at the start of
the step, so the perturbation is about sqrt(machine eps) relative to each
component:

    eps = FD_STEP / max( max_i |D_i| / (1 + |x_i|), max_j |e_j| / (1 + |p_j|) ).

All five inner stages of a step use that eps (the stage directions differ
from D by O(h), so the perturbation stays of the same size); the parameter
columns p + eps e are then built once per step too.  Per stage this leaves
the state columns x_i + eps D_i, one model call and the difference quotient,
which matters for small problems, where numpy's per-call overhead, not
arithmetic, is the cost.

Every model call gets the nominal columns followed by all direction columns
of the batch, so one call per stage serves all trajectories and directions.
"""

from __future__ import annotations

import math

import numpy as np

from qfit.integrate.tableau import RKF45

FD_STEP = 1.4901161193847656e-08  # sqrt(machine epsilon)
#: directions smaller than this take eps = FD_STEP (as zero ones do)
TINY_DIRECTION = 1e-290

ALPHA, B, C4, C5, W35 = RKF45.as_float()   # W35: Horn's eta_3/5 weights
C_ERR = C5 - C4


#: directions with more elements than this are sized state by state
_ROW_BY_ROW_ABOVE = 1 << 16


def direction_eps(x, D, p_term):
    """eps (nd, n) for directions D (nx, nd, n) at nominal x (nx, n);
    ``p_term`` (nd, n) = max_j |e_j|/(1+|p_j|) of each direction."""
    if D.size > _ROW_BY_ROW_ABOVE:
        # large (dense output at many times): state by state, so that no
        # temporary of D's size is made (the same maximum)
        size = np.abs(D[0])
        size /= 1.0 + np.abs(x[0])
        row = np.empty_like(size)
        for i in range(1, D.shape[0]):
            np.abs(D[i], out=row)
            row /= 1.0 + np.abs(x[i])
            np.maximum(size, row, out=size)
        np.maximum(size, p_term, out=size)
    elif D.shape[0]:
        # ufunc methods, not np.max: its Python wrapper costs more than the
        # arithmetic on the small batches of a small problem
        size = np.abs(D)
        size /= (1.0 + np.abs(x))[:, None, :]
        size = np.maximum.reduce(size, axis=0)
        np.maximum(size, p_term, out=size)
    else:
        size = p_term
    # a subnormal size would make eps overflow (and the directions NaN)
    return FD_STEP / np.where(size > TINY_DIRECTION, size, 1.0)


def perturbed_columns(v, V, eps, out):
    """The wide layout of a model call into ``out`` (nx, (nd+1) n): the
    nominal columns v (nx, n), then v + eps V direction by direction
    (V (nx, nd, n), eps (nd, n))."""
    nx, n = v.shape
    out[:, :n] = v
    directions = out[:, n:].reshape(nx, V.shape[1], n)
    np.multiply(eps[None], V, out=directions)
    directions += v[:, None, :]
    return out


class BatchRHS:
    """f and its directional derivatives for a batch, one model call.

    ``p`` (np, N) and ``E`` (np, nd) are fixed for an integration; calls take
    ``cols`` (indices of the trajectories in the call) to select from them.
    The selection of the last ``cols`` array is cached (by identity: the
    integrator passes the same array for all stages of a step).
    """

    def __init__(self, model, control, p, E):
        self.model = model
        self.control = control
        self.p = p
        self.E = E  # (np, nd) parameter part of each direction, or None
        self.nd = 0 if E is None else E.shape[1]
        self.n_calls = 0
        #: the size below which a state counts as zero, for the difference
        #: steps of an implicit method's Jacobian (qfit.integrate.rodas)
        self.state_floor = 1.0
        self._cols = None
        self._sel = None
        self._p_block = None
        self._repeat_n = -1
        self._repeat = None
        self._no_controls = {}
        if E is not None and self.nd:
            self.p_term = np.max(np.abs(E)[:, :, None] / (1.0 + np.abs(p))[:, None, :], axis=0) \
                if p.shape[0] else np.zeros((self.nd, p.shape[1]))
            # E has one nonzero per parameter direction (a unit vector):
            # p + eps * E then changes one row only (exactly as the product)
            nz_row, nz_dir = np.nonzero(E)
            self._e_rows, self._e_dirs, self._e_vals = nz_row, nz_dir, E[nz_row, nz_dir]
        else:
            self.p_term = None

    def controls(self, t):
        if self.control is None:
            # a model without controls (integrate checks that): one (0, n)
            # array per n serves every call, it has nothing to overwrite
            n = t.shape[0]
            if n not in self._no_controls:
                self._no_controls[n] = np.zeros((0, n))
            return self._no_controls[n]
        return np.asarray(self.control(t), dtype=float).reshape(-1, t.shape[0])

    def select(self, cols):
        """(p[:, cols], p_term[:, cols]), cached for the last cols array."""
        if cols is not self._cols:
            self._cols = cols
            pt = None if self.p_term is None else self.p_term[:, cols]
            self._sel = (self.p[:, cols], pt)
            self._p_block = None
        return self._sel

    def repeat_index(self, n):
        """Column index that repeats n columns nd + 1 times (as np.tile)."""
        if n != self._repeat_n:
            self._repeat_n = n
            self._repeat = np.tile(np.arange(n), self.nd + 1)
        return self._repeat

    def perturbation(self, cols, x, D, factor=1.0):
        """(eps (nd, n), parameter columns (np, (nd+1) n)) for directions D
        at x: the part of a model call's columns that one step shares;
        ``factor`` times the usual difference steps."""
        p, p_term = self.select(cols)
        eps = direction_eps(x, D, p_term)
        if factor != 1.0:
            eps = eps * factor
        n = x.shape[1]
        if self._p_block is None:
            # the parameters of the selected columns, repeated: built once
            # per selection, copied per step (the rows of E change below)
            self._p_block = p[:, self.repeat_index(n)]
        pp = self._p_block.copy()
        if self._e_rows.size:
            r, d = self._e_rows, self._e_dirs
            pp.reshape(p.shape[0], self.nd + 1, n)[r, d + 1] = \
                p[r] + eps[d] * self._e_vals[:, None]
        return eps, pp

    def keep_columns(self, perturbation, keep):
        """:meth:`perturbation` restricted to the columns ``keep`` (n,)."""
        eps, pp = perturbation
        npar, n = pp.shape[0], eps.shape[1]
        return eps[:, keep], pp.reshape(npar, self.nd + 1, n)[:, :, keep].reshape(npar, -1)

    def perturbed(self, cols, x, D, t, u=None, perturbation=None):
        """Columns for one model call: (t, x, p, u, eps) with nominal columns
        first, then the nd*n direction columns (direction-major)."""
        n = x.shape[1]
        if u is None:
            u = self.controls(t)
        if self.nd == 0:
            return t, x, self.select(cols)[0], u, None
        eps, pp = self.perturbation(cols, x, D) if perturbation is None else perturbation
        nx, nd = x.shape[0], self.nd
        xx = perturbed_columns(x, D, eps, np.empty((nx, (nd + 1) * n)))
        rep = self.repeat_index(n)
        return t[rep], xx, pp, u[:, rep], eps

    def __call__(self, cols, t, x, D, sign, u=None, perturbation=None):
        """(f (nx, n), FD (nx, nd, n) or None).  ``u``: the controls at t if
        the caller has them; ``perturbation``: :meth:`perturbation` of the
        step (default: from x and D)."""
        n = x.shape[1]
        nominal_only = D is None or self.nd == 0
        if nominal_only:
            p = self.select(cols)[0]
            tt, xx, pp, uu, ss = t, x, p, (self.controls(t) if u is None else u), sign
        else:
            tt, xx, pp, uu, eps = self.perturbed(cols, x, D, t, u, perturbation)
            ss = None if sign is None else sign[:, self.repeat_index(n)]
        self.n_calls += 1
        F = self.model.eval_rhs(tt, xx, pp, uu, ss)
        if nominal_only:
            return F, None
        f = F[:, :n]
        FD = F[:, n:].reshape(x.shape[0], self.nd, n)
        FD -= f[:, None, :]
        FD /= eps[None]
        return f, FD


#: Nominal sums (stages and outputs) are accumulated row by row as the stages
#: come in: accumulator rows 0..4 hold the increments of stages 2..6, rows
#: 5, 6, 7 the sums of x5, eta_3/5 and the error estimate.  When k_j is known
#: it is added to every row with a nonzero weight for it, so each row is
#: formed term by term in index order, acc = w_j0 k_j0, acc = acc + w_j k_j
#: (bitwise the textbook sums), but with one multiply and one add per stage
#: for all rows at once.  The direction sums are matrix products.
_OUT_ROWS = [C5, W35, C_ERR]
_ACC_W = np.array([[B[i, j] for j in range(6)] for i in range(1, 6)] +
                  [[w[j] for j in range(6)] for w in _OUT_ROWS])      # (8, 6)
_N_ACC = _ACC_W.shape[0]


def _acc_plan(W):
    """Per stage j: runs (lo, hi, first, weights (hi-lo, 1, 1)) of
    consecutive accumulator rows with a nonzero weight for k_j; ``first``:
    the term starts the row (multiply) rather than adding to it."""
    started = np.zeros(W.shape[0], dtype=bool)
    plan = []
    for j in range(W.shape[1]):
        runs = []
        r = 0
        while r < W.shape[0]:
            if W[r, j] == 0.0:
                r += 1
                continue
            first = not started[r]
            lo = r
            while r < W.shape[0] and W[r, j] != 0.0 and (not started[r]) == first:
                r += 1
            runs.append((lo, r, first, W[lo:r, j].copy()[:, None, None]))
        for lo, hi, _, _ in runs:
            started[lo:hi] = True
        plan.append(runs)
    return plan


_PLAN = _acc_plan(_ACC_W)
_OUT_WD = np.stack([C5, W35])


def _accumulate(plan, A, T, j, kj):
    """Add the terms of k_j to the accumulator rows of ``plan`` (see _PLAN)."""
    for lo, hi, first, wts in plan[j]:
        if first:
            np.multiply(wts, kj, out=A[lo:hi])
        else:
            t = T[:hi - lo]
            np.multiply(wts, kj, out=t)
            A[lo:hi] += t


_ALPHA_INNER = ALPHA[1:, None]


def stage_inputs(rhs, t, h):
    """Times (5, n) and controls (n_controls, 5, n) of the stages 2..6 of
    steps of length h (n,) from t (n,), in one control call: t + alpha_i h
    elementwise as a stage at a time would form it."""
    ts = _ALPHA_INNER * h
    ts += t
    u = rhs.controls(ts.reshape(-1))
    return ts, u.reshape(u.shape[0], 5, t.shape[0])


def rk_step(rhs, cols, t, h, x, k1, D, KD1, sign, perturbation=None, probe=None):
    """One RKF4(5) step of length h (n,) for the trajectories ``cols``;
    ``perturbation``: :meth:`BatchRHS.perturbation` at (x, D) if the caller
    has it (else computed here); ``probe``: an object that receives the
    state g5 and rhs value k5 of stage 5 (the stiffness test,
    :mod:`qfit.integrate.failure`).

    Returns (x5, D5, est, x35, D35): the 5th-order solution, its directions,
    the embedded error estimate (eq. 4.14) and Horn's eta_3/5 (eq. 4.55).
    x5, x35 and est are rows of one fresh (3, nx, n) block.  The error
    estimate of a column with a stage that is not finite is NaN, which the
    error control rejects: the state of stage 6, x + h sum_j B_6j k_j, has a
    nonzero weight for every k_j of the stages before it, and k6 enters
    the error estimate (and, for the directions, D5)."""
    if D is not None and rhs.nd:
        return _rk_step_with_directions(rhs, cols, t, h, x, k1, D, KD1, sign, perturbation,
                                        probe)
    nx, n = x.shape
    A = np.empty((_N_ACC, nx, n))
    T = np.empty((_N_ACC, nx, n))
    ts, us = stage_inputs(rhs, t, h)
    p = rhs.select(cols)[0]
    model = rhs.model
    _accumulate(_PLAN, A, T, 0, k1)
    for i in range(1, 6):
        xi = A[i - 1]
        xi *= h
        xi += x
        rhs.n_calls += 1       # the nominal call of BatchRHS, without its wrapper
        ki = model.eval_rhs(ts[i - 1], xi, p, us[:, i - 1], sign)
        if i == 4 and probe is not None:
            probe.g5, probe.k5 = A[3], ki
        _accumulate(_PLAN, A, T, i, ki)
    out = A[5:8]
    out *= h
    out[:2] += x
    # the state of stage 6 (see the doc); a sum that overflows is checked in full
    if not math.isfinite(np.add.reduce(A[4], axis=None)):
        out[2][:, ~np.isfinite(A[4]).all(axis=0)] = np.nan
    return out[0], None, out[2], out[1], None


_PLAN_STAGES = _acc_plan(_ACC_W[:5])
_PLAN_OUTPUTS = _acc_plan(_ACC_W[5:])


def _rk_step_with_directions(rhs, cols, t, h, x, k1, D, KD1, sign, perturbation, probe):
    """rk_step with sensitivity directions, in the *wide* layout of a model
    call: nominal columns, then the perturbed states x + eps D of every
    direction (eps of :meth:`BatchRHS.perturbation`, fixed for the step).

    With eps fixed, the stage of the perturbed trajectory is exactly the
    perturbed stage of the directions, x_i + eps D_i = (x + eps D) +
    h sum_j B_ij (k_j + eps KD_j) with k_j + eps KD_j = f(x_j + eps D_j), so
    the stages of all columns are formed together, as for nominal
    trajectories, and the difference quotients KD_j = (f(x_j + eps D_j) -
    k_j) / eps are taken once per step for the outputs D5 and D35.  The
    nominal columns go through the same operations in the same order as in
    the nominal-only step, so the nominal solution is bitwise the same with
    and without sensitivities.  Per stage this is a handful of numpy calls
    on one array, which is what matters for small problems."""
    nx, n = x.shape
    nd = D.shape[1]
    eps, pp = rhs.perturbation(cols, x, D) if perturbation is None else perturbation
    rep = rhs.repeat_index(n)
    wide = (nd + 1) * n
    X = perturbed_columns(x, D, eps, np.empty((nx, wide)))
    K = np.empty((6, nx, wide))          # f at the stages, all columns
    perturbed_columns(k1, KD1, eps, K[0])
    h_wide = h[rep]
    sign_wide = None if sign is None else sign[:, rep]
    S = np.empty((5, nx, wide))          # stage increments, all columns
    TS = np.empty((5, nx, wide))
    A = np.empty((3, nx, n))             # x5, eta_3/5 and error increments, nominal
    TA = np.empty((3, nx, n))
    _accumulate(_PLAN_STAGES, S, TS, 0, K[0])
    _accumulate(_PLAN_OUTPUTS, A, TA, 0, k1)
    ts, us = stage_inputs(rhs, t, h)
    ts, us = ts[:, rep], us[:, :, rep]
    model = rhs.model
    for i in range(1, 6):
        Xi = S[i - 1]
        Xi *= h_wide
        Xi += X
        rhs.n_calls += 1
        Ki = model.eval_rhs(ts[i - 1], Xi, pp, us[:, i - 1], sign_wide)
        K[i] = Ki
        if i < 5:
            _accumulate(_PLAN_STAGES, S, TS, i, K[i])
        _accumulate(_PLAN_OUTPUTS, A, TA, i, K[i, :, :n])
    if probe is not None:
        probe.g5, probe.k5 = S[3][:, :n], K[4, :, :n]
    A *= h
    A[:2] += x
    # the state of stage 6 (all columns) carries k1..k5; the directions of k6
    # enter D5 only (the nominal k6 enters the error estimate)
    if not (math.isfinite(np.add.reduce(S[4], axis=None))
            and math.isfinite(np.add.reduce(K[5, :, n:], axis=None))):
        bad = ~(np.isfinite(S[4]).all(axis=0) & np.isfinite(K[5]).all(axis=0))
        A[2][:, bad.reshape(nd + 1, n).any(axis=0)] = np.nan
    KD = np.empty((6, nx, nd, n))
    KD[0] = KD1
    np.subtract(K[1:, :, n:].reshape(5, nx, nd, n), K[1:, :, None, :n], out=KD[1:])
    KD[1:] /= eps[None, None]
    RD = (_OUT_WD @ KD.reshape(6, nx * nd * n)).reshape(2, nx, nd, n)
    RD *= h[None, None, :]
    D5 = RD[0]
    D5 += D
    D35 = RD[1]
    D35 += D
    return A[0], D5, A[2], A[1], D35
