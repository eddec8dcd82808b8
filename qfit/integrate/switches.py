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
    problems without a bracket return ``a``.  ``xtol`` (M,) absolute."""
    a = np.asarray(a, float).copy()
    b = np.asarray(b, float).copy()
    xpre, xcur = a, b
    fpre, fcur = np.asarray(fa, float).copy(), np.asarray(fb, float).copy()
    xblk = np.zeros_like(a)
    fblk = np.zeros_like(a)
    spre = np.zeros_like(a)
    scur = np.zeros_like(a)
    result = np.where(fcur == 0, xcur, a)
    done = (fpre * fcur > 0) | (fpre == 0) | (fcur == 0)
    result = np.where(fpre == 0, xpre, result)
    for _ in range(max_iter):
        live = np.flatnonzero(~done)
        if live.size == 0:
            break
        xp, xc, fp, fc = xpre[live], xcur[live], fpre[live], fcur[live]
        xb, fbk, sp, sc = xblk[live], fblk[live], spre[live], scur[live]
        newblk = (fp != 0) & (fc != 0) & (np.signbit(fp) != np.signbit(fc))
        xb = np.where(newblk, xp, xb)
        fbk = np.where(newblk, fp, fbk)
        sp = np.where(newblk, xc - xp, sp)
        sc = np.where(newblk, xc - xp, sc)
        swap = np.abs(fbk) < np.abs(fc)
        xp, xc, xb = np.where(swap, xc, xp), np.where(swap, xb, xc), np.where(swap, xc, xb)
        fp, fc, fbk = np.where(swap, fc, fp), np.where(swap, fbk, fc), np.where(swap, fc, fbk)
        delta = 0.5 * (xtol[live] + 4.0 * np.finfo(float).eps * np.abs(xc))
        sbis = 0.5 * (xb - xc)
        finished = (fc == 0) | (np.abs(sbis) < delta)
        result[live[finished]] = xc[finished]
        done[live[finished]] = True
        with np.errstate(divide="ignore", invalid="ignore"):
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
        keep = ~finished
        idx = live[keep]
        xpre[idx], fpre[idx], xblk[idx], fblk[idx] = xp[keep], fp[keep], xb[keep], fbk[keep]
        spre[idx], scur[idx], xcur[idx] = sp[keep], sc[keep], xc[keep]
        if idx.size:
            fcur[idx] = g(xcur, idx)
    left = ~done
    result[left] = xcur[left]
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


def _base_jump():
    from qfit.models.base import Model
    return Model.jump


def fire_switch(ctx, j, cols, traj_ids, ts, x_minus, f_minus, D_minus, sign, side, slope):
    """Fire switch j for trajectories ``cols`` at ts (all arrays for these
    columns).  Returns (x_plus, f_plus, D_plus, sign_plus, side_plus).
    ``slope`` (n,) is the mean |d sigma_j/dt| over the located step, the
    scale below which a derivative counts as vanishing."""
    model = ctx.model
    name = model.switches[j]
    threshold = VANISHING * slope
    sdot_minus = ctx.sigma_dot(j, cols, ts, x_minus, f_minus)
    sign_plus = sign.copy()
    sign_plus[j] = -sign_plus[j]
    x_plus = ctx.jump(j, cols, ts, x_minus, sign_plus) if ctx.has_jump else x_minus
    f_plus, _ = ctx.rhs(cols, ts, x_plus, None, sign_plus)
    sdot_plus = ctx.sigma_dot(j, cols, ts, x_plus, f_plus)
    side_old = side[j]

    def stop(status, mask):
        k = int(np.flatnonzero(mask)[0])
        fail(status, traj_ids[k], ts[k], switch=name)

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
        D_plus = _update_directions(ctx, j, cols, ts, x_minus, f_minus, D_minus,
                                    x_plus, f_plus, sdot_minus, sign_plus)
    return x_plus, f_plus, D_plus, sign_plus, side_plus


def _update_directions(ctx, j, cols, ts, x_minus, f_minus, D, x_plus, f_plus,
                       sdot_minus, sign_plus):
    """D_+ of eq. (4.47)-(4.48) for all directions, directional differences."""
    nx, nd, n = D.shape
    rhs = ctx.rhs
    p = ctx.p[:, cols]
    eps = direction_eps(x_minus, D, rhs.p_term[:, cols])            # (nd, n)
    xd = (x_minus[:, None, :] + eps[None] * D).reshape(nx, nd * n)
    pd = (p[:, None, :] + eps[None] * ctx.E[:, :, None]).reshape(p.shape[0], nd * n)
    td = np.tile(ts, nd)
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
