"""Helpers for the result-file tests (summary, diff, plot, make): small
projects with synthetic data, and synthetic FitResults that need no fit."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import math
import numpy as np

from fitkit import data_folder, oscillator_text

#: the small oscillator project: 4 s, 4 shooting intervals, a fitted and an unused output
SMALL = dict(T=4, n=4, d=0.1, fix_d="y", force_sigma=0.01)


def project_text(k: float, c: float, data: str = "data", f: float = 0.0) -> str:
    return oscillator_text(**SMALL, k=k, c=c, data=data, force_curvature=f)


def write_project(folder: Path, name: str = "osc", data: str = "data", k_init: float = 4.3,
                  c_init: float = 0.27, curvature: float = 0.0, noise: float = 0.001,
                  seed: int = 1) -> Path:
    """A project whose measurements are simulated from k = 4, c = 0.3; the
    project file then starts the fit at ``k_init``, ``c_init``."""
    from qfit.cli import main

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.qfp"
    path.write_text(project_text(4, 0.3, data, curvature))
    status = main(["simulate", "-q", str(path), "--write-measurements", str(data_folder(path)),
                   "--noise", str(noise), "--seed", str(seed), "-o", str(folder / "sim")])
    assert status == 0
    path.write_text(project_text(k_init, c_init, data, curvature))
    return path


def fit(path: Path, *options) -> int:
    from qfit.cli import main

    return main(["-q", *map(str, options), str(path)])


def synthetic_result(n_samples: int = 401, with_trajectory: bool = True):
    """A FitResult of plausible shape without running a fit: 2 states, 2
    outputs (one unused), 4 estimated unknowns, names needing MATLAB field
    name cleaning, a fixed parameter, undefined statistics where allowed."""
    from qfit.fit.result import FitResult, OutputNorms, OutputResiduals, Trajectory, Unknown

    est = [
        Unknown("param", "k", "1/s^2", 4.3, 0.1, 100.0, fixed=False, value=3.99, std=0.0013,
                rel_std_percent=0.0325, ci_lower=3.987, ci_upper=3.993),
        Unknown("param", "c", "1/s", 0.27, 0.0, 10.0, fixed=False, value=0.3002, at_bound=False,
                std=1.2e-4, rel_std_percent=0.04, ci_lower=0.29996, ci_upper=0.30044),
        Unknown("param", "d-zone", "m", 0.1, 0.0, 1.0, fixed=True, value=0.1, ci_lower=0.1, ci_upper=0.1),
        Unknown("state", "x", "m", 1.0, -5.0, float("inf"), fixed=False, value=1.0, std=2.4e-4,
                rel_std_percent=0.024, ci_lower=0.9995, ci_upper=1.0005),
        Unknown("state", "v", "m/s", 0.0, -5.0, 5.0, fixed=True, value=0.0, ci_lower=0.0,
                ci_upper=0.0),
        Unknown("delay", "position", "s", 0.02, -0.1, 0.1, fixed=False, value=0.1, at_bound=True,
                ci_lower=0.0, ci_upper=0.0),
        Unknown("offset", "position", "m", 0.05, -1.0, 1.0, fixed=False, value=0.05, std=6e-5,
                rel_std_percent=0.12, ci_lower=0.04988, ci_upper=0.05012),
    ]
    names = ("x", "k", "c", "offset(position)")
    corr = np.array([[1.0, -0.39, 0.75, -0.01], [-0.39, 1.0, -0.15, 0.19],
                     [0.75, -0.15, 1.0, 0.13], [-0.01, 0.19, 0.13, 1.0]])
    std = np.array([2.4e-4, 0.0013, 1.2e-4, 6e-5])
    cov = corr * np.outer(std, std)
    outputs = (OutputNorms("position", "m", True, 381, 100.0, 66.5, 3.5, 0.665, 0.035),
               OutputNorms("spring_force", "N", False, 401, 100.0, 210.0, 13.0, 2.1, 0.13))
    tau = np.arange(381) * 0.01 + 0.2
    raw = 0.001 * np.sin(37 * tau)
    residuals = (OutputResiduals(0, "position", "m", True, 100.0, tau, raw, raw / 0.01),
                 OutputResiduals(1, "spring_force", "N", False, 100.0, tau, 10 * raw, 10 * raw))
    traj = None
    if with_trajectory:
        t = np.linspace(0.0, 4.0, n_samples)
        pos = np.cos(2 * t) * np.exp(-0.15 * t)
        force = 4 * pos
        observed = np.vstack([pos + 0.001 * np.sin(37 * t), force + 0.01 * np.cos(23 * t)])
        observed[0, :5] = np.nan
        traj = Trajectory(time=t, states=np.vstack([pos, -2 * np.sin(2 * t)]),
                          outputs=np.vstack([pos, force]), observed=observed,
                          state_names=("x", "v"), state_units=("m", "m/s"),
                          output_names=("position", "spring_force"), output_units=("m", "N"))
    return FitResult(
        project="osc.qfp", model="DeadZoneOscillator", version="0.1.0", status="converged",
        message="converged: it's the 'KKT' measure", converged=True, iterations=5,
        objective=15.1, objective_continuous=15.100000001,
        warnings=("Q = 0 < 0.001: it's 'wrong'", "k ended at its upper bound"), chi2=30.2, n_residuals=381, n_estimated=4, dof=377,
        variance_factor=None, variance_factor_applied=False, goodness_of_fit=None,
        confidence_level=0.95, unknowns=tuple(est), covariance_names=names, covariance=cov,
        correlation=corr, null_directions=(("k", "c"),), outputs=outputs, trajectory=traj,
        residuals=residuals,
        history=(), options={"kkt_tol": 1e-6, "max_iter": 100, "levenberg": 0.0,
                             "integrator_tol": 1e-8})


def with_estimate(result, label: str, **changes):
    """``result`` with one estimate changed."""
    estimates = tuple(replace(e, **changes) if e.label == label else e
                      for e in result.unknowns)
    return replace(result, unknowns=estimates)


def with_norm(result, name: str, **changes):
    outputs = tuple(replace(o, **changes) if o.name == name else o for o in result.outputs)
    return replace(result, outputs=outputs)


def same(a, b) -> bool:
    """Equality of result-file data in which NaN equals NaN (the std of a
    fixed unknown) and 100 equals 100.0 (the .m parser reads integers)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
