"""The full 8-state Powertrain fits synthetic data that it made itself.

benchmarks/stiff/powertrain_data.py simulates :class:`Powertrain` (cardan
shaft included, real eigenvalues near -620 and -250 1/s: the stiff part) on
the first seconds of the demo drive and writes a fit project with the demo
project's free unknowns (18 parameters, 8 initial states, 2 delays) started
from its guesses.  The fit with ``integrator = auto`` must recover every
true parameter and delay within 3 standard deviations, with a variance
factor near 1 (the reported deviations are those of the noise).  Initial
states are not checked one by one: the wheel speed's start decays through
the tyre slip within milliseconds, so the data hardly determine it (it may
end at a bound); the fit's objective is checked instead.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from qfit import api

ROOT = Path(__file__).resolve().parents[1]
DURATION = 8.0
INTEGRATOR = "auto"


def _powertrain_data():
    spec = importlib.util.spec_from_file_location(
        "stiff_powertrain_data", ROOT / "benchmarks" / "stiff" / "powertrain_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    made = _powertrain_data().make(tmp_path_factory.mktemp("powertrain"), duration=DURATION)
    problem = api.load_problem(made["project"])
    return api.fit(problem, api.FitOptions(integrator=INTEGRATOR)), made["truth"]


@pytest.mark.slow
def test_full_powertrain_recovers_its_parameters_within_three_sigma(fitted):
    result, truth = fitted
    assert result.converged, result.message
    checked = [u for u in result.unknowns if not u.fixed and u.kind in ("param", "delay")]
    assert len(checked) == 20
    far = {u.label: (u.value - truth[u.label]) / u.std for u in checked
           if not abs(u.value - truth[u.label]) <= 3.0 * u.std}
    assert not far, f"more than 3 sigma from the truth (in sigmas): {far}"


@pytest.mark.slow
def test_full_powertrain_fit_is_noise_limited(fitted):
    result, _ = fitted
    assert 0.9 < result.variance_factor < 1.1
    assert result.integrator["method"] == INTEGRATOR
