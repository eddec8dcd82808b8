"""qfit.fit.distributions against scipy.special on grids of degrees of freedom,
probabilities and tails.  Where the two differ by more than the tolerance,
mpmath (40 digits) referees: ours must then be within the tolerance of the
exact value *and* closer to it than scipy (scipy.special loses up to 1e-11 in
fdtri/chdtrc and 1e-5 in chdtri for huge k; see the module docstring)."""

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
EPS = 2.0 ** -52


def close(ours, reference, rtol=RTOL):
    return abs(ours - reference) <= rtol * abs(reference)


# ------------------------------------------------------------- mpmath referee
# Each returns the relative error of a quantile q implied by the exact CDF,
# (ln G(q) - ln target) / (d ln G / d ln q), G the smaller tail probability.

def _mp():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40
    return mp


def _digits(*targets):
    """Working digits: 40, plus what a complement 1 - (~1) of the smallest target costs."""
    return 40 + max(0, int(-math.log10(min(float(t) for t in targets))))


def _mp_beta(a, b, x, y):
    """(I_x(a, b), 1 - I_x(a, b), x^a y^b / B(a, b)) for exact mpf x, y = 1 - x:
    the hypergeometric series on the side with the smaller variable."""
    import mpmath as mp
    a, b = mp.mpf(a), mp.mpf(b)

    def series(a, b, x):          # I_x(a, b) = prefix / a * 2F1(a + b, 1; a + 1; x)
        term = total = mp.mpf(1)
        n, eps = 0, mp.mpf(10) ** (-mp.mp.dps - 3)
        while True:
            term = term * (a + b + n) * x / (a + 1 + n)
            total += term
            n += 1
            if term < eps * total and (a + b + n) * x < a + 1 + n:
                return total / a

    prefix = mp.exp(a * mp.log(x) + b * mp.log(y) - mp.loggamma(a) - mp.loggamma(b)
                    + mp.loggamma(a + b))
    if x <= y:
        lower = prefix * series(a, b, x)
        return lower, 1 - lower, prefix
    upper = prefix * series(b, a, y)
    return 1 - upper, upper, prefix


def _mp_gamma(a, x):
    """(P(a, x), Q(a, x), x^a e^-x / Gamma(a)) for exact mpf x."""
    import mpmath as mp
    a = mp.mpf(a)
    prefix = mp.exp(a * mp.log(x) - x - mp.loggamma(a))
    if x < a:
        term = total = mp.mpf(1)
        n, eps = 0, mp.mpf(10) ** (-mp.mp.dps - 3)
        while term > eps * total:
            n += 1
            term = term * x / (a + n)
            total += term
        lower = prefix * total / a
        return lower, 1 - lower, prefix
    # Legendre's continued fraction for Q (modified Lentz), quick for x >= a
    tiny, eps = mp.mpf(10) ** (-3 * mp.mp.dps), mp.mpf(10) ** (-mp.mp.dps - 3)
    b = x + 1 - a
    c, d = 1 / tiny, 1 / b
    h, i = d, 0
    while True:
        i += 1
        an, b = -i * (i - a), b + 2
        d = an * d + b
        c = b + an / c
        d = 1 / (d if abs(d) > tiny else tiny)
        c = c if abs(c) > tiny else tiny
        h *= d * c
        if abs(d * c - 1) < eps:
            upper = prefix * h
            return 1 - upper, upper, prefix


def _implied(mp, sides, target_lower, target_upper, slope_factor=1):
    lower, upper, prefix = sides
    if target_lower <= target_upper:
        return float((mp.log(lower) - mp.log(target_lower)) / (slope_factor * prefix / lower))
    return float((mp.log(upper) - mp.log(target_upper)) / (-slope_factor * prefix / upper))


def f_error(d1, d2, p, f):
    mp = _mp()
    if not 0.0 < f < math.inf:
        return math.inf
    with mp.workdps(_digits(p, 1 - p)):
        f, p = mp.mpf(f), mp.mpf(p)
        x, y = d1 * f / (d1 * f + d2), d2 / (d1 * f + d2)
        return _implied(mp, _mp_beta(d1 / 2, d2 / 2, x, y), p, 1 - p)


def t_error(nu, p, t):
    mp = _mp()
    if not math.isfinite(t):
        return math.inf
    with mp.workdps(_digits(min(p, 1 - p))):
        t, s = mp.mpf(abs(t)), min(mp.mpf(p), 1 - mp.mpf(p))
        x, y = t * t / (nu + t * t), nu / (nu + t * t)   # F_{1,nu} at t^2, d/d ln t = 2 d/d ln f
        return _implied(mp, _mp_beta(0.5, nu / 2, x, y), 1 - 2 * s, 2 * s, slope_factor=2)


def chi2_error(k, alpha, x):
    mp = _mp()
    if not 0.0 < x < math.inf:
        return math.inf
    with mp.workdps(_digits(alpha, 1 - alpha)):
        alpha = mp.mpf(alpha)
        return _implied(mp, _mp_gamma(k / 2, mp.mpf(x) / 2), 1 - alpha, alpha)


def refereed(ours, reference, error, rtol=RTOL):
    """Within rtol of scipy, or else (mpmath) within rtol of exact and closer than scipy."""
    if close(ours, reference, rtol):
        return True
    mine = abs(error(ours))
    return mine <= rtol and mine <= abs(error(reference))


# ------------------------------------------------------------- normal

@pytest.mark.parametrize("p", PROBABILITIES + [1e-300, 1e-100, 1e-20, 0.3, 0.49, 0.51, 0.7,
                                               1 - 1e-15, 5e-324])
def test_normal_quantile_matches_ndtri(p):
    ours = normal_quantile(p)
    assert close(ours, special.ndtri(p), 1e-15 if p > 1e-300 else 1e-12), p
    if 1e-300 <= p <= 1 - 1e-15:           # and against the exact value: ~1 ulp
        mp = _mp()
        exact = mp.findroot(lambda x: mp.erfc(-x / mp.sqrt(2)) / 2 - mp.mpf(p),
                            mp.mpf(float(special.ndtri(p))))
        assert abs(ours - exact) <= 2 * EPS * abs(exact), p


def test_normal_quantile_is_odd_and_zero_at_the_median():
    assert normal_quantile(0.5) == 0.0
    for p in (2.0 ** -50, 2.0 ** -10, 0.25, 0.375):     # 1 - p is exact
        assert normal_quantile(1 - p) == -normal_quantile(p)


# ------------------------------------------------------------- Student t

@pytest.mark.parametrize("nu", DOFS)
def test_t_quantile_grid(nu):
    for p in PROBABILITIES:
        ours = t_quantile(nu, p)
        if p == 0.5:
            assert ours == 0.0
            continue
        assert refereed(ours, special.stdtrit(nu, p), lambda t: t_error(nu, p, t)), (nu, p)


@pytest.mark.parametrize("nu, p", [(0.3, 1e-60), (1, 1e-200), (0.7, 1e-150), (3, 1e-290),
                                   (1e7, 1e-300), (1e12, 1e-12)])
def test_t_quantile_far_tails(nu, p):
    """scipy's stdtrit stops near 1e153; the exact quantile decides."""
    ours = t_quantile(nu, p)
    assert ours < 0 and abs(t_error(nu, p, ours)) < 1e-12, (nu, p, ours)


def test_t_quantile_overflows_to_infinity():
    assert t_quantile(0.5, 1e-300) == -math.inf            # true value ~ -1e600
    assert t_quantile(0.1, 1e-40) == -math.inf             # ~ -1e400
    big = t_quantile(0.1, 1 - 2.0 ** -53)                  # ~ 1e159: still finite
    assert 1e150 < big < math.inf and abs(t_error(0.1, 1 - 2.0 ** -53, big)) < 1e-12


# ------------------------------------------------------------- F

@pytest.mark.parametrize("d1", DOFS)
def test_f_quantile_grid(d1):
    for d2 in DOFS:
        for p in PROBABILITIES:
            ours = f_quantile(d1, d2, p)
            assert refereed(ours, special.fdtri(d1, d2, p),
                            lambda f: f_error(d1, d2, p, f)), (d1, d2, p, ours)


def test_f_quantile_underflows_to_zero():
    assert f_quantile(0.3, 1, 1e-300) == 0.0               # true value ~ 1e-4600


# ------------------------------------------------------------- chi-square

@pytest.mark.parametrize("k", DOFS)
def test_chi2_inverse_survival_grid(k):
    for alpha in PROBABILITIES:
        ours = chi2_isf(k, alpha)
        assert refereed(ours, special.chdtri(k, alpha),
                        lambda x: chi2_error(k, alpha, x)), (k, alpha, ours)


def _survival_points(nu):
    points = [1e-10, 1e-6, 1e-3, 0.1, 1, 5, 10, 39, 100, 1e3, 1e4, 1e5]
    points += [nu * f for f in (1e-3, 0.1, 0.5, 0.9, 0.99, 1, 1.01, 1.1, 1.5, 2, 3, 10)]
    points += [special.chdtri(nu, q) for q in (1e-50, 1e-100, 1e-200, 1e-250, 1e-300)]
    return sorted(set(float(x) for x in points))


@pytest.mark.parametrize("nu", DOFS)
def test_chi2_survival_over_decades_and_far_tails(nu):
    far = 0
    for x in _survival_points(nu):
        ours, reference = chi2_sf(nu, x), special.chdtrc(nu, x)
        if reference < 1e-300:
            assert ours < 1e-290
            continue
        far += reference < 1e-200
        if not close(ours, reference):
            mp = _mp()
            exact = _mp_gamma(nu / 2, mp.mpf(x) / 2)[1]
            mine = abs(ours / exact - 1)
            assert mine <= RTOL and mine < abs(reference / exact - 1), (nu, x)
    assert far >= 2
    assert chi2_sf(nu, 0.0) == 1.0 and chi2_sf(nu, -1.0) == 1.0
    assert chi2_sf(nu, math.inf) == 0.0 and math.isnan(chi2_sf(nu, math.nan))


def test_chi2_survival_huge_dof():
    """Temme's expansion: Q(a, a) = 1/2 - 1/(3 sqrt(2 pi a)) + O(a^-3/2)."""
    a = 5e11
    assert close(chi2_sf(2 * a, 2 * a), 0.5 - 1 / (3 * math.sqrt(2 * math.pi * a)), 1e-15)
    assert close(chi2_sf(1e12, chi2_isf(1e12, 0.05)), 0.05, 1e-9)


# ------------------------------------------------------------- identities, limits

@pytest.mark.parametrize("nu", DOFS)
def test_t_squared_is_the_one_dimensional_f_quantile(nu):
    """(5.39) with one unknown: F_{1,nu}(1 - a) = t_nu(1 - a/2)^2.  For a power
    of two both tail probabilities are exact and the two agree to rounding;
    otherwise 1 - a and 1 - a/2 round differently (~eps/a)."""
    for a in (0.5, 2.0 ** -5, 2.0 ** -10, 2.0 ** -30):
        assert close(t_quantile(nu, 1 - a / 2) ** 2, f_quantile(1, nu, 1 - a), 1e-13), (nu, a)
    for a in (0.32, 0.05, 0.01):
        assert close(t_quantile(nu, 1 - a / 2) ** 2, f_quantile(1, nu, 1 - a)), (nu, a)


def test_symmetry_and_limits():
    assert t_quantile(7, 0.5) == 0.0
    assert t_quantile(7, 0.25) == -t_quantile(7, 0.75)     # 1 - 0.75 is exact
    assert t_quantile(2, 2.0 ** -20) == -t_quantile(2, 1 - 2.0 ** -20)
    assert t_quantile(math.inf, 0.975) == normal_quantile(0.975)
    assert t_quantile(1e30, 0.975) == normal_quantile(0.975)
    assert close(t_quantile(1e19, 0.975), normal_quantile(0.975), 1e-14)
    assert close(t_quantile(1, 0.75), 1.0, 1e-15)          # Cauchy: tan(pi/4)
    assert close(t_quantile(2, 0.975), 0.95 / math.sqrt(2 * 0.025 * 0.975), 1e-14)
    # chi-square limits of F on both sides of the switch at 1e100
    assert f_quantile(3, 1e101, 0.95) == chi2_isf(3, 1 - 0.95) / 3
    assert close(f_quantile(3, 1e99, 0.95), f_quantile(3, 1e101, 0.95), 1e-13)
    assert close(f_quantile(1e99, 3, 0.95), f_quantile(1e101, 3, 0.95), 1e-13)
    assert close(chi2_isf(2, 0.05), -2 * math.log(0.05), 1e-15)


# ------------------------------------------------------------- arguments, imports

@pytest.mark.parametrize("call, message", [
    (lambda: normal_quantile(1.0), "p must lie strictly between 0 and 1, got 1.0"),
    (lambda: normal_quantile(math.nan), "p must lie strictly between 0 and 1, got nan"),
    (lambda: t_quantile(0, 0.5), "nu (degrees of freedom) must be positive, got 0.0"),
    (lambda: t_quantile(3, 0.0), "p must lie strictly between 0 and 1, got 0.0"),
    (lambda: f_quantile(1, -2, 0.5), "d2 (degrees of freedom) must be positive and finite"),
    (lambda: f_quantile(0, 2, 0.5), "d1 (degrees of freedom) must be positive and finite"),
    (lambda: chi2_isf(3, 0.0), "alpha must lie strictly between 0 and 1, got 0.0"),
    (lambda: chi2_isf(math.inf, 0.5), "k (degrees of freedom) must be positive and finite"),
    (lambda: chi2_sf(math.nan, 1.0), "nu (degrees of freedom) must be positive and finite"),
])
def test_invalid_arguments_are_named(call, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        call()


def test_statistics_do_not_import_scipy():
    code = "import sys, qfit.fit.stats; print(any(m.startswith('scipy') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
