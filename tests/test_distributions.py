"""The quantiles and the survival function in the statistics of a fit
(thesis 5.16, 5.35, 5.39), against closed forms: for 1, 2 and 4 degrees of
freedom the t quantile, for 2 numerator degrees of freedom the F quantile and
for 1 and 2 degrees of freedom the chi-square survival function are
elementary functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfit.fit.stats import fit_statistics

RTOL = 1e-12
Z_975 = 1.959963984540054   # normal quantile of 0.975


def t_quantile_2(p):
    """Student t, 2 dof: F(t) = 1/2 + t / (2 sqrt(2 + t^2))."""
    u = 2.0 * p - 1.0
    return u * math.sqrt(2.0 / (1.0 - u * u))


def t_quantile_4(p):
    """Student t, 4 dof (Hill's closed form)."""
    a = 4.0 * p * (1.0 - p)
    q = math.cos(math.acos(math.sqrt(a)) / 3.0) / math.sqrt(a)
    return math.copysign(2.0 * math.sqrt(q - 1.0), p - 0.5)


def f_quantile_2(nu, p):
    """F with 2 and nu dof: F(f) = 1 - (1 + 2 f / nu)^(-nu / 2)."""
    return nu / 2.0 * ((1.0 - p) ** (-2.0 / nu) - 1.0)


def one_unknown(dof, residual=3.0, value=2.0):
    """One unknown, A = e_1, and dof further residual rows; chi2 = dof * residual^2."""
    A = np.zeros((dof + 1, 1))
    A[0, 0] = 1.0
    r = np.full(dof + 1, residual)
    r[0] = 0.0
    return A, r, np.array([value])


@pytest.mark.parametrize("dof, confidence, t", [
    (1, 0.95, math.tan(math.pi * 0.475)),          # Cauchy: 12.706...
    (1, 0.5, 1.0),
    (2, 0.95, t_quantile_2(0.975)),                # 4.302652729749464
    (2, 0.5, t_quantile_2(0.75)),
    (4, 0.95, t_quantile_4(0.975)),                # 2.776445105197799
    (4, 0.99, t_quantile_4(0.995)),
])
def test_intervals_use_the_t_quantile_of_the_degrees_of_freedom(dof, confidence, t):
    A, r, values = one_unknown(dof)
    st = fit_statistics(A, r, values, confidence=confidence)
    assert st.dof == dof and st.variance_factor == pytest.approx(9.0, rel=RTOL)
    assert st.quantile == pytest.approx(t, rel=RTOL)
    half = t * 3.0                                  # std dev = sqrt(beta^2 C) = 3
    assert st.confidence_upper[0] == pytest.approx(2.0 + half, rel=RTOL)
    assert st.confidence_lower[0] == pytest.approx(2.0 - half, rel=RTOL)
    # one unknown in (5.39): gamma = F_{1,nu}(1 - alpha) = t_nu(1 - alpha/2)^2
    assert st.joint_quantile == pytest.approx(t * t, rel=RTOL)


def test_tabulated_t_quantiles():
    for dof, t in ((5, 2.5706), (10, 2.2281), (30, 2.0423)):   # two-sided 95 % tables
        st = fit_statistics(*one_unknown(dof))
        assert st.quantile == pytest.approx(t, abs=5e-5)


@pytest.mark.parametrize("dof", [2, 4, 7])
def test_joint_quantile_of_two_unknowns_is_the_f_quantile(dof):
    A = np.zeros((dof + 2, 2))
    A[0, 0] = A[1, 1] = 1.0
    r = np.ones(dof + 2)
    st = fit_statistics(A, r, np.ones(2))
    assert st.n_estimated == 2 and st.dof == dof
    assert st.joint_quantile == pytest.approx(2.0 * f_quantile_2(dof, 0.95), rel=RTOL)
    if dof == 2:
        assert st.joint_quantile == pytest.approx(38.0, rel=RTOL)   # F_{2,2}: f / (1 + f)


def test_apriori_intervals_use_the_normal_and_chi2_quantiles():
    A, r, values = one_unknown(3)
    st = fit_statistics(A, r, values, scale_by_variance_factor=False)
    assert not st.variance_factor_applied
    assert st.quantile == pytest.approx(Z_975, rel=RTOL)
    assert st.confidence_upper[0] == pytest.approx(2.0 + Z_975, rel=RTOL)   # std dev 1
    assert st.joint_quantile == pytest.approx(Z_975 ** 2, rel=RTOL)        # chi2_1
    two = fit_statistics(np.eye(4)[:, :2], np.ones(4), np.ones(2), scale_by_variance_factor=False)
    assert two.joint_quantile == pytest.approx(-2.0 * math.log(0.05), rel=RTOL)   # chi2_2


@pytest.mark.parametrize("dof, residual, q", [
    (2, 3.0, math.exp(-9.0)),                       # chi2_2: Q = exp(-chi2/2), chi2 = 18
    (2, 20.0, math.exp(-400.0)),                    # far tail: 1.9e-174
    (1, 2.0, math.erfc(math.sqrt(2.0))),            # chi2_1: Q = erfc(sqrt(chi2/2)), chi2 = 4
    (1, 1e-3, math.erfc(1e-3 / math.sqrt(2.0))),    # Q near 1
])
def test_goodness_of_fit_is_the_chi2_survival_function(dof, residual, q):
    st = fit_statistics(*one_unknown(dof, residual))
    assert st.chi2 == pytest.approx(dof * residual ** 2, rel=1e-15)
    assert st.goodness_of_fit == pytest.approx(q, rel=RTOL)


def test_no_degrees_of_freedom_leave_q_undefined():
    st = fit_statistics(np.eye(2), np.ones(2), np.ones(2))
    assert st.dof == 0 and st.goodness_of_fit is None and st.variance_factor is None
    assert st.quantile == pytest.approx(Z_975, rel=RTOL)   # falls back to the a-priori covariance


@pytest.mark.parametrize("confidence", [0.0, 1.0, 1.5, -0.1, float("nan")])
def test_confidence_outside_the_open_unit_interval_is_refused(confidence):
    with pytest.raises(ValueError, match="confidence must lie strictly between 0 and 1"):
        fit_statistics(*one_unknown(2), confidence=confidence)
