"""What a fit produces: plain data that the writers and plots read.

Nothing here refers back to projects, models or the integrator, so writers
import only this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Estimate:
    """One parameter, initial state, delay or offset, fixed or estimated."""

    kind: str            # "state", "param", "delay", "offset"
    name: str            # state/param name; for delay/offset the output's name
    unit: str
    value: float
    init: float
    lower: float
    upper: float
    fixed: bool
    at_bound: bool = False
    identifiable: bool = True
    std: float = 0.0
    rel_std_percent: float = 0.0
    ci_lower: float = 0.0
    ci_upper: float = 0.0

    @property
    def label(self) -> str:
        return self.name if self.kind in ("state", "param") else f"{self.kind}({self.name})"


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
    estimates: tuple[Estimate, ...]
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

    def estimate(self, label: str) -> Estimate:
        for e in self.estimates:
            if e.label == label:
                return e
        raise KeyError(label)

    @property
    def exit_status(self) -> int:
        return 0 if self.converged else 3
