"""Termination status of the constrained Gauss–Newton solver.

Each member's value is the complete user message, so writers and the CLI can
show ``status.message`` without a lookup table of their own.  The CLI decides
the exit code; ``status.converged`` says whether the estimate is a KKT point
to the requested tolerance.
"""

from __future__ import annotations

from enum import Enum


class FitStatus(Enum):
    CONVERGED = (
        "converged: the KKT measure (predicted objective change along the "
        "Gauss-Newton step plus infeasibility) fell below the tolerance"
    )
    MAX_ITER = (
        "not converged: the iteration limit was reached; raise the limit or "
        "improve the initial values (more shooting nodes, values from the data)"
    )
    LINE_SEARCH_FAILED = (
        "not converged: no step length decreased the merit function; the "
        "iterate may already be optimal to working precision (loosen the "
        "tolerance) or the derivatives are inaccurate (tighten the integrator "
        "tolerances)"
    )
    INTEGRATION_FAILED = (
        "not converged: the integration failed at every trial point of the "
        "line search, even for very short steps; check the model for "
        "singularities and the bounds of the unknowns"
    )

    @property
    def message(self) -> str:
        return self.value

    @property
    def converged(self) -> bool:
        return self is FitStatus.CONVERGED

    def __str__(self) -> str:
        return self.value
