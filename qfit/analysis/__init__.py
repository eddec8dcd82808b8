"""Analyses of models that need no data: linearisation and eigenvalues."""

from qfit.analysis.eig import (
    EigSummary,
    Linearization,
    OscillationCluster,
    RealCluster,
    eig_analysis,
    linearize,
    sign_from_state,
    summarize,
)

__all__ = [
    "EigSummary",
    "Linearization",
    "OscillationCluster",
    "RealCluster",
    "eig_analysis",
    "linearize",
    "sign_from_state",
    "summarize",
]
