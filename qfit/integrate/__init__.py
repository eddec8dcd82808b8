"""Batched integration with implicit switches and sensitivities: RKF4(5)
and the linearly implicit RODAS5P for stiff models and index-1 DAEs.

Re-creates RKFSWT (seed chapter 4).  Public API::

    from qfit.integrate import integrate, SampledControl
    sol = integrate(model, t0, t1, x0, p, control=None, sign0=None,
                    rtol=1e-8, atol=1e-8, sensitivities=False,
                    sens_params=None, max_steps=None, h_min=None,
                    method="rkf45")            # or "rodas", "auto"
    sol.x_end, sol.sign_end, sol.Gx_end, sol.Gp_end, sol.events
    sol.steps_by_method, sol.method_per_trajectory
    sol.states(t, traj), sol.outputs(t, traj, sensitivities, time_derivative)

A model with algebraic states (``Model.algebraic``) is integrated by
:mod:`qfit.integrate.dae`: x0 holds its states (optionally followed by
starts for z), the start is made consistent, and the solution
(:class:`~qfit.integrate.dae.AlgebraicSolution`) adds ``sol.z_end`` and
``sol.algebraic(t, traj)``, with Gx_end, Gp_end and the output sensitivities
total derivatives through z.

A failure raises :class:`TrajectoryError` (an IntegrationError, exit status
2) whose message names the trajectory, the time, the reason and the model's
values there (:mod:`qfit.integrate.failure`); ``max_steps`` defaults to
:func:`qfit.integrate.control.step_limit` of the tolerances.
"""

from qfit.integrate.control import StepSizeController
from qfit.integrate.controls import SampledControl
from qfit.integrate.dense import Solution
from qfit.integrate.solve import METHODS, integrate
from qfit.integrate.status import IntegrationStatus, TrajectoryError
from qfit.integrate.tableau import RKF45, RODAS5P, ROS34PW2, ButcherTableau, RosenbrockTableau

__all__ = ["integrate", "METHODS", "Solution", "SampledControl", "IntegrationStatus",
           "TrajectoryError", "StepSizeController", "RKF45", "ButcherTableau", "RODAS5P",
           "ROS34PW2",
           "RosenbrockTableau"]
