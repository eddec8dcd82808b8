"""qfit.fit.distributions against scipy.special (and mpmath where scipy is
the less accurate of the two)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from scipy import special

from qfit.fit.distributions import chi2_isf, chi2_sf, f_quantile, normal_quantile, t_quantile

DOFS = [0.3, 0.5, 1, 1.5, 2, 3, 5, 10, 39, 39.7, 100, 1e3, 1e5, 1e7]
PROBABILITIES = [1e-12, 1e-6, 0.01, 0.025, 0.05, 0.5, 0.9, 0.95, 0.975, 0.995, 1 - 1e-9]
RTOL = 1e-12


def close(ours, reference, rtol=RTOL):
    return abs(ours - reference) <= rtol * abs(reference)


@pytest.mark.parametrize("p", PROBABILITIES + [1e-300, 1e-100, 0.3, 0.7, 1 - 1e-15])
def test_normal_quantile(p):
    assert close(normal_quantile(p), special.ndtri(p), 1e-14)


@pytest.mark.parametrize("nu", DOFS)
def test_t_quantile(nu):
    for p in PROBABILITIES:
        assert close(t_quantile(nu, p), special.stdtrit(nu, p)), (nu, p)


@pytest.mark.parametrize("d2", DOFS)
def test_f_quantile(d2):
    for d1 in (1, 2, 3, 7, 12.5):
        for p in PROBABILITIES:
            assert close(f_quantile(d1, d2, p), special.fdtri(d1, d2, p)), (d1, d2, p)


@pytest.mark.parametrize("k", DOFS)
def test_chi2_inverse_survival(k):
    mpmath = pytest.importorskip("mpmath") if k >= 1e7 else None
    for alpha in PROBABILITIES:
        ours, reference = chi2_isf(k, alpha), special.chdtri(k, alpha)
        if close(ours, reference):
            continue
        # scipy loses digits for huge k and alpha near 1: ours must then
        # solve Q(k/2, x/2) = alpha better than scipy's value does
        assert mpmath is not None, (k, alpha, ours, reference)
        mpmath.mp.dps = 40

        def miss(x):
            return abs(mpmath.gammainc(k / 2, x / 2, mpmath.inf, regularized=True) / alpha - 1)

        assert miss(ours) < 1e-15 and miss(ours) < miss(reference), (k, alpha)


@pytest.mark.parametrize("nu", DOFS)
def test_chi2_survival_over_decades_and_far_tails(nu):
    for x in [1e-6, 1e-3, 0.1, 1, 5, 10, 39, 100, 1e3, 1e4, nu, 3 * nu, nu / 3]:
        reference = special.chdtrc(nu, x)
        if reference < 1e-300:
            continue
        assert close(chi2_sf(nu, x), reference, 1e-11), (nu, x)
    far = special.chdtri(nu, 1e-250)                 # survival far below 1e-200
    reference = special.chdtrc(nu, far)
    assert 0 < reference < 1e-200 and close(chi2_sf(nu, far), reference, 1e-10)
    assert chi2_sf(nu, 0.0) == 1.0 and chi2_sf(nu, math.inf) == 0.0


@pytest.mark.parametrize("nu", [1, 3.5, 39, 1e4])
def test_t_squared_is_the_one_dimensional_f_quantile(nu):
    """(5.39) with one unknown: F_{1,nu}(1 - a) = t_nu(1 - a/2)^2."""
    for a in (0.01, 0.05, 0.32):
        assert close(t_quantile(nu, 1 - a / 2) ** 2, f_quantile(1, nu, 1 - a), 1e-12)


def test_symmetry_and_limits():
    assert t_quantile(7, 0.5) == 0.0 and normal_quantile(0.5) == 0.0
    assert t_quantile(7, 0.25) == -t_quantile(7, 0.75)     # 1 - 0.75 is exact
    assert t_quantile(math.inf, 0.975) == normal_quantile(0.975)


@pytest.mark.parametrize("call, message", [
    (lambda: normal_quantile(1.0), "p must lie strictly between 0 and 1, got 1.0"),
    (lambda: t_quantile(0, 0.5), "nu (degrees of freedom) must be positive, got 0.0"),
    (lambda: f_quantile(1, -2, 0.5), "d2 (degrees of freedom) must be positive and finite"),
    (lambda: chi2_isf(3, 0.0), "alpha must lie strictly between 0 and 1, got 0.0"),
    (lambda: chi2_sf(math.nan, 1.0), "nu (degrees of freedom) must be positive and finite"),
])
def test_invalid_arguments_are_named(call, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        call()


def test_statistics_do_not_import_scipy():
    code = "import sys, qfit.fit.stats; print(any(m.startswith('scipy') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
