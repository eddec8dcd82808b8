"""Tests of qfit.integrate.tableau: the exact RKF4(5) tableau, its checks,
the stepper's floats made from it, and the interpolant's base polynomials."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pytest

from qfit.integrate import rkf45
from qfit.integrate.tableau import (RKF45, interpolant_weight_derivatives, interpolant_weights,
                                    order_conditions, rooted_trees)


def nearest_double(exact: Fraction, value: float) -> bool:
    """value is a double nearest to exact (no neighbour is closer)."""
    err = abs(Fraction(value) - exact)
    return all(abs(Fraction(float(np.nextafter(value, d))) - exact) >= err
               for d in (-np.inf, np.inf))


def test_stepper_runs_the_exact_tableau_rounded():
    made = {"alpha": rkf45.ALPHA, "c_low": rkf45.C4, "c_high": rkf45.C5, "c_mid": rkf45.W35}
    for name, floats in made.items():
        exact = getattr(RKF45, name)
        assert floats.shape == (6,)
        assert all(nearest_double(e, f) for e, f in zip(exact, floats.tolist())), name
    assert rkf45.B.shape == (6, 6)
    for row, floats in zip(RKF45.B, rkf45.B.tolist()):
        assert all(nearest_double(e, f) for e, f in zip(row, floats))
    # a sample written out: 1932/2197 and Horn's -2106/34375
    assert rkf45.B[3, 0] == 1932 / 2197 and rkf45.W35[5] == -2106 / 34375


def test_tableau_rows_sum_to_nodes_and_orders_hold():
    RKF45.check()
    for row, alpha in zip(RKF45.B, RKF45.alpha):
        assert sum(row) == alpha
    assert all(ok for _, ok in order_conditions(RKF45.B, RKF45.c_high, 5))
    assert all(ok for _, ok in order_conditions(RKF45.B, RKF45.c_low, 4))
    # the 4th-order weights must fail some 5th-order condition (the check bites)
    assert not all(ok for _, ok in order_conditions(RKF45.B, RKF45.c_low, 5))
    assert not all(ok for _, ok in order_conditions(RKF45.B, RKF45.c_high, 6))


def test_rooted_tree_counts():
    assert [len(rooted_trees(n)) for n in range(1, 7)] == [1, 1, 2, 4, 9, 20]


def test_horn_three_fifths_is_fourth_order_at_three_fifths():
    assert RKF45.tau_mid == Fraction(3, 5) and RKF45.order_mid == 4
    conds = order_conditions(RKF45.B, RKF45.c_mid, 4, Fraction(3, 5))
    assert all(ok for _, ok in conds)
    assert not all(ok for _, ok in order_conditions(RKF45.B, RKF45.c_mid, 5, Fraction(3, 5)))


def _with_row(B, i, row):
    return tuple(row if k == i else r for k, r in enumerate(B))


@pytest.mark.parametrize("change,message", [
    (dict(B=_with_row(RKF45.B, 2, (Fraction(3, 32), Fraction(10, 32)) + (Fraction(0),) * 4)),
     "RKF4(5): row 2 of B does not sum to alpha_2"),
    (dict(B=_with_row(RKF45.B, 1, (Fraction(0), Fraction(1, 4)) + (Fraction(0),) * 4)),
     "RKF4(5): B is not strictly lower triangular"),
    (dict(c_high=RKF45.c_high[:5] + (Fraction(3, 55),)),
     "RKF4(5): c_high fails the order 5 conditions for trees [()"),
    (dict(c_low=RKF45.c_high),
     "RKF4(5): c_low is of order 5, not 4 as stated"),
    (dict(c_mid=RKF45.c_mid[:5]),
     "RKF4(5): c_mid must have 6 weights"),
    (dict(tau_mid=Fraction(1, 2)),
     "RKF4(5): c_mid fails the order 4 conditions for trees [()"),
])
def test_check_rejects_a_wrong_tableau(change, message):
    with pytest.raises(ValueError) as info:
        dataclasses.replace(RKF45, **change).check()
    assert str(info.value).startswith(message)


def test_interpolant_weights_interpolate_values_and_slopes():
    w = interpolant_weights(np.array([0.0, 1.0, 0.6]))
    np.testing.assert_allclose(w, [[1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 1]], atol=1e-15)
    dw = interpolant_weight_derivatives(np.array([0.0, 1.0]))
    np.testing.assert_allclose(dw, [[0, 0], [1, 0], [0, 0], [0, 1], [0, 0]], atol=1e-14)
    # weights of value terms sum to one: constants are reproduced
    tau = np.linspace(0, 1, 11)
    w = interpolant_weights(tau)
    np.testing.assert_allclose(w[0] + w[2] + w[4], 1.0, atol=1e-14)
