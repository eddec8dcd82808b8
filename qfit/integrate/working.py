"""The arrays of one batched integration (seed Algorithm 4.2 for N trajectories).

:class:`Batch` holds the inputs, :class:`WorkingSet` the trajectories still
running in compact columns, :class:`Step` one attempted step of every
column, :class:`EndValues` the results of all N trajectories.  Every
per-trajectory array has the trajectory as its last axis, so ``a[..., idx]``
selects columns.  Per-column arithmetic does not depend on which other
columns share a batch, so compacting, parking and taking columns leave the
results of a trajectory bitwise as if it were integrated alone.

Park-and-batch: a step with a crossing is not handled at once; the
trajectory is *parked* (its state stays, so the next iteration recomputes
the very same step bitwise) until PARK_FRACTION of the running trajectories
are parked, one has waited PARK_AGE iterations, or all are parked; then all
parked crossings are located and fired in one batch, which runs the switch
handling on fewer, larger batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARK_FRACTION = 0.3
PARK_AGE = 12


def columns_of(a, idx):
    """a[..., idx] (None stays None), spelled out per rank: numpy's fast
    path for 1-D integer indexing does not take an Ellipsis."""
    if a is None:
        return None
    if a.ndim == 1:
        return a[idx]
    if a.ndim == 2:
        return a[:, idx]
    return a[..., idx]


@dataclass(frozen=True, eq=False)
class Batch:
    """The checked inputs of one integration: t0, t1, scale = max(t1 - t0,
    tiny) (N,); x0 (nx, N); p (np, N); the batch rhs; ``nd`` sensitivity
    directions (0: none) for the parameter columns ``sens_params``."""

    model: object
    t0: np.ndarray
    t1: np.ndarray
    scale: np.ndarray
    x0: np.ndarray
    p: np.ndarray
    control: object
    rhs: object
    sens_params: np.ndarray
    nd: int


class EndValues:
    """Per trajectory of the batch: state x, modes sign and directions D at
    t1 (None without sensitivities), accepted steps (of them by the implicit
    method: rodas_accepted) and step attempts.
    Trajectories with t0 == t1 keep their initial values."""

    def __init__(self, x, sign, D):
        self.x, self.sign, self.D = x, sign, D
        self.accepted = np.zeros(x.shape[1], dtype=np.int64)
        self.attempts = np.zeros(x.shape[1], dtype=np.int64)
        self.rodas_accepted = np.zeros(x.shape[1], dtype=np.int64)


class WorkingSet:
    """The running trajectories; column k is trajectory ``cols[k]``.

    State, replaced by the accepted step (:meth:`adopt`): time t, proposed
    step size h (n,); x, k1 = f(t, x) (nx, n); directions D and their
    derivatives KD1 (nx, nd, n), None without sensitivities;
    ``perturbation``, :meth:`BatchRHS.perturbation` at (x, D) when known.
    Changed in place at switches: modes sign and the sides of the switching
    functions side (nsw, n); time of the last switch and length of the
    current burst of switches, last_switch and burst (n,).  Fixed per
    trajectory: t1, h_min, scale (interval length), sim_tol (roots closer
    than this are simultaneous).  Counters: attempts, accepted, parked
    (iterations the crossing step has waited, 0: not parked).  The stepper
    (:mod:`qfit.integrate.rodas`): ``implicit`` (n,) columns stepped by the
    implicit method since their accepted step ``implicit_from`` (and for
    ``rodas_done`` steps in earlier implicit spells); its J
    (nx, nx, n) and f_t (nx, n) (None with RKF4(5) alone), ``jac_fresh``: J
    is usable, ``jac_age``: accepted steps since it was formed.
    """

    COLUMNS = ("t", "h", "x", "k1", "D", "KD1", "sign", "side", "last_switch", "burst",
               "t1", "h_min", "scale", "sim_tol", "attempts", "accepted", "parked",
               "implicit", "implicit_from", "rodas_done", "jac", "ft", "jac_fresh", "jac_age")

    def __init__(self, cols, columns, rhs, idx=None):
        """Trajectories ``cols`` from the arrays ``columns`` (a dict with
        every name of COLUMNS, None for absent directions): their columns
        ``idx``, by default ``cols`` (arrays of the whole batch)."""
        self.cols = cols
        self._rhs = rhs
        self.nd = rhs.nd
        self.perturbation = None
        self.any_parked = False
        self._set(columns, cols if idx is None else idx)

    def _set(self, columns, idx):
        for name in self.COLUMNS:
            setattr(self, name, columns_of(columns[name], idx))

    def _arrays(self):
        return {name: getattr(self, name) for name in self.COLUMNS}

    @property
    def n(self) -> int:
        return self.cols.size

    def take(self, idx):
        """A working set of the columns ``idx`` (copies; no perturbation)."""
        return WorkingSet(self.cols[idx], self._arrays(), self._rhs, idx)

    def keep(self, idx):
        """Keep only the columns ``idx``."""
        self.cols = self.cols[idx]
        self._set(self._arrays(), idx)
        if self.perturbation is not None:
            self.perturbation = self._rhs.keep_columns(self.perturbation, idx)

    def retire(self, leave, end):
        """Write the columns of the mask ``leave`` into the end values and
        drop them from the working set."""
        done = np.flatnonzero(leave)
        traj = self.cols[done]
        end.x[:, traj] = self.x[:, done]
        end.sign[:, traj] = self.sign[:, done]
        if self.nd:
            end.D[:, :, traj] = self.D[:, :, done]
        end.accepted[traj] = self.accepted[done]
        end.attempts[traj] = self.attempts[done]
        end.rodas_accepted[traj] = self.rodas_done[done] + np.where(
            self.implicit[done], self.accepted[done] - self.implicit_from[done], 0)
        self.keep(np.flatnonzero(~leave))

    def count_attempts(self):
        """One attempt more per column; a parked column repeats an attempt
        already counted."""
        if self.any_parked:
            self.attempts += self.parked == 0
        else:
            self.attempts += 1

    def park(self, ic) -> bool:
        """Park the crossing steps ``ic`` (module doc).  True: they wait;
        False: the parked crossings are due now (their marks are cleared)."""
        waited = self.parked[ic]
        self.parked[:] = 0
        self.parked[ic] = waited + 1
        n = self.n
        if ic.size >= PARK_FRACTION * n or ic.size == n or int(self.parked[ic].max()) >= PARK_AGE:
            self.parked[ic] = 0
            self.any_parked = False
            return False
        self.any_parked = True
        return True

    def adopt(self, step):
        """The step's end values become the state (columns that did not
        advance hold their old values, see :meth:`Step.hold`)."""
        self.t, self.x, self.k1, self.h = step.t, step.x, step.k1, step.h
        self.perturbation = step.perturbation
        if self.nd:
            self.D, self.KD1 = step.D, step.KD1


class Step:
    """One attempted step (RKF4(5) or RODAS5P) of every column of a working set.

    Set by the loop as it goes: t_start, length (n,), the point aimed at
    ``target``, ``land`` (the step ends at target) and ``finish`` (it ends
    at t1); from the stepper x (the 5th-order solution), est (error
    estimate), x35 (eta_3/5) (nx, n) and D, D35 (nx, nd, n); from the error
    control ``accepted`` (mask), ``rejected`` (indices or None) and the next
    step sizes h; at the end point t, the controls u, k1, KD1 and the
    perturbation there; for models with switches t_mid = t_start + 3/5
    length, sigma and sigma_mid at t and t_mid (nsw, n), off_mid (sigma_mid
    on the wrong side) and cross (a switch crossed).
    """

    __slots__ = ("t_start", "length", "target", "land", "finish", "x", "D", "est", "x35",
                 "D35", "accepted", "rejected", "h", "t", "u", "k1", "KD1", "perturbation",
                 "t_mid", "sigma", "sigma_mid", "off_mid", "cross",
                 "k_start", "k_end", "KD_start", "KD_end")
    TAKEN = ("t_start", "length", "x", "k1", "x35", "D", "KD1", "D35", "h", "t_mid",
             "sigma", "sigma_mid", "off_mid", "cross", "k_start", "k_end", "KD_start",
             "KD_end")

    def __init__(self, t_start, length, target, land, finish):
        self.t_start, self.length, self.target = t_start, length, target
        self.land, self.finish = land, finish
        # the slopes of the pieces' interpolants at their ends where they
        # are not the k1 there: set by the implicit stepper (rodas.RosenbrockStep)
        self.k_start = self.k_end = self.KD_start = self.KD_end = None

    def take_implicit(self, part, idx=None, ws=None):
        """The implicit stepper's RosenbrockStep ``part`` for the columns
        ``idx`` (None: all, else the explicit columns are set already and
        their slopes are ws's k1 at the start, k1 at the end once known:
        :meth:`explicit_end_slopes`)."""
        if idx is None:
            self.x, self.D, self.est, self.x35, self.D35 = part[:5]
            self.k_start, self.k_end = part.k_start, part.k_end
            self.KD_start, self.KD_end = part.KD_start, part.KD_end
            return
        self.k_start, self.k_end = ws.k1.copy(), np.empty_like(ws.k1)
        if ws.nd:
            self.KD_start, self.KD_end = ws.KD1.copy(), np.empty_like(ws.KD1)
        for name in ("x", "est", "x35", "D", "D35", "k_start", "k_end", "KD_start", "KD_end"):
            a = getattr(self, name)
            if a is not None:
                a[..., idx] = getattr(part, name)

    def explicit_end_slopes(self, implicit):
        """k_end (and KD_end) of the explicit columns (~``implicit``): k1 at
        the end of their steps."""
        explicit = ~implicit
        self.k_end[:, explicit] = self.k1[:, explicit]
        if self.KD_end is not None:
            self.KD_end[:, :, explicit] = self.KD1[:, :, explicit]

    def interpolation_slopes(self, start):
        """(k at the start, k at the end, KD at the start, KD at the end) of
        the pieces' interpolants (nx, n), (nx, nd, n): the k1 of the start
        ``start`` and of the end, unless the implicit stepper set them."""
        return (start.k1 if self.k_start is None else self.k_start,
                self.k1 if self.k_end is None else self.k_end,
                start.KD1 if self.KD_start is None else self.KD_start,
                self.KD1 if self.KD_end is None else self.KD_end)

    def take(self, idx):
        """A step of the columns ``idx`` (copies of the fields in TAKEN)."""
        part = object.__new__(Step)
        for name in self.TAKEN:
            setattr(part, name, columns_of(getattr(self, name), idx))
        return part

    def hold(self, ws, idx):
        """Columns ``idx`` do not advance: the step ends where it started."""
        self.t[idx] = ws.t[idx]
        self.x[:, idx] = ws.x[:, idx]
        if ws.nd:
            self.D[:, :, idx] = ws.D[:, :, idx]

    def hold_slopes(self, ws, idx):
        """k1 (and KD1) of the columns ``idx`` are those at the step start."""
        self.k1[:, idx] = ws.k1[:, idx]
        if ws.nd:
            self.KD1[:, :, idx] = ws.KD1[:, :, idx]

    def repeat(self, ws, idx):
        """Columns ``idx`` will repeat this very step (parked)."""
        self.hold(ws, idx)
        self.hold_slopes(ws, idx)
        self.h[idx] = ws.h[idx]
