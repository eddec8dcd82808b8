"""Outcomes of an integration; each value is the user message template.

Every failure is a :class:`TrajectoryError`: the trajectory, the time and
a reason that says what the user can do (the integrator's own limits, such
as ``max_steps``, are not options a user of the command line can change).
"""

from __future__ import annotations

import enum

from qfit.errors import EXIT_BAD_INPUT, IntegrationError

#: what qfit can offer where an explicit Runge-Kutta method is the wrong tool
NO_STIFF_SOLVER = "qfit has no stiff integrator yet"


class IntegrationStatus(enum.Enum):
    SUCCESS = "integration finished"
    STEP_UNDERFLOW = ("local error exceeds the tolerance with step size {h:.3g} < "
                      "h_min = {h_min:.3g}: the step size collapsed, so the solution is "
                      "near a singularity (it may blow up here) or the model is extremely "
                      f"stiff ({NO_STIFF_SOLVER}); check the model near this time, or "
                      "loosen the tolerance (-t)")
    STEP_COLLAPSE = ("the step size has stayed below h_min = {h_min:.3g} ({fraction:g} of the "
                     "interval) for {count} steps: the solution is near a singularity (it may "
                     "blow up here, {largest}) or the model is extremely stiff "
                     f"({NO_STIFF_SOLVER}); check the model near this time")
    MAX_STEPS = ("more than max_steps = {max_steps} steps (the limit for this interval at "
                 "this tolerance); loosen the tolerance (-t), check the model for stiffness "
                 "or a blow-up, or use shorter shooting intervals (more nodes in the timing "
                 "block)")
    STIFF = ("the model looks stiff here: for {count} steps the step size {h:.3g} has been "
             "held at the stability bound of the explicit RKF4(5) method (|h lambda| ~ "
             "{h_lambda:.2g}, a rate |lambda| ~ {rate:.3g} per time unit), not by the "
             "tolerance; at this step size the interval would need about {needed:.3g} more "
             "steps, more than max_steps = {max_steps} steps allow. "
             f"{NO_STIFF_SOLVER}: a mode this fast can often be replaced by its quasi-steady "
             "state in the model, or check the parameter values")
    SINGULAR_MATRIX = ("the iteration matrix M/(h gamma) - J of the implicit method is "
                       "singular at step size {h:.3g}: {why}")
    BAD_JACOBIAN = "{what}"
    NOT_FINITE = "{what}; check the model and the parameter values there"
    ALGEBRAIC_START = ("the algebraic states {names} of model {model} cannot be made consistent "
                       "with the states: Newton's method on constraint() {why}; at the start of "
                       "a trajectory they must solve g(t, x, z, p, u) = 0: check constraint() "
                       "and the values below, or start Newton nearer the root in the model's "
                       "algebraic_guess()")
    VANISHING_DERIVATIVE = ("switch '{switch}' is touched tangentially (its time "
                            "derivative vanishes, seed eq. 4.33); cannot decide the crossing")
    BIFURCATION = ("switch '{switch}' is a bifurcation (both modes leave the switching "
                   "manifold, seed eq. 4.34)")
    INCONSISTENT = ("switch '{switch}' is inconsistent (both modes push the state "
                    "back onto the switching manifold, seed eq. 4.35; a sliding mode "
                    "is not supported)")
    CHATTERING = ("switch '{switch}' chatters: {count} switches within {window:.3g} time "
                  "units; the model switches without bound")

    def message(self, **fields) -> str:
        return self.value.format(**fields)


class TrajectoryError(IntegrationError):
    """The integration of one trajectory failed.  Its message is
    ``WHERE at t = TIME: REASON``; WHERE is ``trajectory K`` unless a caller
    that knows more names it (:meth:`named`: a shooting interval).  The cause
    lies in the model, its parameter values or the options, so the exit
    status is that of bad input."""

    exit_status = EXIT_BAD_INPUT

    def __init__(self, status: IntegrationStatus, trajectory: int, time: float, reason: str,
                 where: str | None = None):
        self.reason = reason
        where = f"trajectory {trajectory}" if where is None else where
        super().__init__(f"{where} at t = {time:.17g}: {reason}", trajectory=int(trajectory),
                         time=float(time), status=status)

    def named(self, where: str) -> "TrajectoryError":
        """The same failure, its trajectory called ``where``."""
        return TrajectoryError(self.status, self.trajectory, self.time, self.reason, where)


def fail(status: IntegrationStatus, trajectory: int, time: float, context: str = "",
         **fields):
    """Raise the TrajectoryError of ``status`` naming trajectory and time;
    ``context`` (lines of model, state and parameter values) follows the
    status message."""
    raise TrajectoryError(status, trajectory, time, status.message(**fields) + context)
