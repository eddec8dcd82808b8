"""Locate and fire the switches crossed in accepted steps (seed Algorithm 4.2).

For every crossing pair (switch j, step of a trajectory) the zero of

    g(t) = sigma_j(t, rho(t))        rho the dense output of the step (4.57)

is bracketed and found by Brent (:func:`qfit.integrate.switches.brent_roots`).
The bracket is [t_k, t_k + 3/5 h] if sigma_j is already across at tau = 3/5
(where rho equals eta_3/5 exactly), else [t_k + 3/5 h, t_k+1].  The earliest
root of a step is its switching time t_s; roots within ``sim_tol`` of it are
simultaneous and fire in index order; a switch within ``sim_tol`` of t1 fires
at t1.  The step is recomputed with the shortened length t_s - t_k ("compute
and perform step for new step length"), stored for dense output, then the
switches fire (jump, mode flip, sensitivity update, seed 4.47-4.48) and k1 is
evaluated at the post-switch state for the next step.  The recomputed step
is made by the stepper that made the crossing one (RKF4(5) or RODAS5P,
:mod:`qfit.integrate.rodas`, with its J at the step start).

More than MAX_BURST consecutive switches of one trajectory, each within
BURST_WINDOW (times the interval length) of the previous one, is chattering
and stops the integration.
"""

from __future__ import annotations

import numpy as np

from qfit.integrate import rodas
from qfit.integrate.rkf45 import rk_step
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import brent_roots, fire_switches
from qfit.integrate.tableau import interpolant_weights

BURST_WINDOW = 1e-6
MAX_BURST = 64


class Events:
    """The switches fired: trajectory, time and switch index, in batches."""

    def __init__(self):
        self.traj, self.t, self.switch = [], [], []

    def add(self, traj, t, switch):
        self.traj.append(traj)
        self.t.append(t)
        self.switch.append(switch)

    def sorted(self) -> list:
        """[(trajectory, time, switch)] sorted by trajectory, time, switch."""
        if not self.traj:
            return []
        et, etm, ej = np.concatenate(self.traj), np.concatenate(self.t), np.concatenate(self.switch)
        order = np.lexsort((ej, etm, et))
        return list(zip(et[order].tolist(), etm[order].tolist(), ej[order].tolist()))


def locate_and_fire(ctx, store, events, ws, step, ic):
    """Handle the crossing steps ``ic`` of ``step`` (module doc): their end
    values in ``step`` become the post-switch values at t_s, and the next
    step sizes; modes, sides and switch counters of ``ws`` are updated in
    place.  Returns the mask (over ic) of steps that ended at t1."""
    start, end = ws.take(ic), step.take(ic)
    ts, fire, slope, at_end = _switch_times(ctx, start, end, store)
    hs = ts - end.t_start
    _shorten(ctx.rhs, start, end, ts, hs)
    if store is not None:
        store.add(start, end)
    sign, side = _fire(ctx, events, start, end, fire, slope)
    if ws.nd:
        k1, KD1 = ctx.rhs(start.cols, ts, end.x, end.D, sign)
    else:
        k1, KD1 = end.k1, None      # f_+ of the last firing, same columns
    _count_bursts(ctx.model, ws, ic, ts, fire)
    step.t[ic] = ts
    step.x[:, ic] = end.x
    step.k1[:, ic] = k1
    ws.sign[:, ic] = sign
    ws.side[:, ic] = side
    if ws.nd:
        step.D[:, :, ic] = end.D
        step.KD1[:, :, ic] = KD1
    step.h[ic] = np.maximum(end.h, hs)  # the controller's proposal of the long step
    ws.accepted[ic] += (hs > 0)
    return at_end


class _DenseSigma:
    """g(t) of the crossing pairs (switch ``sw[k]``, step ``pair_k[k]``) on
    the dense output; callable as brent_roots wants it, g(t, live)."""

    def __init__(self, ctx, start, end, pair_sw, pair_k, store):
        self.model, self.rhs = ctx.model, ctx.rhs
        t0, h = end.t_start, end.length
        k_start, k_end, _, _ = end.interpolation_slopes(start)
        V = np.stack([start.x, h * k_start, end.x, h * k_end, end.x35])  # (5, nx, m)
        self.V, self.p = V[:, :, pair_k], ctx.p[:, start.cols[pair_k]]
        self.sw, self.t0, self.h = pair_sw, t0[pair_k], h[pair_k]
        self.ar = np.arange(pair_k.size)
        self._live = None   # the last live set (Brent keeps it until some finish)
        self._live_data = None

    def __call__(self, tq, live):
        if live.size == self.ar.size:
            tl = tq
            Vl, pl, swl, t0l, hl, arl = self.V, self.p, self.sw, self.t0, self.h, self.ar
        else:
            tl = tq[live]
            if self._live is not live:
                self._live = live
                self._live_data = (self.V[:, :, live], self.p[:, live], self.sw[live],
                                   self.t0[live], self.h[live], np.arange(live.size))
            Vl, pl, swl, t0l, hl, arl = self._live_data
        tau = (tl - t0l) / hl
        wts = interpolant_weights(tau)
        xq = np.einsum("im,ixm->xm", wts, Vl)
        s = self.model.eval_switch(tl, xq, pl, self.rhs.controls(tl))
        return s[swl, arl]


def _brackets(ctx, start, end, pair_sw, pair_k, g):
    """(lo, hi, g(lo), g(hi)) of the crossing pairs (module doc)."""
    t0_pair, h_pair = g.t0, g.h
    f0 = ctx.model.eval_switch(t0_pair, start.x[:, pair_k], g.p,
                               ctx.rhs.controls(t0_pair))[pair_sw, g.ar]
    f1 = end.sigma[pair_sw, pair_k]
    fm = end.sigma_mid[pair_sw, pair_k]
    ta_pair, tm_pair = t0_pair, end.t_mid[pair_k]
    tb_pair = ta_pair + h_pair
    # a step starting at a switch point may see sigma there on the wrong
    # side of zero (rounding, e.g. the ball just after a bounce); the switch
    # logic guaranteed sigma is on its side a moment later, so the bracket
    # starts there
    side_pair = start.side[pair_sw, pair_k]
    shift = f0 * side_pair <= 0
    if shift.any():
        s_idx = np.flatnonzero(shift)
        t_shift = ta_pair.copy()
        t_shift[s_idx] = ta_pair[s_idx] + np.minimum(1e-8 * start.scale[pair_k[s_idx]],
                                                     0.01 * h_pair[s_idx])
        f0 = f0.copy()
        f0[s_idx] = g(t_shift, s_idx)
        ta_pair = t_shift
    first_half = end.off_mid[pair_sw, pair_k]
    lo = np.where(first_half, ta_pair, tm_pair)
    hi = np.where(first_half, tm_pair, tb_pair)
    flo = np.where(first_half, f0, fm)
    fhi = np.where(first_half, fm, f1)
    return lo, hi, flo, fhi


def _switch_times(ctx, start, end, store):
    """(t_s (m,), fire (nsw, m): the switches that fire at t_s, slope
    (nsw, m): mean |d sigma/dt| over each bracket, at_end (m,): t_s is t1)
    of the crossing steps."""
    pair_sw, pair_k = np.nonzero(end.cross)              # switch index, column
    g = _DenseSigma(ctx, start, end, pair_sw, pair_k, store)
    lo, hi, flo, fhi = _brackets(ctx, start, end, pair_sw, pair_k, g)
    t0_pair = g.t0
    tb_pair = t0_pair + g.h
    xtol = 4 * np.finfo(float).eps * np.maximum(np.abs(tb_pair), start.scale[pair_k])
    roots = brent_roots(g, lo, hi, flo, fhi, xtol)
    roots = np.clip(roots, t0_pair, tb_pair)
    slope_pair = (np.abs(flo) + np.abs(fhi)) / (hi - lo)
    nsw, m = end.cross.shape
    ts = np.full(m, np.inf)
    np.minimum.at(ts, pair_k, roots)
    fire = np.zeros((nsw, m), dtype=bool)
    fire[pair_sw, pair_k] = roots - ts[pair_k] <= start.sim_tol[pair_k]
    slope = np.ones((nsw, m))
    slope[pair_sw, pair_k] = slope_pair
    at_end = ts >= start.t1 - start.sim_tol
    ts = np.where(at_end, start.t1, ts)
    return ts, fire, slope, at_end


def _shorten(rhs, start, end, ts, hs):
    """Make ``end`` the steps of length hs from ``start`` to the switch
    times ts: recomputed where shorter, the start where hs <= 0, as it is
    where the root is at the step end."""
    nd = start.nd
    xm, k1m, x35m = end.x.copy(), end.k1.copy(), end.x35.copy()
    if nd:
        Dm, KDm, D35m = end.D.copy(), end.KD1.copy(), end.D35.copy()
    redo = np.flatnonzero((hs < end.length) & (hs > 0))
    if redo.size:
        r = redo
        cols, sign = start.cols[r], start.sign[:, r]
        xr, Dr, x35r, D35r, implicit = _redo_steps(rhs, start, r, end.t_start[r], hs[r])
        k1r, KDr = rhs(cols, ts[r], xr, Dr, sign)
        _redone_slopes(end, r, k1r, KDr, implicit)
        xm[:, r], k1m[:, r], x35m[:, r] = xr, k1r, x35r
        if nd:
            Dm[:, :, r], KDm[:, :, r], D35m[:, :, r] = Dr, KDr, D35r
    zero = hs <= 0
    if zero.any():
        z = np.flatnonzero(zero)
        xm[:, z], k1m[:, z] = start.x[:, z], start.k1[:, z]
        if nd:
            Dm[:, :, z], KDm[:, :, z] = start.D[:, :, z], start.KD1[:, :, z]
    end.x, end.k1, end.x35 = xm, k1m, x35m
    if nd:
        end.D, end.KD1, end.D35 = Dm, KDm, D35m
    end.t, end.length = ts, np.maximum(hs, 0.0)


def _redo_steps(rhs, start, r, t, h):
    """(x, D, x35, D35, implicit) of the steps of length h from the columns
    ``r`` of ``start``, each by the stepper that made it: RKF4(5), or
    RODAS5P (with the J of the crossing step) for the implicit ones;
    ``implicit`` is (their indices into r, their RosenbrockStep) or None."""
    nd = start.nd
    imp = start.implicit[r]
    if not imp.any():
        xr, Dr, _, x35r, D35r = rk_step(rhs, start.cols[r], t, h, start.x[:, r],
                                        start.k1[:, r], start.D[:, :, r] if nd else None,
                                        start.KD1[:, :, r] if nd else None, start.sign[:, r])
        return xr, Dr, x35r, D35r, None
    im = np.flatnonzero(imp)
    part = rodas.step_columns(rhs, start, r[im], h[im], rodas.mass_of(rhs.model), refresh=False)
    if im.size == r.size:
        return part.x, part.D, part.x35, part.D35, (im, part)
    nx, n = start.x.shape[0], r.size
    xr, x35r = np.empty((nx, n)), np.empty((nx, n))
    Dr = D35r = None
    if nd:
        Dr, D35r = np.empty((nx, nd, n)), np.empty((nx, nd, n))
    ex = np.flatnonzero(~imp)
    xe, De, x35e, D35e, _ = _redo_steps(rhs, start, r[ex], t[ex], h[ex])
    for out, e, i in ((xr, xe, part.x), (x35r, x35e, part.x35), (Dr, De, part.D),
                      (D35r, D35e, part.D35)):
        if out is not None:
            out[..., ex] = e
            out[..., im] = i
    return xr, Dr, x35r, D35r, (im, part)


def _redone_slopes(end, r, k1r, KDr, implicit):
    """The interpolants' end slopes of the recomputed steps ``r``: k1 at
    their new ends, the implicit stepper's own slopes for its steps."""
    if end.k_end is None:
        return
    end.k_end[:, r] = k1r
    if end.KD_end is not None:
        end.KD_end[:, :, r] = KDr
    if implicit is not None:
        im, part = implicit
        ri = r[im]
        end.k_start[:, ri], end.k_end[:, ri] = part.k_start, part.k_end
        if end.KD_end is not None:
            end.KD_start[:, :, ri], end.KD_end[:, :, ri] = part.KD_start, part.KD_end


def _fire(ctx, events, start, end, fire, slope):
    """Fire the switches ``fire`` at end.t, in index order (simultaneous
    ones sequentially): round r fires the r-th switch of every step at once.
    end.x, end.k1 (f_+) and end.D become post-switch; returns the modes and
    sides after the switches."""
    sign, side = start.sign.copy(), start.side.copy()
    cols, ts, x, f, D = start.cols, end.t, end.x, end.k1, end.D
    remaining = fire.copy()
    while True:
        has = remaining.any(axis=0)
        if not has.any():
            return sign, side
        sub = np.flatnonzero(has)
        jj = np.argmax(remaining[:, sub], axis=0)
        remaining[jj, sub] = False
        xp, fp, Dp, sp, sdp = fire_switches(
            ctx, jj, cols[sub], ts[sub], x[:, sub], f[:, sub],
            None if D is None else D[:, :, sub], sign[:, sub], side[:, sub], slope[jj, sub])
        x[:, sub], f[:, sub], sign[:, sub], side[:, sub] = xp, fp, sp, sdp
        if D is not None:
            D[:, :, sub] = Dp
        events.add(cols[sub], ts[sub], jj)


def _count_bursts(model, ws, ic, ts, fire):
    """Count the switches at ts of the columns ``ic`` into their bursts;
    stop on chattering (module doc)."""
    scale = ws.scale[ic]
    gap = ts - ws.last_switch[ic]
    burst = np.where(gap <= BURST_WINDOW * scale, ws.burst[ic] + 1, 1)
    ws.burst[ic] = burst
    ws.last_switch[ic] = ts
    chat = burst > MAX_BURST
    if chat.any():
        k = int(np.flatnonzero(chat)[0])
        j = int(np.flatnonzero(fire[:, k])[0])
        fail(IntegrationStatus.CHATTERING, ws.cols[ic[k]], ts[k], switch=model.switches[j],
             count=int(burst[k]), window=float(BURST_WINDOW * scale[k] * burst[k]))
