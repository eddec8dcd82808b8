"""Batched RKF4(5) integration with implicit switches and sensitivities.

Re-creates RKFSWT (seed chapter 4).  Public API::

    from qfit.integrate import integrate, SampledControl
    sol = integrate(model, t0, t1, x0, p, control=None, sign0=None,
                    rtol=1e-8, atol=1e-8, sensitivities=False,
                    sens_params=None, max_steps=100_000, h_min=None)
    sol.x_end, sol.sign_end, sol.Gx_end, sol.Gp_end, sol.events
    sol.states(t, traj), sol.outputs(t, traj, sensitivities, time_derivative)
"""

from qfit.integrate.control import StepSizeController
from qfit.integrate.controls import SampledControl
from qfit.integrate.solve import Solution, integrate
from qfit.integrate.status import IntegrationStatus
from qfit.integrate.tableau import ButcherTableau


def __getattr__(name: str):
    if name == "RKF45":  # the exact tableau is built on first use (tableau module doc)
        from qfit.integrate import tableau

        return tableau.RKF45
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["integrate", "Solution", "SampledControl", "IntegrationStatus",
           "StepSizeController", "RKF45", "ButcherTableau"]
