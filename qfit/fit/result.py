"""What a fit produces: plain data that the writers and plots read.

Nothing here refers back to projects, models or the integrator, so writers
import only this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qfit.errors import EXIT_NOT_CONVERGED, EXIT_OK, EXIT_WARNINGS
from qfit.fit.unknowns import Unknown, label_of

#: what the writers and figures use: the result types, the unknown record and its labels
__all__ = ["FitResult", "IterationRecord", "OutputNorms", "OutputResiduals", "Trajectory",
           "Unknown", "label_of"]


@dataclass(frozen=True)
class OutputNorms:
    """Residual norms of one output (the seed's Tab. 5.5): weighted residuals
    are w (z - xi - o) / sigma, unweighted z - xi - o; 'per sample' divides
    the l1 norm by n and the l2 norm by sqrt(n) (mean and RMS)."""

    name: str
    unit: str
    used: bool
    n: int
    sample_rate: float
    weighted_l1: float
    weighted_l2: float
    unweighted_l1: float
    unweighted_l2: float

    @staticmethod
    def per_sample(value: float, n: int, l2: bool) -> float:
        if n == 0:
            return float("nan")
        return value / (np.sqrt(n) if l2 else n)


@dataclass(frozen=True, eq=False)
class OutputResiduals:
    """The residuals of one output at the solution, as the fit defines them
    (:mod:`qfit.fit.problem`): at model times ``time`` = tau_j + d, the raw
    residuals z - xi - o and the weighted ones w (z - xi - o) / sigma (the
    fit's r for an output in the objective)."""

    output: int                  # the output's number in the project's outputs block
    name: str
    unit: str
    used: bool
    sample_rate: float
    time: np.ndarray
    raw: np.ndarray
    weighted: np.ndarray

    def norms(self) -> OutputNorms:
        w, e = self.weighted, self.raw
        return OutputNorms(name=self.name, unit=self.unit, used=self.used, n=len(w),
                           sample_rate=self.sample_rate, weighted_l1=float(np.abs(w).sum()),
                           weighted_l2=float(np.sqrt(w @ w)), unweighted_l1=float(np.abs(e).sum()),
                           unweighted_l2=float(np.sqrt(e @ e)))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The .plot content: Tab. A.10 columns."""

    time: np.ndarray            # (M,)
    states: np.ndarray          # (nx, M)
    outputs: np.ndarray         # (n_o, M) model outputs of the project's outputs
    observed: np.ndarray        # (n_o, M) xi(t - d) + o, NaN where no observation
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    output_names: tuple[str, ...]
    output_units: tuple[str, ...]


@dataclass(frozen=True)
class IterationRecord:
    iteration: int
    objective: float
    infeasibility: float
    step_norm: float
    step_length: float
    n_active: int


# eq=False here and on the other containers of arrays: == of arrays is no
# bool, and each generated method costs import time
@dataclass(frozen=True, eq=False)
class FitResult:
    project: str                 # project file name (no directories: outputs stay portable)
    model: str
    version: str
    status: str                  # status name, e.g. "converged"
    message: str
    converged: bool
    iterations: int
    objective: float             # 1/2 ||r||^2 including priors
    chi2: float                  # ||r||^2
    n_residuals: int
    n_estimated: int
    dof: int
    variance_factor: float | None
    variance_factor_applied: bool
    goodness_of_fit: float | None
    confidence_level: float
    unknowns: tuple[Unknown, ...]
    covariance_names: tuple[str, ...]
    covariance: np.ndarray
    correlation: np.ndarray
    null_directions: tuple[tuple[str, ...], ...]
    outputs: tuple[OutputNorms, ...]
    trajectory: Trajectory | None
    history: tuple[IterationRecord, ...]
    options: dict = field(default_factory=dict)
    nodes: np.ndarray | None = None          # (m+1, nx) final multiple-shooting nodes
    node_times: np.ndarray | None = None     # (m+1,)
    q: np.ndarray | None = None              # final global unknowns
    residuals: tuple[OutputResiduals, ...] = ()   # per output with data, at the solution
    #: 1/2 ||r||^2 along the continuous trajectory from the estimated initial state
    #: (NaN if it could not be integrated; qfit.fit.checks)
    objective_continuous: float = float("nan")
    warnings: tuple[str, ...] = ()   # qfit.fit.checks
    #: the summary of the multistart whose best fit this is (qfit.analysis.multistart;
    #: None for an ordinary fit, and then no result file has the section)
    multistart: dict | None = None
    #: the stepper the fit integrated with and the accepted steps per method of its
    #: last linearization, {"method": "rodas", "steps": {"rkf45": 0, "rodas": 812}}
    #: (None: a result read from a file that lacks it)
    integrator: dict | None = None

    def unknown(self, label: str) -> Unknown:
        for u in self.unknowns:
            if u.label == label:
                return u
        raise KeyError(label)

    @property
    def exit_status(self) -> int:
        """0 converged, 3 not converged."""
        return EXIT_OK if self.converged else EXIT_NOT_CONVERGED

    def exit_status_for(self, strict: bool) -> int:
        """As :attr:`exit_status`, and 4 for a converged fit with warnings when ``strict``."""
        if strict and self.converged and self.warnings:
            return EXIT_WARNINGS
        return self.exit_status
