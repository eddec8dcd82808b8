r"""Why a trajectory cannot go on: non-finite values, stiffness, a collapsing
step size, and the messages that say so.

*Non-finite values.*  The stepper marks a step whose stages are not all
finite (:func:`qfit.integrate.rkf45.rk_step`); the error control rejects it
like a step that fails the tolerance, because a shorter step may stay where
the model is defined (a stage is not a point of the trajectory).  The
trajectory stops at once where the rhs is not finite *at* a point of the
trajectory (its start, the end of an accepted step, after a switch): no step
can leave such a point.  Otherwise it stops when the rejected steps fall
below the collapse floor h_min (below).  :func:`not_finite` names the model,
the stage or point, the state, parameter and control values.

*Step-size collapse.*  ``h_min`` defaults to
:math:`\max(10^{-12}\,(t_1 - t_0),\ 64\,\varepsilon \max(|t_0|, |t_1|, t_1 - t_0))`:
a rejected step whose successor would be shorter fails at once, and
:data:`COLLAPSE_STEPS` accepted steps in a row shorter than h_min (an
accurate approach to a singularity, such as a finite-time blow-up) fail too
(counted from the first short step seen; :class:`CollapseWatch` looks on
every eighth iteration until it sees one).
A step that lands on a kink of the controls or on t1 may be shorter than
h_min; the steps after it regrow by up to five times per step, far fewer
than COLLAPSE_STEPS.

*Stiffness* (Hairer & Wanner, Solving ODEs II, Sec. IV.2, the test of their
DOPRI5).  Stage 5 of RKF4(5) and the first stage of the next step are both
evaluated at :math:`t + h`, at :math:`g_5` and at :math:`x_{k+1}`, so

.. math::  h \varrho = h\,\frac{\|f(t+h, x_{k+1}) - f(t+h, g_5)\|_2}{\|x_{k+1} - g_5\|_2}

estimates :math:`h|\lambda|` for the dominant eigenvalue λ of the Jacobian.
The stability region of the 5th-order solution reaches
:math:`|h\lambda| \approx 3.07` to :math:`3.68` along the left half plane
(3.68 on the negative real axis); a step held there by stability, not by
the tolerance, has :math:`h\varrho >` :data:`STIFF_BOUND`.  The test runs
in bursts: once every :data:`TEST_EVERY` iterations of the loop, then on
every iteration while a trajectory is under suspicion (at most
:data:`MAX_BURST` times); :data:`CONFIRM` stiff steps (reset by :data:`CALM`
non-stiff steps in a row) confirm it.  A confirmed trajectory stops if at its
current step size the rest of its interval would take more steps than its
limit allows (``max_steps``).  One whose rest fits in the limit goes on (a
mildly stiff problem is solved, only slowly), and so does the burst that
runs out; no test follows for :data:`BACKOFF` iterations.

*Switching to the implicit method* (``integrate(method="auto")``,
:class:`StiffnessSwitch`).  The estimate h rho above sees the dominant
eigenvalue only where x_k+1 - g5 points along its eigenvector; on
Robertson's kinetics, whose fast mode lives in a state of size 1e-5, it
stays below the bound for hundreds of steps held at it.  So ``auto`` runs
a power iteration instead: every :data:`AUTO_TEST_EVERY` iterations one
forward difference J v ~ (f(x + delta v) - f(x)) / delta at the ends of the
explicit columns' accepted steps (one model call of one column per
trajectory), rho = |J v| and v <- J v / |J v|, which converges to the
dominant eigenvalue's |lambda| in a few tests (for implicit columns rho is
the spectral radius of their own J);
:data:`AUTO_CONFIRM` tests in a row with h rho(J) > AUTO_CANDIDATE times
STIFF_BOUND make the trajectory a candidate for RODAS5P
(:mod:`qfit.integrate.rodas`).  A
non-stiff problem has h rho(J) far below the bound (its steps are set by
the tolerance), so it never pays more than the test.  A RODAS5P step
costs about two RKF4(5) steps without sensitivities and up to five with
them (the 26 directions of the Powertrain fit), and the
tolerance may hold it near the explicit bound on a mildly stiff problem
(LSODA's question, Petzold 1983: which method takes the longer steps?).  So a
candidate makes one trial RODAS5P step of :data:`SWITCH_BACK` times its
last explicit step (with that J) and turns implicit only if the error
control accepts it.

At tight tolerances the explicit steps of a stiff problem never reach the
bound: the error estimate of the stiff components holds them at h rho ~
0.1 .. 2 (a plateau; on a stiff linear model with lambda = 1e3 at rtol
1e-8, h rho = 1.07 for 37000 steps, where RODAS5P takes 834).  So
AUTO_CONFIRM tests in a row of steps the error control holds (not cut at
a kink, a switch or t1, the next step at most :data:`AUTO_HELD` times as
long) with h rho > :data:`AUTO_PLATEAU` make a candidate as well, with a
trial step of :data:`AUTO_PLATEAU_TRIAL` times its last: only a method
whose steps are that much longer pays (a RODAS5P step with sensitivities
costs up to five RKF4(5) steps), and on a non-stiff problem, whose steps
the accuracy of every component sets, the long trial fails.  It is not
made where a kink of the controls or t1 comes first, since every step ends
there.  Plateau candidates have their own count and hold-back, so failed
long trials (in a transient, say) do not delay the switch at the bound.

The h rho of the explicit steps a trajectory turned implicit from (at most
the bound) is its measure afterwards: a trajectory whose implicit steps stay
below SWITCH_BACK times it for :data:`AUTO_CONFIRM_BACK` tests in a row (rho
from its own J) returns to RKF4(5).  That is twice AUTO_CONFIRM: the
transient after every sample time of a densely sampled control takes RODAS5P
a dozen short steps, and a trajectory sent back there waits at RKF4(5)'s
bound after it (c' = -k (c - u), k = 1e4, u sampled every 0.1 s, rtol 1e-8:
17173 RKF4(5) and 2834 RODAS5P steps with AUTO_CONFIRM, 79 and 3598 with
AUTO_CONFIRM_BACK, rodas alone 3640).  A failed trial at the bound and a
return are not followed by a test for :data:`AUTO_BACKOFF` iterations, twice
as long each time (a plateau trial that fails, or is not made because a kink
or t1 comes first, doubles its own hold-back): a trajectory that keeps
failing its trial or keeps returning from implicit steps less than
:data:`AUTO_USEFUL` times its measure (a mildly stiff problem) is tested
ever more rarely.  A return after an implicit phase that paid, with steps
above AUTO_USEFUL times its measure at :data:`AUTO_USEFUL_TESTS` tests or
more (not necessarily in a row), is a change of the problem, not thrashing:
it starts the doubling over.  Without that, a trajectory that is stiff only
in some phases (a contact, a stiff spring engaged at times) is held on
RKF4(5) at its stability bound for longer every time it enters one: of 60
dead-zone oscillators stiff in contact (lambda up to 1e5, 20 s), one ran out
of steps.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from qfit.integrate.rkf45 import ALPHA, B, FD_STEP
from qfit.integrate.status import IntegrationStatus, fail

#: accepted steps in a row below h_min that are a collapse
COLLAPSE_STEPS = 30
#: h_min's share of the interval length
COLLAPSE_FRACTION = 1e-12
#: h rho above this is a step at the stability bound (module doc)
STIFF_BOUND = 3.0
#: the stiffness test: every TEST_EVERY iterations; CONFIRM stiff steps
#: confirm, CALM non-stiff ones in a row clear a suspicion
TEST_EVERY = 100
CONFIRM = 15
CALM = 6
#: the longest burst of tests, and the pause after a burst that ends without a stop
MAX_BURST = 60
BACKOFF = 1000
#: integrate(method="auto"): a test every AUTO_TEST_EVERY iterations;
#: AUTO_CONFIRM stiff tests in a row switch a trajectory to the implicit method
AUTO_TEST_EVERY = 4
AUTO_CONFIRM = 4
#: and AUTO_CONFIRM_BACK tests in a row of short implicit steps send one
#: back: more than AUTO_CONFIRM, so that the short steps RODAS5P takes
#: through a transient (after each sample time of a densely sampled
#: control, say) do not send back a trajectory that is stiff after it
AUTO_CONFIRM_BACK = 8
#: an implicit trajectory whose steps stay below SWITCH_BACK times the h rho
#: of the explicit steps it came from (at most RKF4(5)'s stability bound)
#: goes back to RKF4(5); it is not tested for stiffness again for
#: AUTO_BACKOFF iterations, twice as long after every return
SWITCH_BACK = 2.0
AUTO_BACKOFF = 12
#: an implicit phase with AUTO_USEFUL_TESTS tests of h rho above AUTO_USEFUL
#: times that measure (steps RKF4(5) could not take) paid: the return after
#: it starts AUTO_BACKOFF's doubling over
AUTO_USEFUL = 10.0
AUTO_USEFUL_TESTS = 2
#: explicit steps with h rho above AUTO_PLATEAU (below the bound: held by
#: the error of the stiff components, module doc) make a candidate whose
#: trial step is AUTO_PLATEAU_TRIAL times longer than its last step
AUTO_PLATEAU = 0.1
AUTO_PLATEAU_TRIAL = 8.0
#: a step is held by the error control if the next one may be at most
#: AUTO_HELD times as long (after a restart the steps grow faster)
AUTO_HELD = 1.5
#: explicit steps with h rho above AUTO_CANDIDATE times the bound make a
#: candidate (the trial step decides): at a tight tolerance RKF4(5)'s steps
#: hover just below the bound (on Robertson's kinetics at rtol 1e-9 for 800
#: steps with h rho ~ 2.5 .. 3, 6617 evaluations against 2664 with 0.8)
AUTO_CANDIDATE = 0.8


class SwitchDecisions(NamedTuple):
    """StiffnessSwitch.update's answer: the working-set columns that are
    candidates for the implicit method, which of them are on a plateau
    (their trial is AUTO_PLATEAU_TRIAL times their last step, else
    SWITCH_BACK times), their last h rho (at most the bound), and the
    columns that turn explicit again."""

    to_implicit: np.ndarray
    plateau: np.ndarray
    ratio: np.ndarray
    to_explicit: np.ndarray

    @property
    def trial_factor(self) -> np.ndarray:
        return np.where(self.plateau, AUTO_PLATEAU_TRIAL, SWITCH_BACK)


def default_h_min(t0, t1, span):
    """The collapse floor h_min of each trajectory (module doc)."""
    rounding = 64 * np.finfo(float).eps * np.maximum(np.maximum(np.abs(t0), np.abs(t1)), span)
    return np.maximum(rounding, COLLAPSE_FRACTION * span)


def all_finite(a) -> bool:
    return bool(np.isfinite(a).all())


# -- messages ----------------------------------------------------------------------
def model_origin(model) -> str:
    """``model NAME (FILE)``, the file relative to the working folder when inside it."""
    import inspect

    try:
        path = inspect.getsourcefile(type(model)) or ""
    except TypeError:
        path = ""
    if path:
        relative = os.path.relpath(path)
        path = relative if not relative.startswith("..") else path
        return f"model {model.name} ({path})"
    return f"model {model.name}"


def _listing(names, values) -> str:
    return ", ".join(f"{name} = {float(v):.6g}" for name, v in zip(names, values))


def point_context(model, t: float, x, p, u=None, f=None) -> str:
    """Lines naming the values at a point: time and states, parameters,
    controls, and the rhs values ``f`` if given."""
    lines = [f"\n  at t = {t:.17g}: states {_listing(model.states, x)}"]
    if model.n_params:
        lines.append(f"  parameters {_listing(model.params, p)}")
    if model.n_controls and u is not None:
        lines.append(f"  controls {_listing(model.controls, u)}")
    if f is not None:
        lines.append(f"  rhs {_listing([name + chr(39) for name in model.states], f)}")
    return "\n".join(lines)


def _kinds(values) -> str:
    values = np.asarray(values)
    nan, inf = bool(np.isnan(values).any()), bool(np.isinf(values).any())
    return "NaN and inf" if nan and inf else ("inf" if inf else "NaN")


def _bad_names(model, f) -> str:
    bad = [f"{name}'" for name, v in zip(model.states, f) if not np.isfinite(v)]
    return ", ".join(bad)


# -- non-finite values ---------------------------------------------------------------
class FailedColumn:
    """One running trajectory at the start of its failed step: working-set
    column ``k`` of trajectory ``cols[k]``."""

    def __init__(self, rhs, ws, k):
        self.rhs, self.model = rhs, rhs.model
        self.traj, self.t, self.x = int(ws.cols[k]), float(ws.t[k]), ws.x[:, k].copy()
        self.k1 = ws.k1[:, k].copy()
        self.KD1 = None if ws.KD1 is None else ws.KD1[:, :, k]
        self.sign = None if ws.sign.shape[0] == 0 else ws.sign[:, k:k + 1]
        self.p = rhs.p[:, self.traj]

    def controls(self, t):
        return self.rhs.controls(np.array([t]))[:, 0]

    def rhs_at(self, t, x):
        return self.model.eval_rhs(np.array([t]), x[:, None], self.p[:, None],
                                   self.rhs.controls(np.array([t])), self.sign)[:, 0]

    def first_bad_stage(self, h):
        """(t_i, x_i, f_i) of the first nominal stage of a step of length h
        that is not finite, or None."""
        stages = [self.k1]
        for i in range(1, 6):
            ti = self.t + ALPHA[i] * h
            xi = self.x + h * sum(B[i, j] * stages[j] for j in range(i))
            with np.errstate(all="ignore"):
                fi = self.rhs_at(ti, xi)
            if not (all_finite(xi) and all_finite(fi)):
                return ti, xi, fi
            stages.append(fi)
        return None


def _origin_rhs(model) -> str:
    return f"rhs() of {model_origin(model)}"


def stop_at_point(column: FailedColumn):
    """The rhs is not finite at the trajectory's own point: stop (module doc)."""
    model = column.model
    context = point_context(model, column.t, column.x, column.p, column.controls(column.t),
                            column.k1)
    if not all_finite(column.k1):
        what = (f"{_origin_rhs(model)} returned {_kinds(column.k1)} in "
                f"{_bad_names(model, column.k1)} at this point of the trajectory, so no step "
                f"can leave it")
    else:
        what = (f"{_origin_rhs(model)} is finite on the trajectory but not next to it (at "
                f"the state moved by about 1e-8 along a sensitivity direction): the model is "
                f"not differentiable here, for example at the edge of its domain")
    fail(IntegrationStatus.NOT_FINITE, column.traj, column.t, context, what=what)


def stop_not_finite(column: FailedColumn, h: float, h_min: float):
    """Every step from the column's point, down to length h < h_min, had a
    stage that is not finite: stop, naming the first such stage."""
    model = column.model
    bad = column.first_bad_stage(h)
    if bad is not None:
        ti, xi, fi = bad
        if all_finite(fi):
            what = (f"the stages of every step from here overflow, down to a step of "
                    f"{h:.3g} < h_min = {h_min:.3g}: the solution grows without bound "
                    f"(a blow-up)")
        else:
            what = (f"{_origin_rhs(model)} returns {_kinds(fi)} in {_bad_names(model, fi)} "
                    f"within every step from here, down to a step of {h:.3g} < h_min = "
                    f"{h_min:.3g}; the first such value of the last step is shown")
        context = point_context(model, ti, xi, column.p, column.controls(ti), fi)
    else:
        if column.KD1 is not None:
            what = (f"{_origin_rhs(model)} is finite along the trajectory but not next to "
                    f"it (at states moved by about 1e-8 along a sensitivity direction) in "
                    f"every step from here, down to a step of {h:.3g} < h_min = {h_min:.3g}: "
                    f"the model is not differentiable here, for example at the edge of its "
                    f"domain")
        else:
            what = (f"the steps from here overflow, down to a step of {h:.3g} < h_min = "
                    f"{h_min:.3g}: the solution grows without bound (a blow-up)")
        context = point_context(model, column.t, column.x, column.p,
                                column.controls(column.t), column.k1)
    fail(IntegrationStatus.NOT_FINITE, column.traj, column.t, context, what=what)


# -- step-size collapse ----------------------------------------------------------------
class CollapseWatch:
    """Counts, per trajectory, the accepted steps in a row shorter than h_min:
    on every iteration once one is, else on every LOOK_EVERY-th."""

    LOOK_EVERY = 8

    def __init__(self, n_trajectories: int):
        self.count = np.zeros(n_trajectories, dtype=np.int64)
        self.counting = False

    def update(self, ws, step, rhs, iteration: int):
        """After the error control of ``step``: count; stop on a collapse."""
        if not self.counting and iteration % self.LOOK_EVERY:
            return
        short = step.length < ws.h_min
        if not (self.counting or np.logical_or.reduce(short)):
            return
        if step.rejected is not None:
            short &= step.accepted
            held = ~step.accepted
        else:
            held = None
        counts = np.where(short, self.count[ws.cols] + 1, 0)
        if held is not None:   # a rejected step neither counts nor resets
            counts = np.where(held, self.count[ws.cols], counts)
        self.count[ws.cols] = counts
        self.counting = bool(np.logical_or.reduce(counts > 0))
        over = counts >= COLLAPSE_STEPS
        if self.counting and over.any():
            k = int(np.flatnonzero(over)[0])
            model = rhs.model
            x = step.x[:, k]
            i = int(np.argmax(np.abs(x))) if x.size else 0
            largest = f"|{model.states[i]}| = {abs(float(x[i])):.3g}" if x.size else ""
            column = FailedColumn(rhs, ws, k)
            fail(IntegrationStatus.STEP_COLLAPSE, column.traj, column.t,
                 point_context(model, column.t, column.x, column.p, column.controls(column.t)),
                 h_min=float(ws.h_min[k]), fraction=COLLAPSE_FRACTION,
                 count=COLLAPSE_STEPS, largest=largest)


# -- stiffness ----------------------------------------------------------------------
class StiffnessProbe:
    """Stage 5 of a step: its state g5 and rhs value k5 (nx, n), set by the stepper."""

    g5 = None
    k5 = None


class StiffnessWatch:
    """The stiffness test of the module doc over a batch of N trajectories.

    Tests come in bursts: one every TEST_EVERY iterations, then one per
    iteration while a trajectory is under suspicion, at most MAX_BURST; a
    burst that confirms only trajectories whose rest fits in their limit, or
    that runs out, is followed by BACKOFF iterations without a test (so a
    mildly stiff problem, which is solved, pays for few tests)."""

    def __init__(self, n_trajectories: int, max_steps):
        self.stiff = np.zeros(n_trajectories, dtype=np.int64)
        self.calm = np.zeros(n_trajectories, dtype=np.int64)
        self.max_steps = max_steps          # (N,) limits
        self.burst = 0                      # tests in the current burst (0: none)
        self.next_test = TEST_EVERY         # the iteration of the next burst
        self.iteration = 0
        self.probe = StiffnessProbe()

    def probe_for(self, iteration: int):
        """The probe the stepper fills on this iteration, or None (no test)."""
        if self.burst or iteration >= self.next_test:
            self.iteration = iteration
            self.probe.g5 = self.probe.k5 = None
            return self.probe
        return None

    def test(self, ws, step, rhs):
        """After k1 at the step ends is known: update the counters of the
        accepted steps; stop a confirmed stiff trajectory whose rest does not
        fit in its limit."""
        probe = self.probe
        if probe.g5 is None:
            return
        df, dx = step.k1 - probe.k5, step.x - probe.g5
        probe.g5 = probe.k5 = None
        # (h rho)^2 > bound^2, without roots or divisions
        df2, dx2 = np.add.reduce(df * df, axis=0), np.add.reduce(dx * dx, axis=0)
        stiff = step.length * step.length * df2 > STIFF_BOUND ** 2 * dx2
        if step.rejected is not None:
            stiff &= step.accepted
            calm_step = step.accepted & ~stiff
        else:
            calm_step = ~stiff
        cols = ws.cols
        counts = np.where(stiff, self.stiff[cols] + 1, self.stiff[cols])
        calm = np.where(stiff, 0, np.where(calm_step, self.calm[cols] + 1, self.calm[cols]))
        counts = np.where(calm >= CALM, 0, counts)
        self.stiff[cols], self.calm[cols] = counts, calm
        confirmed = counts >= CONFIRM
        if confirmed.any():
            with np.errstate(all="ignore"):
                rho = np.sqrt(df2 / dx2)
            self._judge(ws, step, rhs, np.flatnonzero(confirmed), rho)
            self._end_burst(BACKOFF)       # affordable: solved, only slowly
        elif not counts.any():
            self._end_burst(TEST_EVERY)
        else:
            self.burst += 1
            if self.burst > MAX_BURST:
                self._end_burst(BACKOFF)

    def _end_burst(self, pause: int):
        self.stiff[:] = 0
        self.calm[:] = 0
        self.burst = 0
        self.next_test = self.iteration + pause

    def _judge(self, ws, step, rhs, idx, rho):
        """Stop the first of the confirmed columns ``idx`` whose rest does not
        fit in its limit; ``rho`` (n,) the estimates of |lambda|."""
        h = np.maximum(step.h[idx], np.finfo(float).tiny)
        needed = (ws.t1[idx] - step.t[idx]) / h
        limit = self.max_steps[ws.cols[idx]]
        over = ws.attempts[idx] + needed > limit
        if not over.any():
            return
        j = int(np.flatnonzero(over)[0])
        k = int(idx[j])
        length, rate = float(step.length[k]), float(rho[k])
        column = FailedColumn(rhs, ws, k)
        fail(IntegrationStatus.STIFF, column.traj, column.t,
             point_context(rhs.model, column.t, column.x, column.p, column.controls(column.t)),
             count=CONFIRM, h=length, h_lambda=length * rate, rate=rate,
             needed=float(needed[j]), max_steps=int(limit[j]))


class StiffnessSwitch:
    """The test of ``integrate(method="auto")`` (module doc): per
    trajectory, the tests in a row that ask for the other method, and when
    it may next turn implicit."""

    def __init__(self, n_trajectories: int, n_states: int):
        n = n_trajectories
        self.count = np.zeros(n, dtype=np.int64)
        self.blocked_until = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n, dtype=np.int64)
        # the same for candidates on a plateau (module doc): their own
        # count and hold-back, so that failed long trials in a transient do
        # not delay a trajectory that reaches the stability bound
        self.plateau_count = np.zeros(n, dtype=np.int64)
        self.plateau_blocked_until = np.zeros(n, dtype=np.int64)
        self.plateau_fails = np.zeros(n, dtype=np.int64)
        # h rho of RKF4(5)'s steps when the trajectory turned implicit (at
        # most the bound): what its implicit steps are measured against
        # (set by turned_implicit before any implicit step; read only then)
        self.entry = np.full(n, STIFF_BOUND)
        # tests of the current implicit phase with steps RKF4(5) could not take
        self.long_tests = np.zeros(n, dtype=np.int64)
        # the power iteration's vectors, unit length (no symmetry of the states favoured)
        v = 1.0 + np.arange(n_states) / max(n_states, 1)
        v /= np.sqrt(np.add.reduce(v * v)) if n_states else 1.0
        self.v = np.repeat(v[:, None], n_trajectories, axis=1)

    def power_step(self, rhs, cols, t, x, f, sign):
        """|J v| (n,) for the unit vectors v of the trajectories ``cols`` at
        (t, x), f = f(t, x), by one forward difference in one model call;
        J v / |J v| becomes their next v (one step of the power iteration
        towards the dominant eigenvalue).  NaN where it is not finite."""
        v = self.v[:, cols]
        delta = FD_STEP * (1.0 + np.sqrt(np.add.reduce(x * x, axis=0)))
        rhs.n_calls += 1
        moved = rhs.model.eval_rhs(t, x + delta * v, rhs.select(cols)[0], rhs.controls(t), sign)
        w = (moved - f) / delta
        size = np.sqrt(np.add.reduce(w * w, axis=0)) if w.shape[0] else np.zeros(w.shape[1])
        ok = np.isfinite(size) & (size > 0)
        self.v[:, cols[ok]] = w[:, ok] / size[ok]
        return np.where(np.isfinite(size), size, np.nan)

    @staticmethod
    def due(iteration: int) -> bool:
        return iteration % AUTO_TEST_EVERY == 0

    def update(self, cols, length, rate, tested, implicit, iteration,
               held=None) -> "SwitchDecisions":
        """Count the tests of the working-set columns ``tested`` (mask) with
        step lengths ``length``, spectral radii ``rate`` (n,) and the method
        mask ``implicit``: which columns are candidates for the implicit
        method, and which turn explicit again.  ``held`` (mask, None: all):
        the steps the error control holds, the only ones that count for a
        plateau."""
        ratio = length * rate
        entry = self.entry[cols]
        explicit = tested & ~implicit
        with np.errstate(invalid="ignore"):        # NaN rates ask for nothing
            back_wanted = tested & implicit & (ratio < SWITCH_BACK * entry)
            paid = tested & implicit & (ratio > AUTO_USEFUL * entry)
            at_bound = explicit & (ratio > AUTO_CANDIDATE * STIFF_BOUND)
            on_plateau = explicit & (ratio > AUTO_PLATEAU)
        if held is not None:
            on_plateau &= held
        self.long_tests[cols[paid]] += 1
        at_bound &= self.blocked_until[cols] <= iteration
        on_plateau &= (self.plateau_blocked_until[cols] <= iteration) \
            & (self.blocked_until[cols] <= iteration)
        confirmed = self._in_a_row(self.count, cols, tested, at_bound | back_wanted,
                                   np.where(implicit, AUTO_CONFIRM_BACK, AUTO_CONFIRM))
        plateau = self._in_a_row(self.plateau_count, cols, tested, on_plateau) & ~confirmed
        back = np.flatnonzero(confirmed & implicit)
        returning = cols[back]
        self.returns[returning[self.long_tests[returning] >= AUTO_USEFUL_TESTS]] = 0
        self.long_tests[returning] = 0
        self.hold_back(returning, iteration)
        up = np.flatnonzero((confirmed & ~implicit) | plateau)
        return SwitchDecisions(up, plateau[up], np.minimum(ratio[up], STIFF_BOUND), back)

    @staticmethod
    def _in_a_row(count, cols, tested, want, needed=AUTO_CONFIRM):
        """Count the tests in a row of the columns with ``want`` (a tested
        column without it starts over); True where ``needed`` (n,) or a
        scalar are reached (their count starts over)."""
        counts = np.where(want, count[cols] + 1, np.where(tested, 0, count[cols]))
        confirmed = counts >= needed
        counts[confirmed] = 0
        count[cols] = counts
        return confirmed

    def turned_implicit(self, traj, ratio):
        """The trajectories ``traj`` passed their trial; ``ratio``: their
        last explicit h rho (at most the bound)."""
        self.entry[traj] = ratio
        self.plateau_fails[traj] = 0

    def trial_failed(self, traj, plateau, iteration):
        """Trials of ``traj`` that failed: a candidate at the bound is held
        back as after a return, one on a plateau (mask ``plateau``) by its
        own hold-back, twice as long each time."""
        self.hold_back(traj[~plateau], iteration)
        flat = traj[plateau]
        self.plateau_blocked_until[flat] = iteration + AUTO_BACKOFF * 2 ** self.plateau_fails[flat]
        self.plateau_fails[flat] += 1

    def hold_back(self, traj, iteration):
        """No test for turning implicit of the trajectories ``traj`` for
        AUTO_BACKOFF iterations, twice as long each time."""
        self.blocked_until[traj] = iteration + AUTO_BACKOFF * 2 ** self.returns[traj]
        self.returns[traj] += 1
