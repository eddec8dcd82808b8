r"""Newton's method on the constraint of a model with algebraic states.

For N columns at once, z with g(t, x, z, p, u) = 0 (:mod:`qfit.models.base`):

.. math::  z^{k+1} = z^k - \lambda_k\, g_z(z^k)^{-1} g(z^k),

g_z by forward differences (one model call over nz N columns),
:math:`\lambda_k` halved from 1 until :math:`\|g\|_2` decreases by the
Armijo factor (at most :data:`NEWTON_HALVINGS` times), until the full step
is below :data:`NEWTON_TOL` (1 + |z|) in every component.  A column that
does not converge in :data:`NEWTON_ITERATIONS` iterations, meets a singular
g_z or values that are not finite keeps z = NaN and its reason; the caller
decides (:mod:`qfit.integrate.dae` stops an integration with a message,
the state-space form of :class:`qfit.models.base.Model` returns NaN).
It imports nothing of qfit, so that the Model base class can use it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: forward-difference step relative to max(1, |value|): sqrt(machine epsilon)
FD_STEP = 1.4901161193847656e-08
#: Newton's method on g: the full step is below NEWTON_TOL (1 + |z|) in every
#: component; at most NEWTON_ITERATIONS iterations, the step halved at most
#: NEWTON_HALVINGS times per iteration
NEWTON_TOL = 1e-12
NEWTON_ITERATIONS = 50
NEWTON_HALVINGS = 10
#: the sufficient decrease of ||g|| a damped step must give (Armijo)
ARMIJO = 1e-4


@dataclass(frozen=True, eq=False)
class AlgebraicSolve:
    """The outcome of :func:`solve_algebraic` for N columns: z (nz, N) (NaN
    where it failed), ``converged`` (N,), the residual norm |g|_2 (N,) at the
    last iterate and why each failed column failed (index -> reason)."""

    z: np.ndarray
    converged: np.ndarray
    g_norm: np.ndarray
    last: np.ndarray
    reasons: dict

    def first_failure(self) -> int | None:
        bad = np.flatnonzero(~self.converged)
        return int(bad[0]) if bad.size else None


def algebraic_start(model, t, x, p, u, z_start):
    """Where Newton's method starts: ``z_start`` or the model's algebraic_guess."""
    if z_start is not None:
        return np.array(z_start, dtype=float).reshape(model.n_algebraic, t.shape[0])
    return model._rows(model.algebraic_guess(t, x, p, u), model.n_algebraic, t, "algebraic_guess")


def constraint_of(model, t, x, z, p, u):
    """g (nz, n) of a model with algebraic states."""
    return model.eval_algebraic("constraint", t, x, z, p, u)


def tiled(a, reps):
    """a (rows, n) repeated ``reps`` times along the columns (block-major)."""
    return np.tile(a, (1, reps)) if a is not None else None


def constraint_jacobian(model, t, x, z, p, u, g):
    """g_z (n, nz, nz) by forward differences, one model call over nz n columns."""
    nz, n = z.shape
    delta = FD_STEP * np.maximum(1.0, np.abs(z))                      # (nz, n)
    zz = np.repeat(z[:, None, :], nz, axis=1)                          # (nz, nz(dir), n)
    zz[np.arange(nz), np.arange(nz), :] += delta
    gg = constraint_of(model, np.tile(t, nz), tiled(x, nz), zz.reshape(nz, nz * n),
                       tiled(p, nz), tiled(u, nz))
    J = (gg.reshape(nz, nz, n) - g[:, None, :]) / delta[None, :, :]     # (row, dir, n)
    return np.moveaxis(J, 2, 0)


def regular_solve(J, B):
    """J^{-1} B for a stack J (n, k, k), B (n, k, m); NaN where J is singular
    or not finite (numpy's solve fails the whole stack on one singular matrix)."""
    ok = np.isfinite(J).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    if ok.any():
        sv = np.linalg.svd(np.where(ok[:, None, None], J, 0.0), compute_uv=False)
        ok &= sv[:, -1] > 1e-13 * np.maximum(sv[:, 0], 1e-300)
    X = np.full(B.shape, np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(J[ok], B[ok])
    return X, ok


def _newton_steps(J, g):
    """-J^{-1} g per column (n, nz, nz), (nz, n); NaN columns where J is singular."""
    step, ok = regular_solve(J, -g.T[:, :, None])
    return step[:, :, 0].T, ok


def solve_algebraic(model, t, x, p, u, z_start=None) -> AlgebraicSolve:
    """z with g(t, x, z, p, u) = 0 for every column (module doc), from
    ``z_start`` (nz, N) or the model's algebraic_guess.  Never raises for a
    column that fails: its z is NaN and its reason recorded."""
    t = np.asarray(t, dtype=float).reshape(-1)
    z = algebraic_start(model, t, x, p, u, z_start)
    n = t.shape[0]
    with np.errstate(all="ignore"):
        g = constraint_of(model, t, x, z, p, u)
    state = _NewtonState(z, g, n)
    active = np.flatnonzero(np.isfinite(g).all(axis=0) & np.isfinite(z).all(axis=0))
    state.fail(np.setdiff1d(np.arange(n), active), "gave a constraint() value that is not "
               "finite at the start")
    for _ in range(NEWTON_ITERATIONS):
        if not active.size:
            break
        active = state.iterate(model, active, t, x, p, u)
    state.fail(active, f"did not converge in {NEWTON_ITERATIONS} iterations")
    return state.outcome()


class _NewtonState:
    """The iterates of :func:`solve_algebraic` (all columns) and the columns' fates."""

    def __init__(self, z, g, n):
        self.z, self.g = z.copy(), g.copy()
        self.last = z.copy()
        self.converged = np.zeros(n, dtype=bool)
        self.reasons = {}

    def fail(self, cols, reason):
        for k in np.asarray(cols, dtype=np.int64):
            self.reasons.setdefault(int(k), reason)

    def iterate(self, model, cols, t, x, p, u):
        """One damped Newton step of the columns ``cols``; returns those still running."""
        sel = (t[cols], x[:, cols], p[:, cols], None if u is None else u[:, cols])
        z, g = self.z[:, cols], self.g[:, cols]
        with np.errstate(all="ignore"):
            J = constraint_jacobian(model, sel[0], sel[1], z, sel[2], sel[3], g)
        step, regular = _newton_steps(J, g)
        self.fail(cols[~regular], "met a singular Jacobian dg/dz (the model is not of "
                  "index 1 there, or the start lies where the constraint has no regular root)")
        done = regular & (np.abs(step) <= NEWTON_TOL * (1.0 + np.abs(z))).all(axis=0)
        z_new, g_new = self._damped(model, sel, z, g, np.where(regular, step, 0.0), done)
        finite = np.isfinite(g_new).all(axis=0) & np.isfinite(z_new).all(axis=0)
        self.fail(cols[regular & ~finite], "reached values where constraint() is not finite")
        keep = regular & finite
        self.z[:, cols[keep]], self.g[:, cols[keep]] = z_new[:, keep], g_new[:, keep]
        self.last[:, cols] = np.where(keep, z_new, z)
        self.converged[cols[keep & done]] = True
        return cols[keep & ~done]

    @staticmethod
    def _damped(model, sel, z, g, step, done):
        """z + lambda step, g there: lambda halved until ||g|| decreases enough."""
        t, x, p, u = sel
        norm = np.linalg.norm(g, axis=0)
        lam = np.ones(z.shape[1])
        z_new, g_new = z + step, None
        with np.errstate(all="ignore"):
            g_new = constraint_of(model, t, x, z_new, p, u)
            for _ in range(NEWTON_HALVINGS):
                worse = ~done & ~(np.linalg.norm(g_new, axis=0) <= (1 - ARMIJO * lam) * norm)
                if not worse.any():
                    break
                lam[worse] *= 0.5
                idx = np.flatnonzero(worse)
                z_new[:, idx] = z[:, idx] + lam[idx] * step[:, idx]
                g_new[:, idx] = constraint_of(model, t[idx], x[:, idx], z_new[:, idx], p[:, idx],
                                              None if u is None else u[:, idx])
        return z_new, g_new

    def outcome(self) -> AlgebraicSolve:
        z = self.z.copy()
        z[:, ~self.converged] = np.nan
        return AlgebraicSolve(z=z, converged=self.converged.copy(),
                              g_norm=np.linalg.norm(self.g, axis=0), last=self.last,
                              reasons=self.reasons)
