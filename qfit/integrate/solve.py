"""The integration loop (seed Algorithm 4.2, RKFSWT) for a batch.

``integrate`` advances N independent trajectories together: each has its own
t0, t1 and step size; every loop iteration attempts one step for all
trajectories still running (masked accept/reject, no Python loop over
trajectories; the working set, :mod:`qfit.integrate.working`).

``method`` chooses the stepper: ``rkf45`` (explicit RKF4(5), seed ch. 4),
``rodas`` (the linearly implicit Rosenbrock method RODAS5P of order 5 for stiff
models and for models with algebraic states, :mod:`qfit.integrate.rodas`)
or ``auto``: every trajectory starts with RKF4(5) and continues with
RODAS5P once a stiffness test confirms that its steps are held at RKF4(5)'s
stability bound, or by the error of its stiff components below it, and a
trial step says that RODAS5P's are longer
(:class:`qfit.integrate.failure.StiffnessSwitch`).  A
per-column flag says which stepper a column takes; an iteration runs each
stepper once on its columns.  Both steppers make pieces of the same form,
so the rest of the loop does not depend on the method.  Per iteration:

 1. step: a step of the running trajectories (RKF4(5): 5 rhs calls, stages
    2..6; RODAS5P: J, one batched inverse of W, 7 rhs calls), ending at
    the next kink of the controls or at t1 if it is near.
 2. control: error norm on the nominal solutions, accept/reject, next step
    sizes (:mod:`qfit.integrate.control`, the exponent of each column's
    method); then k1 at the new points (1 rhs call; needed by the next step
    and by the interpolant, eq. 4.57; a RODAS5P piece has its own slopes and
    eta_3/5 from its continuous extension, :class:`qfit.integrate.rodas.RosenbrockStep`).
 3. detect switches: the sign of every sigma_j at the step end and at
    tau = 3/5, where the dense output equals eta_3/5 exactly (which catches
    many double crossings), against its side (seed 4.3.3).
 4. locate and fire: crossings are located by Brent on the dense output, the
    steps recomputed with the shortened length, then the switches fire:
    jump, mode flip, sensitivity update (:mod:`qfit.integrate.crossing`).
    Steps with a crossing are parked and handled in batches (park-and-batch,
    :mod:`qfit.integrate.working`).
 5. The accepted pieces are stored for dense output (:mod:`qfit.integrate.dense`).

Sensitivities (``sensitivities=True``) follow the nominal steps as
directional variational equations (see :mod:`qfit.integrate.rkf45`).

Failures (:mod:`qfit.integrate.failure`): a step with a stage that is not
finite is rejected, and the trajectory stops where the rhs is not finite at
its own point or no shorter step helps; the step size may not collapse below
h_min, a stiff trajectory stops when the rest of its interval would exceed
its step limit (:func:`qfit.integrate.control.step_limit`), and so does any
trajectory that takes more steps than its limit.  numpy's floating-point
warnings from the model's code become one warning line per source line
(:mod:`qfit.integrate.model_warnings`); those of the integrator's own
arithmetic on such values are silent, the checks above report them.

Conventions: a switch found within a tolerance of t1 fires at t1: x_end and
sign_end are post-switch, while dense output at t1 gives the pre-switch
(left) limit.  At an interior switch time dense output gives the post-switch
(right) piece.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import ModelError
from qfit.integrate import rodas
from qfit.integrate.control import (KINK_STEPS, StepSizeController, initial_step,
                                    scaled_error_norm, step_limit)
from qfit.integrate.crossing import Events, locate_and_fire
from qfit.integrate.dense import Solution, Store
from qfit.integrate.failure import (AUTO_HELD, CollapseWatch, FailedColumn, StiffnessSwitch,
                                    StiffnessWatch, default_h_min, point_context,
                                    stop_at_point, stop_not_finite)
from qfit.integrate.model_warnings import watch_model_warnings
from qfit.integrate.rkf45 import BatchRHS, rk_step
from qfit.integrate.status import IntegrationStatus, fail
from qfit.integrate.switches import SwitchContext
from qfit.integrate.working import Batch, EndValues, Step, WorkingSet

#: the steppers integrate() takes: explicit RKF4(5), the linearly implicit
#: method, or a per-trajectory choice between them by a stiffness test
METHODS = ("rkf45", "rodas", "auto")

#: roots closer than this (times max(1, |t|, span)) are simultaneous switches
SIMULTANEOUS = 1e-11


def integrate(model, t0, t1, x0, p, control=None, sign0=None, rtol=1e-8, atol=1e-8,
              sensitivities=False, sens_params=None, max_steps=None, h_min=None,
              dense=True, controller=StepSizeController(), method="rkf45"):
    """Integrate N trajectories of ``model`` from t0 to t1 (see module doc).

    t0, t1: (N,); x0: (n_states, N); p: (n_params, N); control: callable
    t (N,) -> (n_controls, N) or None; sign0: (n_switches, N) initial modes or
    None (sign of sigma at t0, zero -> +1); sens_params: indices of parameter
    columns for G_p (None = all).  ``dense=False`` skips storing dense output.
    ``max_steps``: steps per trajectory (None: :func:`step_limit` at rtol,
    atol), plus KINK_STEPS per kink of the controls in its interval;
    ``h_min``: the collapse floor (None: :func:`default_h_min`).
    ``method``: one of :data:`METHODS`, the stepper (module doc).
    Returns a :class:`Solution`; raises TrajectoryError (an IntegrationError)
    on failure.
    """
    method = _checked_method(model, method)
    if getattr(model, "n_algebraic", 0):
        from qfit.integrate.dae import integrate_algebraic

        return integrate_algebraic(integrate, model, t0, t1, x0, p, method=method,
                                   control=control, sign0=sign0, rtol=rtol, atol=atol,
                                   sensitivities=sensitivities, sens_params=sens_params,
                                   max_steps=max_steps, h_min=h_min, dense=dense,
                                   controller=controller)
    batch = _batch(model, t0, t1, x0, p, control, sensitivities, sens_params)
    batch.rhs.state_floor = state_floor(model.n_states, rtol, atol)
    limits = _step_limits(batch, control, rtol, atol, max_steps)
    # overflow and NaN in a trial step are the error control's business (the step
    # is rejected, or the trajectory fails as NOT_FINITE)
    with watch_model_warnings():
        ws, end = _start(batch, sign0, rtol, atol, h_min, method)
        store = None
        if dense:
            unit = bool(np.all(np.abs(end.sign) == 1.0))  # modes stay +-1 (they only flip)
            store = Store(model.n_states, model.n_switches, batch.nd, batch.t0.shape[0],
                          np.int8 if unit else float)
        loop = _Loop(batch, ws, end, store, rtol, atol, controller, limits, method)
        loop.run()
    return Solution(batch, end, loop.events.sorted(), store)


def _checked_method(model, method) -> str:
    """``method``, or ``rodas`` for ``auto`` with algebraic states (an
    explicit step cannot solve them); ModelError for ``rkf45`` with them."""
    if method not in METHODS:
        raise ValueError(f"integrate: method must be one of {', '.join(METHODS)}, "
                         f"got {method!r}")
    mass = rodas.mass_of(model)
    if mass is None:
        return method
    if method == "rkf45":
        names = ", ".join(name for name, m in zip(model.states, mass) if m == 0.0)
        raise ModelError(f"model {model.name} has algebraic states ({names}, mass_diagonal "
                         f"0.0): integrate it with the implicit method ('rodas' or 'auto')")
    return "rodas"


def state_floor(nx, rtol, atol) -> np.ndarray:
    """(nx, 1): atol / rtol, within [1e-10, 1]: where the error control
    stops caring about a state's relative size, so its Jacobian column's
    difference step is FD_STEP (|x| + floor); the state's own size sets it
    above (a state of size 1e-5 perturbed by 1.5e-8 would be a 0.1 %
    change: a Rosenbrock method needs J much closer than that)."""
    floor = np.asarray(atol, dtype=float) / max(float(rtol), 1e-300)
    if floor.ndim == 1 and floor.size == nx:
        floor = floor[:, None]          # one atol per state
    elif floor.ndim != 2 or floor.shape[0] != nx:
        floor = np.full((nx, 1), floor.min() if floor.size else 1.0)
    # per state, the smallest over the trajectories (an atol of shape (nx, N))
    return np.clip(floor.min(axis=1), 1e-10, 1.0).reshape(nx, 1)


def _step_limits(batch, control, rtol, atol, max_steps) -> np.ndarray:
    """The step limit of each trajectory (N,): ``max_steps`` or step_limit,
    plus KINK_STEPS per kink of the controls inside (t0, t1)."""
    base = step_limit(rtol, atol) if max_steps is None else int(max_steps)
    limits = np.full(batch.t0.shape[0], base, dtype=np.int64)
    kinks = np.asarray(getattr(control, "breakpoints", np.zeros(0)), dtype=float).reshape(-1)
    if kinks.size:
        inside = (np.searchsorted(kinks, batch.t1, side="left")
                  - np.searchsorted(kinks, batch.t0, side="right"))
        limits += KINK_STEPS * np.maximum(inside, 0)
    return limits


def _as_batch(name, value, rows, n):
    a = np.asarray(value, dtype=float)
    if a.ndim == 1 and rows == 0 and a.size == 0:
        a = np.zeros((0, n))
    if a.shape != (rows, n):
        raise ValueError(f"{name} must have shape ({rows}, {n}), got {a.shape}")
    return a


def _batch(model, t0, t1, x0, p, control, sensitivities, sens_params) -> Batch:
    """The inputs checked and in batch layout, with the batch rhs."""
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    t1 = np.atleast_1d(np.asarray(t1, dtype=float))
    N = t0.shape[0]
    if t1.shape != (N,):
        raise ValueError(f"t0 and t1 must have the same shape (N,), got {t0.shape} and {t1.shape}")
    if np.any(t1 < t0):
        raise ValueError("integrate needs t1 >= t0 for every trajectory")
    nx, npar = model.n_states, model.n_params
    x0 = _as_batch("x0", x0, nx, N)
    p = _as_batch("p", p, npar, N)
    if control is None and model.n_controls:
        raise ModelError(f"model {model.name} has controls {', '.join(model.controls)} "
                         f"but no control input was given")
    if sensitivities:
        sens_params = np.arange(npar) if sens_params is None else np.asarray(sens_params, int).reshape(-1)
        nd = nx + sens_params.size
        # directions: the columns of G_x (parameter part 0), then of G_p
        E = np.zeros((npar, nd))
        E[sens_params, nx + np.arange(sens_params.size)] = 1.0
    else:
        sens_params = np.zeros(0, int)
        nd, E = 0, None
    return Batch(model=model, t0=t0, t1=t1, scale=np.maximum(t1 - t0, 1e-300), x0=x0, p=p,
                 control=control, rhs=BatchRHS(model, control, p, E),
                 sens_params=sens_params, nd=nd)


def _start(batch, sign0, rtol, atol, h_min, method):
    """(working set of the trajectories with t1 > t0, end values of all):
    modes and sides at t0, k1 there, the initial step sizes and the stepper
    of each column (implicit from the start with ``rodas``)."""
    model, rhs, t0, t1, x0 = batch.model, batch.rhs, batch.t0, batch.t1, batch.x0
    N, nx, nsw, nd = t0.shape[0], model.n_states, model.n_switches, batch.nd
    D = None
    if nd:
        D = np.zeros((nx, nd, N))
        D[np.arange(nx), np.arange(nx), :] = 1.0
    span = t1 - t0
    if h_min is None:
        h_min_arr = default_h_min(t0, t1, span)
    else:
        h_min_arr = np.full(N, float(h_min))
    if nsw:
        sigma0 = model.eval_switch(t0, x0, batch.p, rhs.controls(t0))
        side = np.where(sigma0 >= 0, 1.0, -1.0)
        sign = side.copy() if sign0 is None else _as_batch("sign0", sign0, nsw, N).copy()
    else:
        side = np.zeros((0, N))
        sign = np.zeros((0, N))
    X = x0.copy()
    all_cols = np.arange(N)
    K1, KD1 = rhs(all_cols, t0, X, D, sign)
    implicit = method == "rodas"
    h = initial_step(K1, X, lambda hh: rhs(all_cols, t0 + hh, X + hh * K1, None, sign)[0],
                     span, rtol, atol, order=rodas.ORDER if implicit else 5)
    implicit_columns = _implicit_columns(N, nx, method)
    columns = dict(t=t0, h=h, x=X, k1=K1, D=D, KD1=KD1, sign=sign, side=side,
                   last_switch=np.full(N, -np.inf), burst=np.zeros(N, dtype=np.int64),
                   t1=t1, h_min=h_min_arr, scale=batch.scale,
                   sim_tol=SIMULTANEOUS * np.maximum(1.0, np.maximum(np.abs(t1), span)),
                   attempts=np.zeros(N, dtype=np.int64), accepted=np.zeros(N, dtype=np.int64),
                   parked=np.zeros(N, dtype=np.int64), **implicit_columns)
    return WorkingSet(np.flatnonzero(span > 0), columns, rhs), EndValues(X, sign, D)


def _implicit_columns(N, nx, method):
    """The working-set columns of the implicit stepper: which columns it
    steps, the accepted-step count at which they turned implicit and the
    implicit steps of their earlier implicit spells, J and f_t
    and whether J is at the current point (absent for ``rkf45``)."""
    implicit = method == "rodas"
    none = method == "rkf45"
    return dict(implicit=np.full(N, implicit), implicit_from=np.zeros(N, dtype=np.int64),
                rodas_done=np.zeros(N, dtype=np.int64),
                jac=None if none else np.zeros((nx, nx, N)),
                ft=None if none else np.zeros((nx, N)),
                jac_fresh=np.zeros(N, dtype=bool), jac_age=np.zeros(N, dtype=np.int64))


class _Loop:
    """Algorithm 4.2 over a working set: step -> control -> detect switches
    -> locate and fire (module doc).  Trajectories that reach t1 leave the
    working set for the end values."""

    def __init__(self, batch, ws, end, store, rtol, atol, controller, limits, method):
        self.model, self.rhs = batch.model, batch.rhs
        self.nsw = batch.model.n_switches
        self.ws, self.end, self.store = ws, end, store
        self.rtol, self.atol = rtol, atol
        self.controller, self.limits = controller, limits
        # no column has more attempts than iterations: below this, none is over
        self.fewest_limit = int(limits.min()) if limits.size else 0
        self.collapse = CollapseWatch(limits.size)
        self.method = method
        self.mass = rodas.mass_of(batch.model) if method != "rkf45" else None
        self.implicit_controller = controller.for_order(rodas.ORDER_LOW)
        self.stiffness = StiffnessWatch(limits.size, limits)
        self.switch = StiffnessSwitch(limits.size, batch.model.n_states) \
            if method == "auto" else None
        control = batch.control
        self.breakpoints = np.asarray(getattr(control, "breakpoints", np.zeros(0)),
                                      dtype=float).reshape(-1)
        # the kink after each breakpoint's position, +inf past the last one
        self._next_kink = np.append(self.breakpoints, np.inf)
        self.ctx = SwitchContext(batch.model, batch.rhs, batch.p, batch.rhs.E, batch.scale)
        self.events = Events()
        self.iteration = 0

    def run(self):
        ws = self.ws
        while ws.cols.size:
            self.iteration += 1
            step = self.step()
            if not self.control(step):
                if self.method != "rkf45":
                    ws.jac_fresh &= ws.jac_age == 0    # a lagged J is renewed
                continue
            self.complete(step)
            if self.switch is None:
                self.stiffness.test(ws, step, self.rhs)
            crossing = self.detect(step)
            if self.method != "rkf45":
                rodas.age_jacobians(ws, step, crossing)
            if crossing is None:
                leave = self.advance(step)
            else:
                leave = self.locate_and_fire(step, crossing)
            # after the crossings: a crossing step is redone by the method
            # that made it (ws.implicit), and only then may a column change
            if self.switch is not None and self.switch.due(self.iteration):
                self.test_stiffness(step, crossing)
            ws.adopt(step)
            if leave.any():
                ws.retire(leave, self.end)

    def step(self) -> Step:
        """A step of every column towards t1 (RKF4(5) or RODAS5P, as the
        column's method); steps end at kinks of the controls (sample times)
        and land on the target if it is near."""
        ws, bp = self.ws, self.breakpoints
        ta = ws.t
        target = np.minimum(self.next_kink(ta), ws.t1) if bp.size else ws.t1
        remaining = target - ta
        land = ws.h * (1.0 + 1e-6) >= remaining
        ha = np.where(land, remaining, ws.h)
        finish = (land & (target == ws.t1)) if bp.size else land
        step = Step(ta, ha, target, land, finish)
        probe = self.stiffness.probe_for(self.iteration) if self.switch is None else None
        if self.method == "rkf45":
            step.x, step.D, step.est, step.x35, step.D35 = rk_step(
                self.rhs, ws.cols, ta, ha, ws.x, ws.k1, ws.D, ws.KD1, ws.sign, ws.perturbation,
                probe)
        elif ws.implicit.all():
            step.take_implicit(rodas.step_columns(self.rhs, ws, None, ha, self.mass,
                                                  ws.perturbation))
        elif not ws.implicit.any():
            step.x, step.D, step.est, step.x35, step.D35 = rk_step(
                self.rhs, ws.cols, ta, ha, ws.x, ws.k1, ws.D, ws.KD1, ws.sign, ws.perturbation,
                probe)
        else:
            self.mixed_step(step, probe)
        return step

    def next_kink(self, t):
        """The first kink of the controls after each time t (n,); +inf
        past the last."""
        return self._next_kink[np.searchsorted(self.breakpoints, t, side="right")]

    def mixed_step(self, step, probe):
        """RKF4(5) on the explicit columns, RODAS5P on the implicit ones."""
        ws, rhs = self.ws, self.rhs
        imp = np.flatnonzero(ws.implicit)
        exp = np.flatnonzero(~ws.implicit)
        ta, ha = step.t_start, step.length
        pert = ws.perturbation
        nx, n, nd = ws.x.shape[0], ws.n, ws.nd
        step.x, step.est, step.x35 = np.empty((nx, n)), np.empty((nx, n)), np.empty((nx, n))
        step.D = step.D35 = None
        if nd:
            step.D, step.D35 = np.empty((nx, nd, n)), np.empty((nx, nd, n))
        sub = ws.take(exp)
        xe, De, ee, x35e, D35e = rk_step(rhs, sub.cols, ta[exp], ha[exp], sub.x, sub.k1, sub.D,
                                         sub.KD1, sub.sign,
                                         None if pert is None else rhs.keep_columns(pert, exp),
                                         probe)
        for name, e in (("x", xe), ("est", ee), ("x35", x35e), ("D", De), ("D35", D35e)):
            a = getattr(step, name)
            if a is not None:
                a[..., exp] = e
        step.take_implicit(rodas.step_columns(rhs, ws, imp, ha[imp], self.mass, pert), imp, ws)

    def test_stiffness(self, step, crossing):
        """The test of ``auto`` (failure.StiffnessSwitch) on the accepted
        steps: rho(J) of a difference J at the ends of the explicit ones,
        of their own J for the implicit ones; columns change their method.
        Only steps the error control holds (not cut short at a kink, a
        switch or t1, not growing after a restart) can show a plateau
        (``crossing``: the mask of the steps with a switch, or None)."""
        ws = self.ws
        held = ~step.land & (step.h <= AUTO_HELD * step.length)
        if crossing is not None:
            held &= ~crossing
        tested = step.accepted.copy() if step.rejected is not None else np.ones(ws.n, bool)
        rate = np.full(ws.n, np.nan)
        exp = np.flatnonzero(tested & ~ws.implicit)
        if exp.size:
            rate[exp] = self.switch.power_step(self.rhs, ws.cols[exp], step.t[exp],
                                               step.x[:, exp], step.k1[:, exp], ws.sign[:, exp])
        imp = np.flatnonzero(tested & ws.implicit)
        if imp.size:
            rate[imp] = rodas.radii_of(ws.jac[:, :, imp])
        decisions = self.switch.update(ws.cols, step.length, rate, tested, ws.implicit,
                                       self.iteration, held)
        if decisions.to_implicit.size:
            self.trial_steps(step, decisions)
        to_explicit = decisions.to_explicit
        if to_explicit.size:
            ws.rodas_done[to_explicit] += ws.accepted[to_explicit] - ws.implicit_from[to_explicit]
            ws.implicit[to_explicit] = False

    def trial_steps(self, step, decisions):
        """The candidates turn implicit if a RODAS5P step of SWITCH_BACK (at
        the bound) or AUTO_PLATEAU_TRIAL (on a plateau) times their last
        step passes the error control from their new point (failure module
        doc).  A plateau trial that would pass a kink of the controls or t1
        is not made: steps that end there cannot be that long."""
        ws = self.ws
        idx = decisions.to_implicit
        length = decisions.trial_factor * step.length[idx]
        reach = step.t[idx] + length
        room = reach <= ws.t1[idx]
        if self.breakpoints.size:
            room &= reach <= self.next_kink(step.t[idx])
        tried = np.flatnonzero(room | ~decisions.plateau)
        passed = np.zeros(idx.size, dtype=bool)
        if tried.size:
            cols = idx[tried]
            start = rodas.StepStart(ws.cols[cols], step.t[cols], step.x[:, cols],
                                    step.k1[:, cols], None, None, ws.sign[:, cols], None, None)
            jac, ft = rodas.jacobian_and_time_derivative(
                self.rhs, start.cols, start.t, start.x, start.k1, start.sign, ws.scale[cols])
            trial = rodas.rodas_step(self.rhs, start._replace(jac=jac, ft=ft), length[tried],
                                     self.mass)
            passed[tried] = scaled_error_norm(trial.est, start.x, trial.x, self.rtol,
                                              self.atol) <= 1.0
        traj = ws.cols[idx]
        self.switch.trial_failed(traj[~passed], decisions.plateau[~passed], self.iteration)
        self.switch.turned_implicit(traj[passed], decisions.ratio[passed])
        self.turn_implicit(idx[passed])

    def turn_implicit(self, idx):
        """The columns ``idx`` continue with the implicit method."""
        ws = self.ws
        ws.implicit[idx] = True
        ws.implicit_from[idx] = ws.accepted[idx]
        ws.jac_fresh[idx] = False

    def control(self, step) -> bool:
        """Accept or reject, next step sizes; False if every step was
        rejected."""
        ws = self.ws
        err = scaled_error_norm(step.est, ws.x, step.x, self.rtol, self.atol)
        acc = err <= 1.0              # False for NaN too
        all_accepted = bool(acc.all())
        if not all_accepted:
            finite = np.isfinite(err)
            if not np.logical_and.reduce(finite):
                self.stop_where_no_step_leaves(np.flatnonzero(~finite))
            err = np.where(finite, err, np.inf)
        fac = self.step_factor(err, acc, all_accepted)
        ws.count_attempts()
        if self.iteration > self.fewest_limit:
            self.stop_over_limit()
        step.h = step.length * fac
        step.accepted, step.rejected = acc, None
        if not all_accepted:
            small = ~acc & ~(step.h >= ws.h_min)   # a NaN step size is too small too
            if small.any():
                k = int(np.flatnonzero(small)[0])
                column = FailedColumn(self.rhs, ws, k)
                if not np.isfinite(ws.x[:, k]).all() or not finite[k]:
                    stop_not_finite(column, float(step.length[k]), float(ws.h_min[k]))
                fail(IntegrationStatus.STEP_UNDERFLOW, column.traj, column.t,
                     point_context(self.model, column.t, column.x, column.p,
                                   column.controls(column.t)),
                     h=step.h[k], h_min=ws.h_min[k])
            if not acc.any():
                ws.h = step.h
                return False
            step.rejected = np.flatnonzero(~acc)
        self.collapse.update(ws, step, self.rhs, self.iteration)
        return True

    def step_factor(self, err, acc, all_accepted):
        """The controller's factors, with the exponent of each column's method."""
        if self.method == "rkf45":
            return self.controller.factor(err, acc, all_accepted)
        imp = self.ws.implicit
        if imp.all():
            return self.implicit_controller.factor(err, acc, all_accepted)
        fac = self.controller.factor(err, acc, all_accepted)
        if imp.any():
            fac = np.where(imp, self.implicit_controller.factor(err, acc, all_accepted), fac)
        return fac

    def stop_where_no_step_leaves(self, idx):
        """Stop a column among ``idx`` (steps that were not finite) whose
        rhs is not finite at its own point (k1, or its directions KD1)."""
        ws = self.ws
        bad = ~np.isfinite(ws.k1[:, idx]).all(axis=0)
        if ws.nd:
            bad |= ~np.isfinite(ws.KD1[:, :, idx]).all(axis=(0, 1))
        if bad.any():
            stop_at_point(FailedColumn(self.rhs, ws, int(idx[np.flatnonzero(bad)[0]])))

    def stop_over_limit(self):
        """MAX_STEPS for the first column with more attempts than its limit."""
        ws = self.ws
        limit = self.limits[ws.cols]
        over = ws.attempts > limit
        if over.any():
            k = int(np.flatnonzero(over)[0])
            column = FailedColumn(self.rhs, ws, k)
            fail(IntegrationStatus.MAX_STEPS, column.traj, column.t,
                 point_context(self.model, column.t, column.x, column.p,
                               column.controls(column.t)),
                 max_steps=int(limit[k]))

    def complete(self, step):
        """End time, controls, perturbation and k1 at the end of the steps;
        a rejected column keeps its start (and its k1)."""
        ws, rhs, rej = self.ws, self.rhs, step.rejected
        step.t = np.where(step.land, step.target, step.t_start + step.length)
        if rej is not None:
            step.hold(ws, rej)
            step.x35[:, rej] = ws.x[:, rej]   # detect evaluates sigma there on every column
        step.u = rhs.controls(step.t)
        # the perturbation at the new point serves k1 there and the next
        # step's stages (dropped where a switch changes columns in place)
        step.perturbation = rhs.perturbation(ws.cols, step.x, step.D) if ws.nd else None
        k1, step.KD1 = rhs(ws.cols, step.t, step.x, step.D, ws.sign, u=step.u,
                           perturbation=step.perturbation)
        if np.may_share_memory(k1, step.x):
            k1 = k1.copy()  # written to below (a model may return its input)
        step.k1 = k1
        if rej is not None:
            step.hold_slopes(ws, rej)
        if step.k_end is not None and not ws.implicit.all():
            step.explicit_end_slopes(ws.implicit)

    def detect(self, step):
        """Mask of the accepted steps in which a switch crossed (None: no
        crossing); sets the step's sigma, sigma_mid, off_mid and cross."""
        if not self.nsw:
            return None
        ws, model, rhs = self.ws, self.model, self.rhs
        step.t_mid = step.t_start + 0.6 * step.length
        pw = rhs.select(ws.cols)[0]
        step.sigma = model.eval_switch(step.t, step.x, pw, step.u)
        step.sigma_mid = model.eval_switch(step.t_mid, step.x35, pw, rhs.controls(step.t_mid))
        step.off_mid = step.sigma_mid * ws.side < 0
        step.cross = (step.sigma * ws.side < 0) | step.off_mid
        crossing = step.cross.any(axis=0)
        if step.rejected is not None:
            crossing[step.rejected] = False
        return crossing if crossing.any() else None

    def advance(self, step):
        """No crossing: store the accepted steps; returns the mask of the
        columns that reached t1."""
        ws, rej = self.ws, step.rejected
        if self.store is not None:
            self.store.add(ws, step, None if rej is None else np.flatnonzero(step.accepted))
        if rej is None:
            ws.accepted += 1
            return step.finish
        ws.accepted += step.accepted
        return step.finish & step.accepted

    def locate_and_fire(self, step, crossing):
        """Store the plain accepted steps; park the crossing ones, or locate
        and fire all parked crossings when due.  Returns the mask of the
        columns that reached t1."""
        ws = self.ws
        step.perturbation = None
        ic = np.flatnonzero(crossing)
        plain = step.accepted & ~crossing
        if self.store is not None:
            self.store.add(ws, step, np.flatnonzero(plain))
        ws.accepted += plain
        leave = step.finish & plain
        if ws.park(ic):
            step.repeat(ws, ic)   # the old state stays: the step is recomputed as is
        else:
            leave[ic] = locate_and_fire(self.ctx, self.store, self.events, ws, step, ic)
        return leave
