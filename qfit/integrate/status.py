"""Outcomes of an integration; each value is the user message template."""

from __future__ import annotations

import enum

from qfit.errors import IntegrationError


class IntegrationStatus(enum.Enum):
    SUCCESS = "integration finished"
    STEP_UNDERFLOW = ("local error exceeds the tolerance with step size {h:.3g} < "
                      "h_min = {h_min:.3g}; loosen rtol/atol or check the model for "
                      "a singularity")
    MAX_STEPS = ("more than max_steps = {max_steps} steps; raise max_steps or "
                 "loosen rtol/atol")
    NOT_FINITE = "the solution is no longer finite (NaN or inf); check the model and parameters"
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


def fail(status: IntegrationStatus, trajectory: int, time: float, **fields):
    """Raise the IntegrationError of ``status`` naming trajectory and time."""
    text = f"trajectory {trajectory} at t = {time:.17g}: {status.message(**fields)}"
    raise IntegrationError(text, trajectory=int(trajectory), time=float(time), status=status)
