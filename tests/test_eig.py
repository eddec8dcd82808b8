"""Eigenvalue analysis core (qfit.analysis.eig) on systems with known answers."""

import numpy as np
import pytest

from qfit.analysis import eig_analysis, linearize, sign_from_state, summarize
from qfit.analysis.eig import DEFAULT_EPS
from qfit.models.base import Model


class Oscillator(Model):
    """m x'' + c x' + k x = F."""

    states = ("x", "v")
    params = ("m", "c", "k")
    controls = ("F",)
    outputs = ("z_x",)

    def __init__(self):
        self.calls = 0

    def rhs(self, t, x, p, u):
        self.calls += 1
        (pos, vel), (m, c, k), (f,) = x, p, u
        return [vel, (f - c * vel - k * pos) / m]

    def output(self, t, x, p, u):
        return [x[0]]


class TwoMasses(Model):
    """Two equal masses, each tied to a wall by k, coupled by kc; damping c on
    each mass: modes sqrt(k/m) (in phase) and sqrt((k + 2 kc)/m)."""

    states = ("x1", "v1", "x2", "v2")
    params = ("m", "k", "kc", "c")

    def rhs(self, t, x, p, u):
        (x1, v1, x2, v2), (m, k, kc, c) = x, p
        return [v1, (-k * x1 - kc * (x1 - x2) - c * v1) / m,
                v2, (-k * x2 - kc * (x2 - x1) - c * v2) / m]

    def output(self, t, x, p, u):
        return []


class Cubic(Model):
    """x' = -a x^3 - b y,  y' = -y / tau: Jacobian known in closed form."""

    states = ("x", "y")
    params = ("a", "b", "tau")

    def rhs(self, t, x, p, u):
        (xx, y), (a, b, tau) = x, p
        return [-a * xx**3 - b * y, -y / tau]

    def output(self, t, x, p, u):
        return []


class Play(Model):
    """x' = -k * (x - a) when engaged (sign > 0), else 0."""

    states = ("x",)
    params = ("k", "a")
    switches = ("edge",)

    def rhs(self, t, x, p, u, sign):
        (xx,), (k, a) = x, p
        return [np.where(sign[0] > 0, -k * (xx - a), 0.0)]

    def output(self, t, x, p, u, sign):
        return []

    def switch(self, t, x, p, u):
        return [x[0] - p[1]]


def test_damped_oscillator_eigenvalues_and_summary():
    m, c, k = 2.0, 3.0, 800.0
    model = Oscillator()
    lin, s = eig_analysis(model, 0.0, [0.1, -2.0], [m, c, k], [5.0])
    wn = np.sqrt(k / m)
    zeta = c / (2 * np.sqrt(k * m))
    wd = wn * np.sqrt(1 - zeta**2)
    expected = np.array([-zeta * wn - 1j * wd, -zeta * wn + 1j * wd])
    assert lin.eigenvalues.shape == (1, 2)
    np.testing.assert_allclose(lin.eigenvalues[0], expected, rtol=1e-6)
    np.testing.assert_allclose(lin.jacobian[0], [[0, 1], [-k / m, -c / m]],
                               rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(lin.f[:, 0], [-2.0, (5.0 + 6.0 - 80.0) / m])
    assert len(s.oscillations) == 1 and s.real == ()
    osc = s.oscillations[0]
    assert osc.count == 1
    np.testing.assert_allclose(osc.frequency_hz, [wd / (2 * np.pi)] * 2, rtol=1e-6)
    np.testing.assert_allclose(osc.natural_frequency_hz, [wn / (2 * np.pi)] * 2,
                               rtol=1e-6)
    np.testing.assert_allclose(osc.damping, [zeta] * 2, rtol=1e-6)
    assert osc.highest.imag > 0


def test_all_points_and_perturbations_in_one_rhs_call():
    model = Oscillator()
    ks = np.array([100.0, 121.0, 144.0, 169.0])
    x = np.array([[0.0, 1.0, -2.0, 3.0], [0.5, 0.0, 1.0, -1.0]])
    p = np.vstack([np.ones(4), np.zeros(4), ks])
    lin = linearize(model, np.zeros(4), x, p, [0.0])
    assert model.calls == 1
    # undamped: +-i sqrt(k/m) at each point
    np.testing.assert_allclose(np.sort(lin.eigenvalues.imag, axis=1),
                               np.c_[-np.sqrt(ks), np.sqrt(ks)], rtol=1e-6)
    np.testing.assert_allclose(lin.eigenvalues.real, 0.0, atol=1e-6)
    # the frequencies of the four points form one cluster with their range
    s = summarize(lin)
    assert len(s.oscillations) == 1
    osc = s.oscillations[0]
    np.testing.assert_allclose(osc.frequency_hz, np.array([10.0, 13.0]) / (2 * np.pi),
                               rtol=1e-6)
    np.testing.assert_allclose(osc.damping, [0.0, 0.0], atol=1e-6)
    assert sorted(osc.points.tolist()) == [0, 1, 2, 3]
    # a gap ratio below 11/10 separates every point
    assert len(summarize(lin, gap=1.05).oscillations) == 4


def test_two_coupled_oscillators_cluster_by_frequency():
    m, k, kc, c = 1.5, 600.0, 900.0, 0.3
    model = TwoMasses()
    # three linearisation points (linear system: identical eigenvalues)
    x = np.random.default_rng(1).normal(size=(4, 3))
    lin, s = eig_analysis(model, 0.0, x, [m, k, kc, c])
    # each mode: m z'' + c z' + K z = 0 with K = k and k + 2 kc
    expected = []
    for kk in (k, k + 2 * kc):
        wn = np.sqrt(kk / m)
        zeta = c / (2 * np.sqrt(kk * m))
        expected.append((wn * np.sqrt(1 - zeta**2), wn, zeta))
    assert len(s.oscillations) == 2
    hi, lo = s.oscillations            # sorted by decreasing frequency
    for cluster, (wd, wn, zeta) in zip((lo, hi), expected):
        assert cluster.count == 3
        np.testing.assert_allclose(cluster.frequency_hz, [wd / (2 * np.pi)] * 2,
                                   rtol=1e-6)
        np.testing.assert_allclose(cluster.damping, [zeta] * 2, rtol=1e-5)
        np.testing.assert_allclose(cluster.natural_frequency_hz,
                                   [wn / (2 * np.pi)] * 2, rtol=1e-6)
    # asking for one cluster merges both modes into one range
    merged = summarize(lin, n_oscillations=1).oscillations
    assert len(merged) == 1 and merged[0].count == 6
    np.testing.assert_allclose(merged[0].frequency_hz,
                               [expected[0][0] / (2 * np.pi), expected[1][0] / (2 * np.pi)],
                               rtol=1e-6)


def test_first_order_decay_constant_and_nonlinear_jacobian():
    a, b, tau = 2.0, 0.5, 0.25
    xs = np.array([0.5, 1.0, 2.0, 3.0])
    x = np.vstack([xs, np.full(4, 0.1)])
    lin, s = eig_analysis(Cubic(), 0.0, x, [a, b, tau])
    for m, xx in enumerate(xs):
        np.testing.assert_allclose(lin.jacobian[m], [[-3 * a * xx**2, -b], [0, -1 / tau]],
                                   rtol=1e-8, atol=1e-8)
    # real eigenvalues -1/tau (4x, one cluster) and -3 a x^2 = -1.5 .. -54
    assert s.oscillations == ()
    decay = [c for c in s.real if abs(c.eigenvalue[0] + 1 / tau) < 1e-6]
    assert len(decay) == 1 and decay[0].count == 4
    np.testing.assert_allclose(decay[0].decay_constant_s, [tau, tau], rtol=1e-8)
    spread = summarize(lin, gap=1e9).real   # huge gap ratio: a single cluster
    assert len(spread) == 1 and spread[0].count == 8
    np.testing.assert_allclose(spread[0].eigenvalue, [-3 * a * 9.0, -3 * a * 0.25],
                               rtol=1e-8)
    np.testing.assert_allclose(spread[0].decay_constant_s,
                               [1 / (3 * a * 9.0), 1 / (3 * a * 0.25)], rtol=1e-8)


def test_zero_and_unstable_real_eigenvalues():
    s = summarize(np.array([[0.0 + 0j, 2.0 + 0j, -4.0 + 0j]]))
    by_value = {c.eigenvalue[0]: c for c in s.real}
    assert set(by_value) == {0.0, 2.0, -4.0}
    assert by_value[0.0].decay_constant_s == (np.inf, np.inf)
    assert by_value[2.0].decay_constant_s == (-0.5, -0.5)
    assert by_value[-4.0].decay_constant_s == (0.25, 0.25)
    assert [c.eigenvalue[0] for c in s.real] == [-4.0, 2.0, 0.0]


def test_step_is_scaled_to_the_state():
    x = np.array([[1e3, 1e-9], [0.0, 0.0]])
    lin = linearize(Oscillator(), 0.0, x, [1.0, 0.0, 1.0], [0.0])
    np.testing.assert_allclose(lin.step[0], [DEFAULT_EPS * 1e3, DEFAULT_EPS], rtol=1e-12)
    lin = linearize(Oscillator(), 0.0, x, [1.0, 0.0, 1.0], [0.0], scale=[1e-6, 1.0])
    np.testing.assert_allclose(lin.step[0], [DEFAULT_EPS * 1e3, DEFAULT_EPS * 1e-6],
                               rtol=1e-12)


def test_mode_is_held_fixed_while_differencing():
    model = Play()
    p = [5.0, 1.0]
    at_edge = np.array([[1.0]])
    engaged = linearize(model, 0.0, at_edge, p, None, [[1.0]])
    free = linearize(model, 0.0, at_edge, p, None, [[-1.0]])
    assert engaged.jacobian[0, 0, 0] == pytest.approx(-5.0, rel=1e-9)
    assert free.jacobian[0, 0, 0] == 0.0
    # without a sign the mode is read off the state (sigma >= 0 -> +1)
    inside = linearize(model, 0.0, [[0.5]], p)
    assert inside.sign[0, 0] == -1.0 and inside.jacobian[0, 0, 0] == 0.0
    np.testing.assert_array_equal(
        sign_from_state(model, np.zeros(3), np.array([[0.0, 1.0, 2.0]]),
                        np.array([[5.0] * 3, [1.0] * 3]), np.zeros((0, 3))),
        [[-1.0, 1.0, 1.0]])


def test_bad_shapes_are_reported():
    with pytest.raises(ValueError, match="expected 2 rows"):
        linearize(Oscillator(), 0.0, np.zeros((3, 1)), [1.0, 0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="p: expected shape"):
        linearize(Oscillator(), 0.0, np.zeros((2, 2)), np.ones((3, 3)), [0.0])
