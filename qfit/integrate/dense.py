"""Dense output of a batched integration (seed eq. 4.55-4.58).

Every accepted step of a trajectory is one *piece* on [t_k, t_k + h]: its
modes and the interpolation data V = (y_k, h k1^(k), y_k+1, h k1^(k+1),
eta_3/5), with the same five terms VD for the sensitivity directions.  A
piece of the implicit method has the same form, with the slopes of its own
continuous extension in place of k1 (:class:`qfit.integrate.rodas.RosenbrockStep`),
for the differential and the algebraic states alike.  At
(t, traj) the piece is the last one of traj starting at or before t (the
post-switch piece at a switch time) and

    rho(t_k + tau h) = sum_i beta_i(tau) V_i                        (4.57)

with the base polynomials beta of eq. (4.58).  Output sensitivities
dy/dx0 and dy/dp are directional differences of the output along the
columns of (Gx, Gp) (as the rhs, see :mod:`qfit.integrate.rkf45`); dy/dt
is a central difference along the rhs.
"""

from __future__ import annotations

import numpy as np

from qfit.integrate.model_warnings import watch_model_warnings
from qfit.integrate.rkf45 import direction_eps
from qfit.integrate.switches import TIME_FD
from qfit.integrate.tableau import interpolant_weights

#: dense-output stores up to this many values are joined by concatenation
_SMALL_JOIN = 1 << 18


def _chunk(terms, h, idx, shape):
    """The five interpolation terms (value, slope, value, slope, eta_3/5;
    the slopes times h) of the columns ``idx`` (None: all), as one fresh
    (5,) + shape array in the layout of the working arrays (arrays() moves
    the piece axis first when joining)."""
    S = np.empty((5,) + shape)
    for i, a in enumerate(terms):
        if idx is None:
            if i in (1, 3):
                np.multiply(a, h, out=S[i])
            else:
                S[i] = a
        else:
            np.take(a, idx, axis=a.ndim - 1, out=S[i], mode="clip")
            if i in (1, 3):
                S[i] *= h
    return S


class Store:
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

    def add(self, start, end, idx=None):
        """Store the steps from ``start`` (a WorkingSet: cols, sign, x, k1,
        D, KD1 at the step starts) to ``end`` (a Step: t_start, length, x,
        k1, x35, D, KD1, D35) of the columns ``idx`` (None: all); steps of
        length <= 0 are skipped.  Everything is copied."""
        h = end.length
        if idx is None:
            keep = h > 0
            if not keep.all():
                idx = np.flatnonzero(keep)
        else:
            keep = h[idx] > 0
            if not keep.all():
                idx = idx[keep]
        if idx is None:
            n = start.cols.size
            traj, t, h = np.array(start.cols, dtype=np.int64), np.array(end.t_start), np.array(h)
            sign = np.array(start.sign, dtype=self.sign_dtype)
        else:
            n = idx.size
            if n == 0:
                return
            traj = start.cols[idx].astype(np.int64, copy=False)
            t, h = end.t_start[idx], h[idx]
            sign = start.sign.take(idx, axis=1).astype(self.sign_dtype, copy=False)
        self.traj.append(traj)
        self.t.append(t)
        self.h.append(h)
        self.sign.append(sign)
        k_start, k_end, KD_start, KD_end = end.interpolation_slopes(start)
        V = _chunk((start.x, k_start, end.x, k_end, end.x35), h, idx, (self.nx, n))
        self.V.append(V)
        if self.nd and start.D is not None:
            VD = _chunk((start.D, KD_start, end.D, KD_end, end.D35), h, idx,
                        (self.nx, self.nd, n))
            self.VD.append(VD)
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


class Solution:
    """Result of :func:`integrate`: end values, events and dense output."""

    def __init__(self, batch, end, events, store):
        """From the inputs ``batch`` (working.Batch), the end values ``end``
        (working.EndValues), the events sorted by (trajectory, time, switch)
        and the dense-output store (None: no dense output)."""
        self.model = model = batch.model
        self.t0, self.t1, self.x0, self.p = batch.t0, batch.t1, batch.x0, batch.p
        self.control = batch.control
        self._rhs = batch.rhs
        self.x_end = end.x
        self.sign_end = end.sign
        nd = batch.nd
        self.sensitivities = nd > 0
        self.sens_params = batch.sens_params
        nx = model.n_states
        self.Gx_end = end.D[:, :nx, :] if nd else None
        self.Gp_end = end.D[:, nx:, :] if nd else None
        self.events = events
        self.n_steps = int(end.accepted.sum())
        self.steps_per_trajectory = end.accepted
        self.n_attempts = int(end.attempts.sum())
        #: accepted steps of each trajectory made by the implicit method (N,)
        self.rodas_steps_per_trajectory = end.rodas_accepted
        self.n_rhs = batch.rhs.n_calls
        self._dense = store is not None
        if store is not None:
            self._build_dense(store, self.t0.shape[0])

    @property
    def steps_by_method(self) -> dict:
        """Accepted steps summed over the trajectories, per stepper:
        {"rkf45": ..., "rodas": ...}."""
        rodas = int(self.rodas_steps_per_trajectory.sum())
        return {"rkf45": self.n_steps - rodas, "rodas": rodas}

    @property
    def method_per_trajectory(self) -> list:
        """Per trajectory "rodas" if the implicit method made any of its
        steps, else "rkf45"."""
        return ["rodas" if k else "rkf45" for k in self.rodas_steps_per_trajectory]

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
        # start times that increase across trajectories too (shooting
        # intervals, one trajectory) allow one search over all pieces
        self._sorted = bool(np.all(self._tstart[1:] >= self._tstart[:-1]))

    def _pieces(self):
        if self._V is None:
            self._V, self._VD = self._store.arrays()
            self._store = None
        return self._V, self._VD

    def _locate(self, t, traj):
        """Index of the stored piece holding (t, traj): the last piece of
        traj that starts at or before t (right piece at a switch; its first
        piece if none does).  One binary search over all pieces when their
        start times are sorted overall, clipped to the pieces of traj (the
        same index), else a vectorized bisection per trajectory."""
        lo = self._first[traj]
        count = self._count[traj]
        if np.any(count == 0):
            raise ValueError("dense output requested for a trajectory with t0 == t1")
        if self._sorted and not np.isnan(t).any():
            idx = np.searchsorted(self._tstart, t, side="right")
            idx -= 1
            np.maximum(idx, lo, out=idx)
            return np.minimum(idx, lo + count - 1, out=idx)
        lo = lo.copy()
        hi = lo + count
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
        with watch_model_warnings():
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
        with watch_model_warnings():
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
