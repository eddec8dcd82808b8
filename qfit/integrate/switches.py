"""Implicit switches (seed Sec. 4.3, 4.4.3): root finding, classification,
jumps and sensitivity updates, all vectorized over trajectories.

Detection (4.3.3).  Every switch j of a trajectory has a *side*, the sign
sigma_j is expected to have.  After an accepted step a switch whose sigma at
the step end is strictly on the other side has crossed inside the step.

Location: :func:`brent_roots` is the Brent-Dekker zero finder (seed
Algorithm 4.1: inverse quadratic interpolation safeguarded by the secant
rule and bisection), run simultaneously for all crossings on
g(t) = sigma_j(t, rho(t)), rho the dense output (4.57).  The earliest root of
a trajectory is its switching time t_s; switches whose roots lie within a
tolerance of it are simultaneous and fire together (in index order).  The
step is recomputed with the shortened length t_s - t_k (Algorithm 4.2).

Classification with one-sided time derivatives (central differences along
the fields f_-, f_+) sigma_dot_-/+ (4.29-4.30):
  * no jump: consistent iff sigma_dot_- * sigma_dot_+ > 0 (4.31); a vanishing
    derivative (4.33), a bifurcation (4.34) or an inconsistent switch (4.35)
    stops with an IntegrationError.  The side flips.
  * with a jump Delta: the new side is the sign of sigma just after the switch,
    sigma(t_s, y_+) + theta * sigma_dot_+ (theta tiny), so both a crossing jump
    (4.32) and a reflection (a bouncing ball returns to its side) are
    consistent; a vanishing sigma_dot_- or vanishing post-jump sigma stops.
The mode ``sign_j`` (passed to rhs/output) flips at every firing of switch j.

Sensitivity update (4.47-4.48) for one direction (D, e) (column of G_x or
G_p).  With dt_s = -(sigma_x D + sigma_p e) / sigma_dot_- (implicit function
theorem on sigma_j(t_s, y_-(t_s)) = 0, eq. 4.43):

    D_+ = Delta_x D + Delta_p e - (Delta_t + Delta_x f_- - f_+) * (sigma_x D + sigma_p e) / sigma_dot_-

which is U_y D + U_p e of (4.47) written for jump *maps* y_+ = Delta(y_-)
(the seed's increment form is Delta_map = I + Delta_increment); without a
jump it reduces to D + (f_+ - f_-) (sigma_x D + sigma_p e) / sigma_dot_-.
All derivatives are directional finite differences with two proper
evaluations (sigma(t_s) is not assumed zero, as the seed advises).
"""

from __future__ import annotations

import numpy as np

from qfit.integrate.rkf45 import FD_STEP, direction_eps
from qfit.integrate.status import IntegrationStatus, fail

TIME_FD = 6.0554544523933395e-06  # cube root of machine epsilon (central differences)
VANISHING = 1e-7  # |sigma_dot| below this times the mean slope counts as zero


def brent_roots(g, a, b, fa, fb, xtol, max_iter=100):
    """Roots of M scalar functions at once (Brent-Dekker, Algorithm 4.1).

    ``g(x, live)`` evaluates the functions of the problems ``live`` (index
    array) at x[live].  [a, b] must bracket a sign change (fa * fb <= 0);
    problems without a bracket return ``a``.  ``xtol`` (M,) absolute.

    The iteration works on compact arrays of the problems still running
    (compacted only when some finish)."""
    a = np.asarray(a, float).copy()
    b = np.asarray(b, float).copy()
    fa = np.asarray(fa, float)
    fb = np.asarray(fb, float)
    xtol = np.asarray(xtol, float)
    result = np.where(fb == 0, b, a)
    result = np.where(fa == 0, a, result)
    done = (fa * fb > 0) | (fa == 0) | (fb == 0)
    live = np.flatnonzero(~done)
    if live.size == 0:
        return result
    xquery = b.copy()            # g reads the query points from here
    xp, xc, fp, fc = a[live], b[live], fa[live].copy(), fb[live].copy()
    xb = np.zeros(live.size)
    fbk = np.zeros(live.size)
    sp = np.zeros(live.size)
    sc = np.zeros(live.size)
    tol = xtol[live]
    eps4 = 4.0 * np.finfo(float).eps
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(max_iter):
            # fp != 0 for every running problem; fc == 0 finishes below, so
            # the test of the seed's algorithm reduces to the sign bits
            newblk = np.signbit(fp) != np.signbit(fc)
            if newblk.any():
                xb = np.where(newblk, xp, xb)
                fbk = np.where(newblk, fp, fbk)
                d = xc - xp
                sp = np.where(newblk, d, sp)
                sc = np.where(newblk, d, sc)
            swap = np.abs(fbk) < np.abs(fc)
            if swap.any():
                xp, xc, xb = np.where(swap, xc, xp), np.where(swap, xb, xc), np.where(swap, xc, xb)
                fp, fc, fbk = np.where(swap, fc, fp), np.where(swap, fbk, fc), np.where(swap, fc, fbk)
            delta = 0.5 * (tol + eps4 * np.abs(xc))
            sbis = 0.5 * (xb - xc)
            finished = (fc == 0) | (np.abs(sbis) < delta)
            if finished.any():
                result[live[finished]] = xc[finished]
                keep = ~finished
                if not keep.any():
                    return result
                live = live[keep]
                xp, xc, fp, fc = xp[keep], xc[keep], fp[keep], fc[keep]
                xb, fbk, sp, sc = xb[keep], fbk[keep], sp[keep], sc[keep]
                tol, delta, sbis = tol[keep], delta[keep], sbis[keep]
            interp = xp == xb
            stry_i = -fc * (xc - xp) / (fc - fp)
            dpre = (fp - fc) / (xp - xc)
            dblk = (fbk - fc) / (xb - xc)
            stry_e = -fc * (fbk * dblk - fp * dpre) / (dblk * dpre * (fbk - fp))
            stry = np.where(interp, stry_i, stry_e)
            try_ok = (np.abs(sp) > delta) & (np.abs(fc) < np.abs(fp))
            good = try_ok & np.isfinite(stry) & \
                (2 * np.abs(stry) < np.minimum(np.abs(sp), 3 * np.abs(sbis) - delta))
            sp = np.where(good, sc, sbis)
            sc = np.where(good, stry, sbis)
            xp, fp = xc, fc
            xc = np.where(np.abs(sc) > delta, xc + sc, xc + np.where(sbis > 0, delta, -delta))
            xquery[live] = xc
            fc = np.asarray(g(xquery, live), float)
    result[live] = xc
    return result


class SwitchContext:
    """What firing switches needs: model, batch rhs, parameters, directions."""

    def __init__(self, model, rhs, p, E, span):
        self.model = model
        self.rhs = rhs
        self.p = p
        self.E = E
        self.span = span
        self.has_jump = type(model).jump is not _base_jump()

    def sigma(self, j, cols, t, x, p=None):
        p = self.p[:, cols] if p is None else p
        return self.model.eval_switch(t, x, p, self.rhs.controls(t))[j]

    def sigma_dot(self, j, cols, t, x, f):
        """d sigma_j / dt along the field f, central difference."""
        dt = TIME_FD * np.maximum(self.span[cols], np.abs(t) * 1e-3)
        tt = np.concatenate([t + dt, t - dt])
        xx = np.concatenate([x + dt * f, x - dt * f], axis=1)
        pp = np.tile(self.p[:, cols], (1, 2))
        s = self.model.eval_switch(tt, xx, pp, self.rhs.controls(tt))[j]
        n = t.shape[0]
        return (s[:n] - s[n:]) / (2 * dt)

    def jump(self, j, cols, t, x, sign, p=None):
        p = self.p[:, cols] if p is None else p
        return self.model.eval_jump(j, t, x, p, self.rhs.controls(t), sign)

    def velocity(self, cols, t, x, f, sign):
        """dx/dt at the points x with rhs values f: f itself, except for a
        mass-matrix system with algebraic rows, whose rhs there is the
        constraint and whose ``velocity`` gives their derivative
        (:mod:`qfit.integrate.dae`)."""
        velocity = getattr(self.model, "velocity", None)
        if velocity is None:
            return f
        return velocity(t, x, self.p[:, cols], self.rhs.controls(t), sign)


def _base_jump():
    from qfit.models.base import Model
    return Model.jump


def fire_switch(ctx, j, cols, ts, x_minus, f_minus, D_minus, sign, side, slope):
    """Fire switch j for trajectories ``cols`` at ts (all arrays for these
    columns).  Returns (x_plus, f_plus, D_plus, sign_plus, side_plus).
    ``slope`` (n,) is the mean |d sigma_j/dt| over the located step, the
    scale below which a derivative counts as vanishing."""
    model = ctx.model
    name = model.switches[j]
    threshold = VANISHING * slope
    v_minus = ctx.velocity(cols, ts, x_minus, f_minus, sign)
    sdot_minus = ctx.sigma_dot(j, cols, ts, x_minus, v_minus)
    sign_plus = sign.copy()
    sign_plus[j] = -sign_plus[j]
    x_plus = ctx.jump(j, cols, ts, x_minus, sign_plus) if ctx.has_jump else x_minus
    f_plus, _ = ctx.rhs(cols, ts, x_plus, None, sign_plus)
    v_plus = ctx.velocity(cols, ts, x_plus, f_plus, sign_plus)
    sdot_plus = ctx.sigma_dot(j, cols, ts, x_plus, v_plus)
    side_old = side[j]

    def stop(status, mask):
        k = int(np.flatnonzero(mask)[0])
        fail(status, cols[k], ts[k], switch=name)

    vanish = np.abs(sdot_minus) <= threshold
    if ctx.has_jump:
        theta = 1e-10 * ctx.span[cols]
        after = ctx.sigma(j, cols, ts, x_plus) + theta * sdot_plus
        vanish |= np.abs(after) <= theta * threshold
        if vanish.any():
            stop(IntegrationStatus.VANISHING_DERIVATIVE, vanish)
        side_new = np.where(after > 0, 1.0, -1.0)
    else:
        vanish |= np.abs(sdot_plus) <= threshold
        if vanish.any():
            stop(IntegrationStatus.VANISHING_DERIVATIVE, vanish)
        opposite = sdot_minus * sdot_plus < 0
        inconsistent = opposite & (np.sign(sdot_plus) == side_old)
        if inconsistent.any():
            stop(IntegrationStatus.INCONSISTENT, inconsistent)
        if opposite.any():
            stop(IntegrationStatus.BIFURCATION, opposite)
        side_new = -side_old
    side_plus = side.copy()
    side_plus[j] = side_new

    D_plus = None
    if D_minus is not None:
        D_plus = _update_directions(ctx, j, cols, ts, x_minus, v_minus, D_minus,
                                    x_plus, v_plus, sdot_minus, sign_plus)
    return x_plus, f_plus, D_plus, sign_plus, side_plus


def _perturbed_points(ctx, cols, ts, x_minus, D):
    """The switch points moved along every sensitivity direction (states by
    eps D, parameters by eps e), flattened for one batched model call."""
    nx, nd, n = D.shape
    p = ctx.p[:, cols]
    eps = direction_eps(x_minus, D, ctx.rhs.p_term[:, cols])        # (nd, n)
    xd = (x_minus[:, None, :] + eps[None] * D).reshape(nx, nd * n)
    pd = (p[:, None, :] + eps[None] * ctx.E[:, :, None]).reshape(p.shape[0], nd * n)
    return p, eps, xd, pd, np.tile(ts, nd)


def _update_directions(ctx, j, cols, ts, x_minus, f_minus, D, x_plus, f_plus,
                       sdot_minus, sign_plus):
    """D_+ of eq. (4.47)-(4.48) for all directions, directional differences."""
    nx, nd, n = D.shape
    rhs = ctx.rhs
    p, eps, xd, pd, td = _perturbed_points(ctx, cols, ts, x_minus, D)
    s0 = ctx.sigma(j, cols, ts, x_minus)
    sd = ctx.model.eval_switch(td, xd, pd, rhs.controls(td))[j].reshape(nd, n)
    sigma_dir = (sd - s0[None]) / eps                                # sigma_x D + sigma_p e
    if ctx.has_jump:
        sign_d = np.tile(sign_plus, (1, nd))
        jd = ctx.model.eval_jump(j, td, xd, pd, rhs.controls(td), sign_d).reshape(nx, nd, n)
        jump_dir = (jd - x_plus[:, None, :]) / eps[None]             # Delta_x D + Delta_p e
        dt = FD_STEP * np.maximum(ctx.span[cols], np.abs(ts))
        jt = ctx.jump(j, cols, ts + dt, x_minus + dt * f_minus, sign_plus)
        jump_time = (jt - x_plus) / dt                               # Delta_t + Delta_x f_-
    else:
        jump_dir = D
        jump_time = f_minus
    return jump_dir - (jump_time - f_plus)[:, None, :] * (sigma_dir / sdot_minus[None])[None]


def fire_switches(ctx, jj, cols, ts, x_minus, f_minus, D_minus, sign, side, slope):
    """Fire switch jj[k] of trajectory cols[k] at ts[k], for all k at once
    (each column fires one switch).  Same per-column arithmetic and result
    as :func:`fire_switch` with j = jj[k]; models with jumps go through
    :func:`fire_switch` grouped by switch index."""
    n = cols.size
    uj = np.unique(jj)
    if ctx.has_jump or uj.size == 1:
        if uj.size == 1:
            return fire_switch(ctx, int(uj[0]), cols, ts, x_minus, f_minus, D_minus,
                               sign, side, slope)
        xp, fp = x_minus.copy(), f_minus.copy()
        sp_, sdp = sign.copy(), side.copy()
        Dp = None if D_minus is None else D_minus.copy()
        for j in uj:
            sub = np.flatnonzero(jj == j)
            r = fire_switch(ctx, int(j), cols[sub], ts[sub], x_minus[:, sub],
                            f_minus[:, sub], None if D_minus is None else D_minus[:, :, sub],
                            sign[:, sub], side[:, sub], slope[sub])
            xp[:, sub], fp[:, sub], sp_[:, sub], sdp[:, sub] = r[0], r[1], r[3], r[4]
            if Dp is not None:
                Dp[:, :, sub] = r[2]
        return xp, fp, Dp, sp_, sdp
    model = ctx.model
    ar = np.arange(n)
    threshold = VANISHING * slope
    sdot_minus = _sigma_dot_rows(ctx, jj, cols, ts, x_minus, f_minus)
    sign_plus = sign.copy()
    sign_plus[jj, ar] = -sign_plus[jj, ar]
    x_plus = x_minus
    f_plus, _ = ctx.rhs(cols, ts, x_plus, None, sign_plus)
    sdot_plus = _sigma_dot_rows(ctx, jj, cols, ts, x_plus, f_plus)
    side_old = side[jj, ar]
    vanish = (np.abs(sdot_minus) <= threshold) | (np.abs(sdot_plus) <= threshold)
    opposite = sdot_minus * sdot_plus < 0
    inconsistent = opposite & (np.sign(sdot_plus) == side_old)
    bad = vanish | opposite
    if bad.any():
        # as fire_switch switch by switch: the lowest failing switch index,
        # its checks in order, the first trajectory
        j = int(np.min(jj[bad]))
        mine = jj == j
        for status, mask in ((IntegrationStatus.VANISHING_DERIVATIVE, vanish),
                             (IntegrationStatus.INCONSISTENT, inconsistent),
                             (IntegrationStatus.BIFURCATION, opposite)):
            hit = mine & mask
            if hit.any():
                k = int(np.flatnonzero(hit)[0])
                fail(status, cols[k], ts[k], switch=model.switches[j])
    side_plus = side.copy()
    side_plus[jj, ar] = -side_old
    D_plus = None
    if D_minus is not None:
        D_plus = _update_directions_rows(ctx, jj, cols, ts, x_minus, f_minus, D_minus,
                                         f_plus, sdot_minus)
    return x_plus, f_plus, D_plus, sign_plus, side_plus


def _sigma_dot_rows(ctx, jj, cols, t, x, f):
    """SwitchContext.sigma_dot with switch jj[k] for column k."""
    dt = TIME_FD * np.maximum(ctx.span[cols], np.abs(t) * 1e-3)
    tt = np.concatenate([t + dt, t - dt])
    xx = np.concatenate([x + dt * f, x - dt * f], axis=1)
    pp = np.tile(ctx.p[:, cols], (1, 2))
    s = ctx.model.eval_switch(tt, xx, pp, ctx.rhs.controls(tt))
    n = t.shape[0]
    ar = np.arange(n)
    return (s[jj, ar] - s[jj, ar + n]) / (2 * dt)


def _update_directions_rows(ctx, jj, cols, ts, x_minus, f_minus, D, f_plus, sdot_minus):
    """_update_directions without jumps, switch jj[k] for column k."""
    nx, nd, n = D.shape
    rhs = ctx.rhs
    p, eps, xd, pd, td = _perturbed_points(ctx, cols, ts, x_minus, D)
    ar = np.arange(n)
    s0 = ctx.model.eval_switch(ts, x_minus, p, rhs.controls(ts))[jj, ar]
    sd = ctx.model.eval_switch(td, xd, pd, rhs.controls(td))[np.tile(jj, nd), np.arange(nd * n)]
    sigma_dir = (sd.reshape(nd, n) - s0[None]) / eps                  # sigma_x D + sigma_p e
    return D - (f_minus - f_plus)[:, None, :] * (sigma_dir / sdot_minus[None])[None]
