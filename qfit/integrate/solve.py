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

from dataclasses import dataclass, field

import numpy as np

from qfit.errors import ModelError
from qfit.integrate.control import StepSizeController, initial_step, scaled_error_norm
from qfit.integrate.rkf45 import FD_STEP, BatchRHS, direction_eps, rk_step
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import TIME_FD, SwitchContext, brent_roots, fire_switch
from qfit.integrate.tableau import interpolant_weights

#: consecutive switches of one trajectory closer than this (times the interval
#: length) belong to one burst; more than MAX_BURST of them is chattering
BURST_WINDOW = 1e-6
MAX_BURST = 64
#: roots closer than this (times max(1, |t|, span)) are simultaneous switches
SIMULTANEOUS = 1e-11


@dataclass
class _Store:
    """Accepted pieces, appended per iteration, for dense output."""
    traj: list = field(default_factory=list)
    t: list = field(default_factory=list)
    h: list = field(default_factory=list)
    sign: list = field(default_factory=list)
    V: list = field(default_factory=list)
    VD: list = field(default_factory=list)

    def add(self, traj, t, h, sign, x, k1, x5, k1n, x35, D, KD1, D5, KD1n, D35):
        keep = h > 0
        if not keep.any():
            return
        if not keep.all():
            sel = np.flatnonzero(keep)
            traj, t, h, sign = traj[sel], t[sel], h[sel], sign[:, sel]
            x, k1, x5, k1n, x35 = (a[:, sel] for a in (x, k1, x5, k1n, x35))
            if D is not None:
                D, KD1, D5, KD1n, D35 = (a[:, :, sel] for a in (D, KD1, D5, KD1n, D35))
        self.traj.append(traj)
        self.t.append(t)
        self.h.append(h)
        self.sign.append(sign)
        self.V.append(np.stack([x, h * k1, x5, h * k1n, x35]).transpose(2, 0, 1))
        if D is not None:
            self.VD.append(np.stack([D, h * KD1, D5, h * KD1n, D35]).transpose(3, 0, 1, 2))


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
    t = t0.copy()
    X = x0.copy()
    K1, KD1 = rhs(all_cols, t, X, D, sign)
    h = initial_step(K1, X, lambda hh: rhs(all_cols, t + hh, X + hh * K1, None, sign)[0],
                     span, rtol, atol)
    active = span > 0
    attempts = np.zeros(N, dtype=np.int64)
    accepted_steps = np.zeros(N, dtype=np.int64)
    last_event = np.full(N, -np.inf)
    burst = np.zeros(N, dtype=np.int64)
    events = []
    store = _Store() if dense else None

    while True:
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        ta, ha = t[act], h[act]
        target = t1[act]
        if breakpoints.size:
            # end steps at kinks of the controls (sample times)
            nxt = np.searchsorted(breakpoints, ta, side="right")
            bp = breakpoints[np.minimum(nxt, breakpoints.size - 1)]
            target = np.where((nxt < breakpoints.size) & (bp < target), bp, target)
        remaining = target - ta
        land = ha * (1.0 + 1e-6) >= remaining
        ha = np.where(land, remaining, ha)
        finish = land & (target == t1[act])
        Xa, K1a, sa = X[:, act], K1[:, act], sign[:, act]
        Da = KD1a = None
        if nd:
            Da, KD1a = D[:, :, act], KD1[:, :, act]
        x5, D5, est, x35, D35 = rk_step(rhs, act, ta, ha, Xa, K1a, Da, KD1a, sa)
        err = scaled_error_norm(est, Xa, x5, rtol, atol)
        acc = err <= 1.0
        finite = np.isfinite(err)
        if not finite.all():
            acc &= finite
            err = np.where(finite, err, np.inf)
        fac = controller.factor(err, acc)
        attempts[act] += 1
        over = attempts[act] > max_steps
        if over.any():
            k = int(np.flatnonzero(over)[0])
            fail(IntegrationStatus.MAX_STEPS, act[k], ta[k], max_steps=max_steps)
        h_next = ha * fac
        rej = ~acc
        if rej.any():
            small = rej & (h_next < h_min_arr[act])
            if small.any():
                k = int(np.flatnonzero(small)[0])
                if not np.isfinite(Xa[:, k]).all() or not finite[k]:
                    fail(IntegrationStatus.NOT_FINITE, act[k], ta[k])
                fail(IntegrationStatus.STEP_UNDERFLOW, act[k], ta[k], h=h_next[k],
                     h_min=h_min_arr[act[k]])
            h[act[rej]] = h_next[rej]
        if not acc.any():
            continue

        # ---- accepted steps ------------------------------------------------
        ia = np.flatnonzero(acc)
        cols = act[ia]
        tb = np.where(land[ia], target[ia], ta[ia] + ha[ia])
        hb = ha[ia]
        xa, k1a, x5a, x35a, sab = Xa[:, ia], K1a[:, ia], x5[:, ia], x35[:, ia], sa[:, ia]
        Dq = KDq = D5a = D35a = None
        if nd:
            Dq, KDq, D5a, D35a = Da[:, :, ia], KD1a[:, :, ia], D5[:, :, ia], D35[:, :, ia]
        k1n, KD1n = rhs(cols, tb, x5a, D5a, sab)
        crossing = np.zeros(ia.size, dtype=bool)
        if nsw:
            # sign check at the step end and at tau = 3/5, where the dense
            # output equals eta_3/5 exactly: catches many double crossings
            tmid = ta[ia] + 0.6 * hb
            sig = model.eval_switch(tb, x5a, p[:, cols], rhs.controls(tb))
            sig_mid = model.eval_switch(tmid, x35a, p[:, cols], rhs.controls(tmid))
            side_a = side[:, cols]
            off_mid = sig_mid * side_a < 0
            cross = (sig * side_a < 0) | off_mid
            crossing = cross.any(axis=0)

        plain = np.flatnonzero(~crossing)
        if plain.size:
            c = cols[plain]
            t[c] = tb[plain]
            X[:, c] = x5a[:, plain]
            K1[:, c] = k1n[:, plain]
            if nd:
                D[:, :, c] = D5a[:, :, plain]
                KD1[:, :, c] = KD1n[:, :, plain]
            h[c] = h_next[ia[plain]]
            accepted_steps[c] += 1
            active[c] = ~finish[ia[plain]]
            if store is not None:
                sel = (lambda a: None if a is None else a[..., plain])
                store.add(c, ta[ia[plain]], hb[plain], sab[:, plain], xa[:, plain], k1a[:, plain],
                          x5a[:, plain], k1n[:, plain], x35a[:, plain], sel(Dq), sel(KDq),
                          sel(D5a), sel(KD1n), sel(D35a))
        if not crossing.any():
            continue

        # ---- steps with a switch: locate, shorten, fire --------------------
        ic = np.flatnonzero(crossing)
        cc = cols[ic]
        tc0, hc = ta[ia[ic]], hb[ic]
        xc0, k1c0, x5c, k1nc, x35c = xa[:, ic], k1a[:, ic], x5a[:, ic], k1n[:, ic], x35a[:, ic]
        pair_sw, pair_k = np.nonzero(cross[:, ic])         # switch index, column in ic
        V = np.stack([xc0, hc * k1c0, x5c, hc * k1nc, x35c])  # (5, nx, m)
        pcols = cc[pair_k]

        def g(tq, live, _V=V, _pk=pair_k, _sw=pair_sw, _t0=tc0, _h=hc, _pc=pcols):
            k = _pk[live]
            tau = (tq[live] - _t0[k]) / _h[k]
            w = interpolant_weights(tau)
            xq = np.einsum("im,ixm->xm", w, _V[:, :, k])
            s = model.eval_switch(tq[live], xq, p[:, _pc[live]], rhs.controls(tq[live]))
            return s[_sw[live], np.arange(live.size)]

        f0 = model.eval_switch(tc0[pair_k], xc0[:, pair_k], p[:, pcols],
                               rhs.controls(tc0[pair_k]))[pair_sw, np.arange(pair_k.size)]
        f1 = sig[:, ic][pair_sw, pair_k]
        fm = sig_mid[:, ic][pair_sw, pair_k]
        ta_pair, tm_pair = tc0[pair_k], tmid[ic][pair_k]
        tb_pair = ta_pair + hc[pair_k]
        # bracket: [t_k, t_mid] if sigma is already across at tau = 3/5, else
        # [t_mid, t_k+1] (also when sigma starts at a switch point on the wrong
        # side of zero by rounding, e.g. the ball just after a bounce)
        # a step starting at a switch point may see sigma there on the wrong
        # side of zero (rounding); the switch logic guaranteed sigma is on its
        # side a moment later, so the bracket starts there
        side_pair = side[pair_sw, pcols]
        shift = f0 * side_pair <= 0
        if shift.any():
            s_idx = np.flatnonzero(shift)
            t_shift = ta_pair.copy()
            t_shift[s_idx] = ta_pair[s_idx] + np.minimum(1e-8 * span_scale[pcols[s_idx]],
                                                         0.01 * hc[pair_k[s_idx]])
            f0 = f0.copy()
            f0[s_idx] = g(t_shift, s_idx)
            ta_pair = t_shift
        first_half = off_mid[:, ic][pair_sw, pair_k]
        lo = np.where(first_half, ta_pair, tm_pair)
        hi = np.where(first_half, tm_pair, tb_pair)
        flo = np.where(first_half, f0, fm)
        fhi = np.where(first_half, fm, f1)
        xtol = 4 * np.finfo(float).eps * np.maximum(np.abs(tb_pair), span_scale[pcols])
        roots = brent_roots(g, lo, hi, flo, fhi, xtol)
        roots = np.clip(roots, tc0[pair_k], tb_pair)
        slope_pair = (np.abs(flo) + np.abs(fhi)) / (hi - lo)
        ts = np.full(ic.size, np.inf)
        np.minimum.at(ts, pair_k, roots)
        fire = np.zeros((nsw, ic.size), dtype=bool)
        fire[pair_sw, pair_k] = roots - ts[pair_k] <= sim_tol[pcols]
        slope = np.ones((nsw, ic.size))
        slope[pair_sw, pair_k] = slope_pair
        at_end = ts >= t1[cc] - sim_tol[cc]
        ts = np.where(at_end, t1[cc], ts)
        hs = ts - tc0
        # recompute the shortened step (Algorithm 4.2: "compute and perform step
        # for new step length"); steps hitting the root at their end keep theirs
        xm, k1m = x5c.copy(), k1nc.copy()
        x35m = x35c.copy()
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
                                            sab[:, ic][:, r])
            k1r, KDr = rhs(cc[r], ts[r], xr, Dr, sab[:, ic][:, r])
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
            store.add(cc, tc0, hpos, sab[:, ic], xc0, k1c0, xm, k1m, x35m, Dc0, KDc0, Dm, KDm, D35m)

        # fire switches in index order (simultaneous ones sequentially)
        sign_c, side_c = sab[:, ic].copy(), side[:, cc].copy()
        f_c = k1m
        for j in range(nsw):
            sub = np.flatnonzero(fire[j])
            if sub.size == 0:
                continue
            xp, fp, Dp, sp_, sdp = fire_switch(
                ctx, j, cc[sub], cc[sub], ts[sub], xm[:, sub], f_c[:, sub],
                None if Dm is None else Dm[:, :, sub], sign_c[:, sub], side_c[:, sub],
                slope[j, sub])
            xm[:, sub], f_c[:, sub], sign_c[:, sub], side_c[:, sub] = xp, fp, sp_, sdp
            if nd:
                Dm[:, :, sub] = Dp
            for k in sub:
                events.append((int(cc[k]), float(ts[k]), j))
        # k1 (and directions) of the post-switch state for the next step
        k1p, KDp = rhs(cc, ts, xm, Dm, sign_c)
        gap = ts - last_event[cc]
        burst[cc] = np.where(gap <= BURST_WINDOW * span_scale[cc], burst[cc] + 1, 1)
        last_event[cc] = ts
        chat = burst[cc] > MAX_BURST
        if chat.any():
            k = int(np.flatnonzero(chat)[0])
            j = int(np.flatnonzero(fire[:, k])[0])
            fail(IntegrationStatus.CHATTERING, cc[k], ts[k], switch=model.switches[j],
                 count=int(burst[cc[k]]),
                 window=float(BURST_WINDOW * span_scale[cc[k]] * burst[cc[k]]))
        t[cc] = ts
        X[:, cc] = xm
        K1[:, cc] = k1p
        sign[:, cc] = sign_c
        side[:, cc] = side_c
        if nd:
            D[:, :, cc] = Dm
            KD1[:, :, cc] = KDp
        h[cc] = np.maximum(h_next[ia[ic]], hs)  # the controller's proposal of the long step
        accepted_steps[cc] += (hs > 0)
        active[cc] = ~at_end

    return Solution(model=model, t0=t0, t1=t1, x0=x0, p=p, control=control, rhs=rhs,
                    x_end=X, sign_end=sign, D_end=D, nd=nd, sens_params=sens_params,
                    store=store, events=events, n_steps=int(accepted_steps.sum()),
                    steps_per_trajectory=accepted_steps, n_attempts=int(attempts.sum()),
                    n_rhs=rhs.n_calls)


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
        self.events = sorted(events, key=lambda e: (e[0], e[1], e[2]))
        self.n_steps = n_steps
        self.steps_per_trajectory = steps_per_trajectory
        self.n_attempts = n_attempts
        self.n_rhs = n_rhs
        self._dense = store is not None
        if store is not None:
            self._build_dense(store, t0.shape[0])

    # -- dense output ----------------------------------------------------------
    def _build_dense(self, store, N):
        nx, nsw = self.model.n_states, self.model.n_switches
        if store.traj:
            traj = np.concatenate(store.traj)
            tst = np.concatenate(store.t)
            order = np.lexsort((tst, traj))
            self._traj = traj[order]
            self._tstart = tst[order]
            self._h = np.concatenate(store.h)[order]
            self._sign = np.concatenate(store.sign, axis=1)[:, order]
            # the big coefficient arrays stay in storage order; queries go
            # through the permutation (gathers only the pieces asked for)
            self._perm = order
            self._V = np.concatenate(store.V)
            self._VD = np.concatenate(store.VD) if store.VD else None
        else:
            self._traj = np.zeros(0, int)
            self._tstart = self._h = np.zeros(0)
            self._sign = np.zeros((nsw, 0))
            self._V = np.zeros((0, 5, nx))
            self._VD = None
            self._perm = np.zeros(0, int)
        counts = np.bincount(self._traj, minlength=N)
        self._first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self._count = counts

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
        x = np.einsum("im,mix->xm", w, self._V[piece])
        D = None
        if sensitivities:
            D = np.einsum("im,mixd->xdm", w, self._VD[piece])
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
        nd = self._VD.shape[-1] if (sensitivities and self._VD is not None) else 0
        step = max(1, chunk // (1 + nd))
        parts = [self._outputs_chunk(t[a:a + step], traj[a:a + step], sensitivities, time_derivative)
                 for a in range(0, M, step)] or [self._outputs_chunk(t, traj, sensitivities, time_derivative)]
        result = tuple(np.concatenate(items, axis=-1) for items in zip(*parts))
        return result[0] if len(result) == 1 else result

    def _outputs_chunk(self, t, traj, sensitivities, time_derivative):
        model, rhs = self.model, self._rhs
        idx, x, D = self._eval(t, traj, sensitivities)
        sign = self._sign[:, idx]
        p = self.p[:, traj]
        u = rhs.controls(t)
        y = model.eval_output(t, x, p, u, sign)
        out = [y]
        if sensitivities:
            ny, nx, M = y.shape[0], x.shape[0], t.size
            nd = D.shape[1]
            E = rhs.E
            p_term = rhs.p_term[:, traj]
            eps = direction_eps(x, D, p_term)
            xd = (x[:, None, :] + eps[None] * D).reshape(nx, nd * M)
            pd = (p[:, None, :] + eps[None] * E[:, :, None]).reshape(p.shape[0], nd * M)
            yd = model.eval_output(np.tile(t, nd), xd, pd, np.tile(u, (1, nd)),
                                   np.tile(sign, (1, nd)))
            H = (yd.reshape(ny, nd, M) - y[:, None, :]) / eps[None]
            out += [H[:, :nx], H[:, nx:]]
        if time_derivative:
            f = model.eval_rhs(t, x, p, u, sign)
            dt = TIME_FD * np.maximum(self.t1[traj] - self.t0[traj], 1e-3 * np.abs(t))
            dt = np.where(dt > 0, dt, TIME_FD)
            tt = np.concatenate([t + dt, t - dt])
            xx = np.concatenate([x + dt * f, x - dt * f], axis=1)
            yy = model.eval_output(tt, xx, np.tile(p, (1, 2)), rhs.controls(tt),
                                   np.tile(sign, (1, 2)))
            M = t.size
            out.append((yy[:, :M] - yy[:, M:]) / (2 * dt))
        return out
