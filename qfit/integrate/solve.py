"""The integration loop (seed Algorithm 4.2, RKFSWT) for a batch.

``integrate`` advances N independent trajectories together: each has its own
t0, t1 and step size; every loop iteration attempts one step for all
trajectories still running (masked accept/reject, no Python loop over
trajectories).  Per iteration:

 1. RKF4(5) step of the active trajectories (5 rhs calls: stages 2..6);
    error norm and step-size control on the nominal solutions only.
 2. For accepted steps: k1 at the new point (1 rhs call; needed by the next
    step and by the interpolant, eq. 4.57), then the switching functions.
 3. Crossings are located by Brent on the dense output; those steps are
    recomputed with the shortened length, then the switch fires: jump,
    mode flip, sensitivity update (see :mod:`qfit.integrate.switches`).
 4. The accepted piece is stored for dense output.

Sensitivities (``sensitivities=True``) follow the nominal steps as
directional variational equations (see :mod:`qfit.integrate.rkf45`).

Conventions: a switch found within a tolerance of t1 fires at t1: x_end and
sign_end are post-switch, while dense output at t1 gives the pre-switch
(left) limit.  At an interior switch time dense output gives the post-switch
(right) piece.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import ModelError
from qfit.integrate.control import StepSizeController, initial_step, scaled_error_norm
from qfit.integrate.rkf45 import BatchRHS, direction_eps, rk_step
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import TIME_FD, SwitchContext, brent_roots, fire_switches
from qfit.integrate.tableau import interpolant_weights

#: consecutive switches of one trajectory closer than this (times the interval
#: length) belong to one burst; more than MAX_BURST of them is chattering
BURST_WINDOW = 1e-6
MAX_BURST = 64
#: roots closer than this (times max(1, |t|, span)) are simultaneous switches
SIMULTANEOUS = 1e-11
#: park-and-batch: a step with a crossing is not handled at once; the
#: trajectory is parked (its state is left as it was, so the next iteration
#: recomputes the very same step bitwise) until PARK_FRACTION of the running
#: trajectories are parked, one has waited PARK_AGE iterations, or all are
#: parked; then all parked crossings are located and fired in one batch.
#: Per-trajectory arithmetic does not depend on the batch, so results are
#: unchanged; switch handling runs on fewer, larger batches.
PARK_FRACTION = 0.3
PARK_AGE = 12


#: dense-output stores up to this many values are joined by concatenation
_SMALL_JOIN = 1 << 18


class _Store:
    """Accepted pieces for dense output.

    Per piece: trajectory, start time, length, modes, and the interpolation
    data V = (y_k, h k1, y_k+1, h k1_new, eta_3/5) (5, nx) and for
    sensitivities VD (5, nx, nd).  Each :meth:`add` writes its pieces into
    one fresh chunk laid out like the working arrays, (5, nx, m) and
    (5, nx, nd, m) (contiguous copies, no per-step stacking);
    :meth:`arrays` transposes and joins them once, on first use."""

    def __init__(self, nx, nsw, nd, N, sign_dtype=float):
        self.nx, self.nsw, self.nd = nx, nsw, nd
        # modes are stored as int8 when they are all +-1 (exact; a quarter
        # of the memory of the pieces' time data)
        self.sign_dtype = sign_dtype
        self.traj, self.t, self.h, self.sign = [], [], [], []
        self.V, self.VD = [], []
        self.n = 0

    def add(self, traj, t, h, sign, x, k1, x5, k1n, x35, D, KD1, D5, KD1n, D35, idx=None):
        """Store the pieces of columns ``idx`` (None: all) of the given
        arrays (pieces of length h <= 0 are skipped).  Everything is copied."""
        if idx is None:
            keep = h > 0
            if not keep.all():
                idx = np.flatnonzero(keep)
        else:
            keep = h[idx] > 0
            if not keep.all():
                idx = idx[keep]
        nx, nd = self.nx, self.nd if D is not None else 0
        if idx is None:
            n = traj.size
            traj, t, h, sign = np.array(traj, dtype=np.int64), np.array(t), np.array(h), \
                np.array(sign, dtype=self.sign_dtype)
            # the chunk (5, nx, n) in the layout of the working arrays
            # (arrays() transposes it into (n, 5, nx) when joining)
            S = np.empty((5, nx, n))
            S[0] = x
            np.multiply(k1, h, out=S[1])
            S[2] = x5
            np.multiply(k1n, h, out=S[3])
            S[4] = x35
            if nd:
                SD = np.empty((5, nx, nd, n))
                SD[0] = D
                np.multiply(KD1, h, out=SD[1])
                SD[2] = D5
                np.multiply(KD1n, h, out=SD[3])
                SD[4] = D35
        else:
            n = idx.size
            if n == 0:
                return
            traj = traj[idx].astype(np.int64, copy=False)
            t, h = t[idx], h[idx]
            sign = sign.take(idx, axis=1).astype(self.sign_dtype, copy=False)
            S = np.empty((5, nx, n))
            np.take(x, idx, axis=1, out=S[0], mode="clip")
            np.take(k1, idx, axis=1, out=S[1], mode="clip")
            S[1] *= h
            np.take(x5, idx, axis=1, out=S[2], mode="clip")
            np.take(k1n, idx, axis=1, out=S[3], mode="clip")
            S[3] *= h
            np.take(x35, idx, axis=1, out=S[4], mode="clip")
            if nd:
                SD = np.empty((5, nx, nd, n))
                np.take(D, idx, axis=2, out=SD[0], mode="clip")
                np.take(KD1, idx, axis=2, out=SD[1], mode="clip")
                SD[1] *= h
                np.take(D5, idx, axis=2, out=SD[2], mode="clip")
                np.take(KD1n, idx, axis=2, out=SD[3], mode="clip")
                SD[3] *= h
                np.take(D35, idx, axis=2, out=SD[4], mode="clip")
        self.traj.append(traj)
        self.t.append(t)
        self.h.append(h)
        self.sign.append(sign)
        self.V.append(S)
        if nd:
            self.VD.append(SD)
        self.n += n

    def arrays(self):
        """(V (P, 5, nx), VD (P, 5, nx, nd) or None) of all pieces in storage
        order."""
        def join(chunks, shape):
            if len(chunks) > 1 and self.n * int(np.prod(shape)) <= _SMALL_JOIN:
                # few elements in many chunks: two whole-array copies cost
                # less than a moveaxis per chunk
                return np.ascontiguousarray(np.moveaxis(np.concatenate(chunks, axis=-1), -1, 0))
            out = np.empty((self.n,) + shape)
            a = 0
            for c in chunks:
                m = c.shape[-1]
                out[a:a + m] = np.moveaxis(c, -1, 0)
                a += m
            return out
        V = join(self.V, (5, self.nx))
        VD = join(self.VD, (5, self.nx, self.nd)) if self.nd and self.VD else None
        self.V = self.VD = None
        return V, VD


def _as_batch(name, value, rows, n):
    a = np.asarray(value, dtype=float)
    if a.ndim == 1 and rows == 0 and a.size == 0:
        a = np.zeros((0, n))
    if a.shape != (rows, n):
        raise ValueError(f"{name} must have shape ({rows}, {n}), got {a.shape}")
    return a


def integrate(model, t0, t1, x0, p, control=None, sign0=None, rtol=1e-8, atol=1e-8,
              sensitivities=False, sens_params=None, max_steps=100_000, h_min=None,
              dense=True, controller=StepSizeController()):
    """Integrate N trajectories of ``model`` from t0 to t1 (see module doc).

    t0, t1: (N,); x0: (n_states, N); p: (n_params, N); control: callable
    t (N,) -> (n_controls, N) or None; sign0: (n_switches, N) initial modes or
    None (sign of sigma at t0, zero -> +1); sens_params: indices of parameter
    columns for G_p (None = all).  ``dense=False`` skips storing dense output.
    Returns a :class:`Solution`; raises IntegrationError on failure.
    """
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    t1 = np.atleast_1d(np.asarray(t1, dtype=float))
    N = t0.shape[0]
    if t1.shape != (N,):
        raise ValueError(f"t0 and t1 must have the same shape (N,), got {t0.shape} and {t1.shape}")
    if np.any(t1 < t0):
        raise ValueError("integrate needs t1 >= t0 for every trajectory")
    nx, npar, nsw = model.n_states, model.n_params, model.n_switches
    x0 = _as_batch("x0", x0, nx, N)
    p = _as_batch("p", p, npar, N)
    if control is None and model.n_controls:
        raise ModelError(f"model {model.name} has controls {', '.join(model.controls)} "
                         f"but no control input was given")

    if sensitivities:
        sens_params = np.arange(npar) if sens_params is None else np.asarray(sens_params, int).reshape(-1)
        nd = nx + sens_params.size
        E = np.zeros((npar, nd))
        E[sens_params, nx + np.arange(sens_params.size)] = 1.0
        D = np.zeros((nx, nd, N))
        D[np.arange(nx), np.arange(nx), :] = 1.0
    else:
        sens_params = np.zeros(0, int)
        nd, E, D = 0, None, None
    rhs = BatchRHS(model, control, p, E)
    span = t1 - t0
    span_scale = np.maximum(span, 1e-300)
    if h_min is None:
        h_min_arr = 64 * np.finfo(float).eps * np.maximum(np.maximum(np.abs(t0), np.abs(t1)), span)
    else:
        h_min_arr = np.full(N, float(h_min))
    sim_tol = SIMULTANEOUS * np.maximum(1.0, np.maximum(np.abs(t1), span))
    ctx = SwitchContext(model, rhs, p, E, span_scale)

    all_cols = np.arange(N)
    breakpoints = np.asarray(getattr(control, "breakpoints", np.zeros(0)), dtype=float).reshape(-1)
    if nsw:
        sigma0 = model.eval_switch(t0, x0, p, rhs.controls(t0))
        side = np.where(sigma0 >= 0, 1.0, -1.0)
        sign = side.copy() if sign0 is None else _as_batch("sign0", sign0, nsw, N).copy()
    else:
        side = np.zeros((0, N))
        sign = np.zeros((0, N))
    X = x0.copy()
    K1, KD1 = rhs(all_cols, t0, X, D, sign)
    h = initial_step(K1, X, lambda hh: rhs(all_cols, t0 + hh, X + hh * K1, None, sign)[0],
                     span, rtol, atol)
    attempts = np.zeros(N, dtype=np.int64)
    accepted_steps = np.zeros(N, dtype=np.int64)
    ev_traj, ev_t, ev_sw = [], [], []
    store = None
    if dense:
        unit = bool(np.all(np.abs(sign) == 1.0))  # modes stay +-1 (they only flip)
        store = _Store(nx, nsw, nd, N, np.int8 if unit else float)

    # The running trajectories live in compact working arrays (columns w of
    # the full arrays); they are written back and compacted only when some
    # finish.  Per-trajectory arithmetic is the same whatever the batch.
    w = np.flatnonzero(span > 0)
    tw, hw = t0[w], h[w]
    Xw, K1w, sw, sidew = X[:, w], K1[:, w], sign[:, w], side[:, w]
    Dw = KD1w = None
    if nd:
        Dw, KD1w = D[:, :, w], KD1[:, :, w]
    t1w, hminw, scalew, simw = t1[w], h_min_arr[w], span_scale[w], sim_tol[w]
    attw = np.zeros(w.size, dtype=np.int64)
    accw = np.zeros(w.size, dtype=np.int64)
    lastw = np.full(w.size, -np.inf)
    burstw = np.zeros(w.size, dtype=np.int64)
    parkw = np.zeros(w.size, dtype=np.int64)   # iterations parked (0: not parked)
    any_parked = False
    pert = None   # BatchRHS.perturbation at (Xw, Dw), when known

    it = 0
    while w.size:
        n = w.size
        it += 1
        ta = tw
        if breakpoints.size:
            # end steps at kinks of the controls (sample times)
            nxt = np.searchsorted(breakpoints, ta, side="right")
            bp = breakpoints[np.minimum(nxt, breakpoints.size - 1)]
            target = np.where((nxt < breakpoints.size) & (bp < t1w), bp, t1w)
        else:
            target = t1w
        remaining = target - ta
        land = hw * (1.0 + 1e-6) >= remaining
        ha = np.where(land, remaining, hw)
        finish = (land & (target == t1w)) if breakpoints.size else land
        x5, D5, est, x35, D35 = rk_step(rhs, w, ta, ha, Xw, K1w, Dw, KD1w, sw, pert)
        err = scaled_error_norm(est, Xw, x5, rtol, atol)
        acc = err <= 1.0
        finite = np.isfinite(err)
        if not finite.all():
            acc &= finite
            err = np.where(finite, err, np.inf)
        fac = controller.factor(err, acc)
        if any_parked:
            # a parked trajectory repeats its (already counted) attempt
            attw += parkw == 0
        else:
            attw += 1
        if it > max_steps:  # no trajectory can have more attempts than iterations
            over = attw > max_steps
            if over.any():
                k = int(np.flatnonzero(over)[0])
                fail(IntegrationStatus.MAX_STEPS, w[k], ta[k], max_steps=max_steps)
        h_next = ha * fac
        rej = None
        if not acc.all():
            rej_mask = ~acc
            small = rej_mask & (h_next < hminw)
            if small.any():
                k = int(np.flatnonzero(small)[0])
                if not np.isfinite(Xw[:, k]).all() or not finite[k]:
                    fail(IntegrationStatus.NOT_FINITE, w[k], ta[k])
                fail(IntegrationStatus.STEP_UNDERFLOW, w[k], ta[k], h=h_next[k],
                     h_min=hminw[k])
            if not acc.any():
                hw = h_next
                continue
            rej = np.flatnonzero(rej_mask)

        # ---- accepted steps ------------------------------------------------
        # All working columns go on: the new working arrays are the step's
        # results, with the old values put back for the columns that do not
        # advance (rejected now, parked below).  A rejected column's k1 is
        # its old one, its switching functions are not looked at.
        tb = np.where(land, target, ta + ha)
        if rej is not None:
            tb[rej] = ta[rej]
            x5[:, rej] = Xw[:, rej]
            x35[:, rej] = Xw[:, rej]
            if nd:
                D5[:, :, rej] = Dw[:, :, rej]
        u_b = rhs.controls(tb)
        # the perturbation at the new point serves k1 there and the next
        # step's stages (dropped where a switch changes columns in place)
        pert_next = rhs.perturbation(w, x5, D5) if nd else None
        k1n, KD1n = rhs(w, tb, x5, D5, sw, u=u_b, perturbation=pert_next)
        if np.may_share_memory(k1n, x5):
            k1n = k1n.copy()  # written to below (a model may return its input)
        if rej is not None:
            k1n[:, rej] = K1w[:, rej]
            if nd:
                KD1n[:, :, rej] = KD1w[:, :, rej]
        any_cross = False
        if nsw:
            # sign check at the step end and at tau = 3/5, where the dense
            # output equals eta_3/5 exactly: catches many double crossings
            tmid = ta + 0.6 * ha
            pw = rhs.select(w)[0]
            sig = model.eval_switch(tb, x5, pw, u_b)
            sig_mid = model.eval_switch(tmid, x35, pw, rhs.controls(tmid))
            off_mid = sig_mid * sidew < 0
            cross = (sig * sidew < 0) | off_mid
            crossing = cross.any(axis=0)
            if rej is not None:
                crossing[rej] = False
            any_cross = bool(crossing.any())

        if any_cross:
            pert_next = None
        if not any_cross:
            # every accepted step is plain
            if store is not None:
                store.add(w, ta, ha, sw, Xw, K1w, x5, k1n, x35, Dw, KD1w, D5, KD1n, D35,
                          None if rej is None else np.flatnonzero(acc))
            if rej is None:
                accw += 1
                leave = finish
            else:
                accw += acc
                leave = finish & acc
        else:
            ic = np.flatnonzero(crossing)
            adv = acc & ~crossing
            if store is not None:
                store.add(w, ta, ha, sw, Xw, K1w, x5, k1n, x35, Dw, KD1w, D5, KD1n, D35,
                          np.flatnonzero(adv))
            accw += adv
            leave = finish & adv
            # park (see PARK_FRACTION); a parked trajectory that no longer
            # crosses cannot happen (same inputs, same step), but would
            # simply have advanced as a plain step above
            was = parkw[ic]
            parkw[:] = 0
            parkw[ic] = was + 1
            if (ic.size >= PARK_FRACTION * n or ic.size == n
                    or int(parkw[ic].max()) >= PARK_AGE):
                parkw[ic] = 0
                any_parked = False
                _cross(model, rhs, ctx, store, ic, ic, w, ta, ha, None, tmid, Xw, K1w,
                       x5, k1n, x35, sw, Dw, KD1w, D5, KD1n, D35, cross, off_mid, sig,
                       sig_mid, sidew, scalew, simw, t1w, lastw, burstw, tb, x5, k1n, sw, D5,
                       KD1n, h_next, h_next, accw, leave, nd, nsw, p, ev_traj, ev_t, ev_sw)
            else:
                # parked: the old state stays (the step is recomputed as is)
                any_parked = True
                tb[ic] = ta[ic]
                x5[:, ic] = Xw[:, ic]
                k1n[:, ic] = K1w[:, ic]
                h_next[ic] = hw[ic]
                if nd:
                    D5[:, :, ic] = Dw[:, :, ic]
                    KD1n[:, :, ic] = KD1w[:, :, ic]
        tw, Xw, K1w, hw = tb, x5, k1n, h_next
        pert = pert_next
        if nd:
            Dw, KD1w = D5, KD1n

        if leave.any():
            done = np.flatnonzero(leave)
            wd = w[done]
            X[:, wd] = Xw[:, done]
            sign[:, wd] = sw[:, done]
            if nd:
                D[:, :, wd] = Dw[:, :, done]
            accepted_steps[wd] = accw[done]
            attempts[wd] = attw[done]
            keep = np.flatnonzero(~leave)
            w = w[keep]
            tw, hw = tw[keep], hw[keep]
            Xw, K1w, sw, sidew = Xw[:, keep], K1w[:, keep], sw[:, keep], sidew[:, keep]
            if nd:
                Dw, KD1w = Dw[:, :, keep], KD1w[:, :, keep]
                if pert is not None:
                    pert = rhs.keep_columns(pert, keep)
            t1w, hminw, scalew, simw = t1w[keep], hminw[keep], scalew[keep], simw[keep]
            attw, accw, lastw, burstw = attw[keep], accw[keep], lastw[keep], burstw[keep]
            parkw = parkw[keep]

    events = []
    if ev_traj:
        et, etm, ej = np.concatenate(ev_traj), np.concatenate(ev_t), np.concatenate(ev_sw)
        order = np.lexsort((ej, etm, et))
        events = list(zip(et[order].tolist(), etm[order].tolist(), ej[order].tolist()))
    return Solution(model=model, t0=t0, t1=t1, x0=x0, p=p, control=control, rhs=rhs,
                    x_end=X, sign_end=sign, D_end=D, nd=nd, sens_params=sens_params,
                    store=store, events=events, n_steps=int(accepted_steps.sum()),
                    steps_per_trajectory=accepted_steps, n_attempts=int(attempts.sum()),
                    n_rhs=rhs.n_calls)


def _cross(model, rhs, ctx, store, ic, posc, cols, ta_a, hb, tb, tmid, xa, k1a, x5a, k1n, x35a,
           sab, Dq, KDq, D5a, KD1n, D35a, cross, off_mid, sig, sig_mid, sidew, scalew, simw,
           t1w, lastw, burstw, tw, Xw, K1w, sw, Dw, KD1w, hw, hn_a, accw, leave, nd, nsw, p,
           ev_traj, ev_t, ev_sw):
    """Steps with a switch: locate, shorten, fire.  ``ic``: their indices
    among the accepted steps, ``posc``: their positions in the working set
    (whose arrays are updated in place)."""
    cc = cols[ic]
    tc0, hc = ta_a[ic], hb[ic]
    xc0, k1c0, x5c, k1nc, x35c = xa[:, ic], k1a[:, ic], x5a[:, ic], k1n[:, ic], x35a[:, ic]
    side_c0 = sidew[:, posc]
    scale_c = scalew[posc]
    cross_c = cross[:, ic]
    pair_sw, pair_k = np.nonzero(cross_c)              # switch index, column in ic
    V = np.stack([xc0, hc * k1c0, x5c, hc * k1nc, x35c])  # (5, nx, m)
    pcols = cc[pair_k]
    p_pair = p[:, pcols]
    V_pair = V[:, :, pair_k]
    t0_pair, h_pair = tc0[pair_k], hc[pair_k]
    npair = pair_k.size
    ar_pair = np.arange(npair)

    cache = [None, None]  # the last live set (Brent keeps it until some finish)

    def g(tq, live):
        if live.size == npair:
            tl = tq
            Vl, pl, swl, t0l, hl, arl = V_pair, p_pair, pair_sw, t0_pair, h_pair, ar_pair
        else:
            tl = tq[live]
            if cache[0] is not live:
                cache[0] = live
                cache[1] = (V_pair[:, :, live], p_pair[:, live], pair_sw[live],
                            t0_pair[live], h_pair[live], np.arange(live.size))
            Vl, pl, swl, t0l, hl, arl = cache[1]
        tau = (tl - t0l) / hl
        wts = interpolant_weights(tau)
        xq = np.einsum("im,ixm->xm", wts, Vl)
        s = model.eval_switch(tl, xq, pl, rhs.controls(tl))
        return s[swl, arl]

    f0 = model.eval_switch(t0_pair, xc0[:, pair_k], p_pair,
                           rhs.controls(t0_pair))[pair_sw, ar_pair]
    f1 = sig[:, ic][pair_sw, pair_k]
    fm = sig_mid[:, ic][pair_sw, pair_k]
    ta_pair, tm_pair = t0_pair, tmid[ic][pair_k]
    tb_pair = ta_pair + h_pair
    # a step starting at a switch point may see sigma there on the wrong
    # side of zero (rounding, e.g. the ball just after a bounce); the switch
    # logic guaranteed sigma is on its side a moment later, so the bracket
    # starts there.  Bracket: [t_k, t_mid] if sigma is already across at
    # tau = 3/5, else [t_mid, t_k+1].
    side_pair = side_c0[pair_sw, pair_k]
    shift = f0 * side_pair <= 0
    if shift.any():
        s_idx = np.flatnonzero(shift)
        t_shift = ta_pair.copy()
        t_shift[s_idx] = ta_pair[s_idx] + np.minimum(1e-8 * scale_c[pair_k[s_idx]],
                                                     0.01 * h_pair[s_idx])
        f0 = f0.copy()
        f0[s_idx] = g(t_shift, s_idx)
        ta_pair = t_shift
    first_half = off_mid[:, ic][pair_sw, pair_k]
    lo = np.where(first_half, ta_pair, tm_pair)
    hi = np.where(first_half, tm_pair, tb_pair)
    flo = np.where(first_half, f0, fm)
    fhi = np.where(first_half, fm, f1)
    xtol = 4 * np.finfo(float).eps * np.maximum(np.abs(tb_pair), scale_c[pair_k])
    roots = brent_roots(g, lo, hi, flo, fhi, xtol)
    roots = np.clip(roots, t0_pair, tb_pair)
    slope_pair = (np.abs(flo) + np.abs(fhi)) / (hi - lo)
    m = ic.size
    ts = np.full(m, np.inf)
    np.minimum.at(ts, pair_k, roots)
    fire = np.zeros((nsw, m), dtype=bool)
    fire[pair_sw, pair_k] = roots - ts[pair_k] <= simw[posc][pair_k]
    slope = np.ones((nsw, m))
    slope[pair_sw, pair_k] = slope_pair
    t1c = t1w[posc]
    at_end = ts >= t1c - simw[posc]
    ts = np.where(at_end, t1c, ts)
    hs = ts - tc0
    # recompute the shortened step (Algorithm 4.2: "compute and perform step
    # for new step length"); steps hitting the root at their end keep theirs
    xm, k1m = x5c.copy(), k1nc.copy()
    x35m = x35c.copy()
    sabc = sab[:, ic]
    Dc0 = KDc0 = Dm = KDm = D35m = None
    if nd:
        Dc0, KDc0 = Dq[:, :, ic], KDq[:, :, ic]
        Dm, KDm, D35m = D5a[:, :, ic].copy(), KD1n[:, :, ic].copy(), D35a[:, :, ic].copy()
    redo = np.flatnonzero((hs < hc) & (hs > 0))
    zero = hs <= 0
    if redo.size:
        r = redo
        xr, Dr, _, x35r, D35r = rk_step(rhs, cc[r], tc0[r], hs[r], xc0[:, r], k1c0[:, r],
                                        None if Dc0 is None else Dc0[:, :, r],
                                        None if KDc0 is None else KDc0[:, :, r],
                                        sabc[:, r])
        k1r, KDr = rhs(cc[r], ts[r], xr, Dr, sabc[:, r])
        xm[:, r], k1m[:, r], x35m[:, r] = xr, k1r, x35r
        if nd:
            Dm[:, :, r], KDm[:, :, r], D35m[:, :, r] = Dr, KDr, D35r
    if zero.any():
        z = np.flatnonzero(zero)
        xm[:, z], k1m[:, z] = xc0[:, z], k1c0[:, z]
        if nd:
            Dm[:, :, z], KDm[:, :, z] = Dc0[:, :, z], KDc0[:, :, z]
    if store is not None:
        hpos = np.maximum(hs, 0.0)
        store.add(cc, tc0, hpos, sabc, xc0, k1c0, xm, k1m, x35m, Dc0, KDc0, Dm, KDm, D35m)

    # fire switches in index order (simultaneous ones sequentially): round r
    # fires the r-th switch of every trajectory at once
    sign_c, side_c = sabc.copy(), side_c0.copy()
    f_c = k1m
    remaining_fire = fire.copy()
    while True:
        has = remaining_fire.any(axis=0)
        if not has.any():
            break
        sub = np.flatnonzero(has)
        jj = np.argmax(remaining_fire[:, sub], axis=0)
        remaining_fire[jj, sub] = False
        xp, fp, Dp, sp_, sdp = fire_switches(
            ctx, jj, cc[sub], ts[sub], xm[:, sub], f_c[:, sub],
            None if Dm is None else Dm[:, :, sub], sign_c[:, sub], side_c[:, sub],
            slope[jj, sub])
        xm[:, sub], f_c[:, sub], sign_c[:, sub], side_c[:, sub] = xp, fp, sp_, sdp
        if nd:
            Dm[:, :, sub] = Dp
        ev_traj.append(cc[sub])
        ev_t.append(ts[sub])
        ev_sw.append(jj)
    # k1 (and directions) of the post-switch state for the next step; the
    # nominal part is the last f_plus of fire_switch (same columns)
    if nd:
        k1p, KDp = rhs(cc, ts, xm, Dm, sign_c)
    else:
        k1p, KDp = f_c, None
    gap = ts - lastw[posc]
    burst_c = np.where(gap <= BURST_WINDOW * scale_c, burstw[posc] + 1, 1)
    burstw[posc] = burst_c
    lastw[posc] = ts
    chat = burst_c > MAX_BURST
    if chat.any():
        k = int(np.flatnonzero(chat)[0])
        j = int(np.flatnonzero(fire[:, k])[0])
        fail(IntegrationStatus.CHATTERING, cc[k], ts[k], switch=model.switches[j],
             count=int(burst_c[k]), window=float(BURST_WINDOW * scale_c[k] * burst_c[k]))
    tw[posc] = ts
    Xw[:, posc] = xm
    K1w[:, posc] = k1p
    sw[:, posc] = sign_c
    sidew[:, posc] = side_c
    if nd:
        Dw[:, :, posc] = Dm
        KD1w[:, :, posc] = KDp
    hw[posc] = np.maximum(hn_a[ic], hs)  # the controller's proposal of the long step
    accw[posc] += (hs > 0)
    leave[posc] = at_end


class Solution:
    """Result of :func:`integrate`: end values, events and dense output."""

    def __init__(self, model, t0, t1, x0, p, control, rhs, x_end, sign_end, D_end, nd,
                 sens_params, store, events, n_steps, steps_per_trajectory, n_attempts, n_rhs):
        self.model = model
        self.t0, self.t1, self.x0, self.p = t0, t1, x0, p
        self.control = control
        self._rhs = rhs
        self.x_end = x_end
        self.sign_end = sign_end
        self.sensitivities = nd > 0
        self.sens_params = sens_params
        nx = model.n_states
        self.Gx_end = D_end[:, :nx, :] if nd else None
        self.Gp_end = D_end[:, nx:, :] if nd else None
        self.events = events  # sorted by (trajectory, time, switch) by integrate
        self.n_steps = n_steps
        self.steps_per_trajectory = steps_per_trajectory
        self.n_attempts = n_attempts
        self.n_rhs = n_rhs
        self._dense = store is not None
        if store is not None:
            self._build_dense(store, t0.shape[0])

    # -- dense output ----------------------------------------------------------
    def _build_dense(self, store, N):
        nsw = self.model.n_switches
        self._store = store
        self._V = self._VD = None
        if store.traj:
            traj = np.concatenate(store.traj)
            # each trajectory's pieces are stored in time order (one per
            # iteration at most): a stable sort by trajectory orders by
            # (trajectory, start time)
            order = np.argsort(traj.astype(np.int16 if N < 2 ** 15 else np.int64), kind="stable")
            self._traj = traj.take(order)
            self._tstart = np.concatenate(store.t).take(order)
            self._h = np.concatenate(store.h).take(order)
            # take along axis 1 (fancy indexing [:, order] is several times slower)
            self._sign = np.concatenate(store.sign, axis=1).take(order, axis=1)
            # the big coefficient arrays stay in storage order (joined on
            # first use); queries go through the permutation (gathers only
            # the pieces asked for)
            self._perm = order
        else:
            self._traj = np.zeros(0, int)
            self._tstart = self._h = np.zeros(0)
            self._sign = np.zeros((nsw, 0))
            self._perm = np.zeros(0, int)
        counts = np.bincount(self._traj, minlength=N)
        self._first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._count = counts

    def _pieces(self):
        if self._V is None:
            self._V, self._VD = self._store.arrays()
            self._store = None
        return self._V, self._VD

    def _locate(self, t, traj):
        """Index of the stored piece holding (t, traj): the last piece that
        starts at or before t (right piece at a switch), vectorized bisection."""
        lo = self._first[traj].copy()
        hi = lo + self._count[traj]
        if np.any(self._count[traj] == 0):
            raise ValueError("dense output requested for a trajectory with t0 == t1")
        while True:
            open_ = hi - lo > 1
            if not open_.any():
                return lo
            mid = (lo + hi) // 2
            go = open_ & (self._tstart[np.minimum(mid, self._tstart.size - 1)] <= t)
            lo = np.where(go, mid, lo)
            hi = np.where(open_ & ~go, mid, hi)

    def _prepare(self, t, traj):
        if not self._dense:
            raise ValueError("integrate(..., dense=False) stored no dense output")
        t = np.asarray(t, dtype=float).reshape(-1)
        traj = np.broadcast_to(np.asarray(traj, dtype=np.int64), t.shape)
        tol = 1e-12 * np.maximum(1.0, np.abs(self.t1[traj]))
        if np.any(t < self.t0[traj] - tol) or np.any(t > self.t1[traj] + tol):
            raise ValueError("dense output requested outside [t0, t1] of its trajectory")
        return t, traj

    def _eval(self, t, traj, sensitivities):
        idx = self._locate(t, traj)
        tau = (t - self._tstart[idx]) / self._h[idx]
        w = interpolant_weights(tau)
        piece = self._perm[idx]
        V, VD = self._pieces()
        x = np.einsum("im,mix->xm", w, V[piece])
        D = None
        if sensitivities:
            D = np.einsum("im,mixd->xdm", w, VD[piece])
        return idx, x, D

    def states(self, t, traj, sensitivities=None):
        """x (nx, M) at times t (M,) of trajectories traj (M,); with
        sensitivities (default: as integrated) returns (x, Gx, Gp)."""
        sens = self.sensitivities if sensitivities is None else sensitivities
        t, traj = self._prepare(t, traj)
        _, x, D = self._eval(t, traj, sens)
        if not sens:
            return x
        nx = self.model.n_states
        return x, D[:, :nx], D[:, nx:]

    def outputs(self, t, traj, sensitivities=False, time_derivative=False, chunk=200_000):
        """Model outputs y (ny, M) at (t, traj) from the dense output.

        With ``sensitivities`` also Hx = dy/dx0 (ny, nx, M) and Hp = dy/dp
        (ny, n_sens_params, M), the total derivative (via the states and the
        direct dependence of the output on p), by directional differences
        along the columns of (Gx, Gp).  With ``time_derivative`` also dy/dt
        (ny, M), a central difference along the rhs.  Returns y alone if
        neither is asked, else the tuple (y, [Hx, Hp], [dydt])."""
        t, traj = self._prepare(t, traj)
        if sensitivities and not self.sensitivities:
            raise ValueError("output sensitivities need integrate(..., sensitivities=True)")
        M = t.size
        VD = self._pieces()[1] if sensitivities else None
        nd = VD.shape[-1] if VD is not None else 0
        model, nx = self.model, self.model.n_states
        ny = model.n_outputs
        # results are preallocated and filled chunk by chunk (no joining)
        res = [np.empty((ny, M))]
        if sensitivities:
            res += [np.empty((ny, nx, M)), np.empty((ny, nd - nx, M))]
        if time_derivative:
            res.append(np.empty((ny, M)))
        step = max(1, chunk // (1 + nd))
        for a in range(0, max(M, 1), step):
            sl = slice(a, min(a + step, M))
            self._outputs_chunk(t[sl], traj[sl], sensitivities, time_derivative,
                                [r[..., sl] for r in res])
        return res[0] if len(res) == 1 else tuple(res)

    def _outputs_chunk(self, t, traj, sensitivities, time_derivative, out):
        model, rhs = self.model, self._rhs
        idx, x, D = self._eval(t, traj, sensitivities)
        sign = self._sign[:, idx].astype(float, copy=False)
        p = self.p[:, traj]
        u = rhs.controls(t)
        y = model.eval_output(t, x, p, u, sign)
        out[0][...] = y
        k = 1
        if sensitivities:
            ny, nx, M = y.shape[0], x.shape[0], t.size
            nd = D.shape[1]
            npar = p.shape[0]
            p_term = rhs.p_term[:, traj]
            eps = direction_eps(x, D, p_term)
            xd = np.empty((nx, nd, M))
            np.multiply(eps[None], D, out=xd)
            xd += x[:, None, :]
            # p + eps e: e is a unit vector (or zero) per direction
            pd = np.empty((npar, nd, M))
            pd[:] = p[:, None, :]
            r, d = rhs._e_rows, rhs._e_dirs
            if r.size:
                pd[r, d] = p[r] + eps[d] * rhs._e_vals[:, None]
            yd = model.eval_output(np.tile(t, nd), xd.reshape(nx, nd * M),
                                   pd.reshape(npar, nd * M), np.tile(u, (1, nd)),
                                   np.tile(sign, (1, nd))).reshape(ny, nd, M)
            for part, lo, hi in ((out[1], 0, nx), (out[2], nx, nd)):
                np.subtract(yd[:, lo:hi], y[:, None, :], out=part)
                part /= eps[None, lo:hi]
            k = 3
        if time_derivative:
            f = model.eval_rhs(t, x, p, u, sign)
            dt = TIME_FD * np.maximum(self.t1[traj] - self.t0[traj], 1e-3 * np.abs(t))
            dt = np.where(dt > 0, dt, TIME_FD)
            tt = np.concatenate([t + dt, t - dt])
            xx = np.concatenate([x + dt * f, x - dt * f], axis=1)
            yy = model.eval_output(tt, xx, np.tile(p, (1, 2)), rhs.controls(tt),
                                   np.tile(sign, (1, 2)))
            M = t.size
            np.subtract(yy[:, :M], yy[:, M:], out=out[k])
            out[k] /= 2 * dt
