"""Tests of the linearly implicit integrator (qfit.integrate.rodas, RODAS5P):
its checked tableau (and ROS34PW2's, a W-method the stepper also runs),
convergence orders of states and sensitivities from log-log slopes, dense
output, switches, sensitivities against a tight reference and finite
differences of whole integrations, Robertson against scipy's Radau, the
mass-matrix (index-1 DAE) form, and the messages on bad input."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fitkit import dead_zone_event_times, model_class
from qfit.errors import IntegrationError, ModelError
from qfit.integrate import IntegrationStatus, SampledControl, integrate, rodas, solve
from qfit.integrate.rkf45 import BatchRHS
from qfit.integrate.tableau import (RODAS5P, ROS34PW2, RosenbrockTableau, dae_residual,
                                    interpolant_weights, rosenbrock_residuals,
                                    w_order_residuals, w_tree_size)
from qfit.models.base import Model
from qfit.models.examples import BouncingBall, DeadZoneOscillator


def stiff_model(name: str):
    """A model class of tests/models/stiff.py."""
    return model_class("stiff", name)


def col(*values):
    return np.array(values, dtype=float)[:, None]


def slope(n, err):
    """-d log err / d log n of a least-squares line."""
    return -np.polyfit(np.log(n), np.log(err), 1)[0]


_F = Fraction
#: RODAS3 (Sandu et al. 1997): a Rosenbrock method of order 3 that needs the exact Jacobian
RODAS3 = RosenbrockTableau(
    name="RODAS3",
    A=((_F(0),) * 4, (_F(0),) * 4, (_F(1), _F(0), _F(0), _F(0)),
       (_F(3, 4), _F(-1, 4), _F(1, 2), _F(0))),
    Gamma=((_F(1, 2), _F(0), _F(0), _F(0)), (_F(1), _F(1, 2), _F(0), _F(0)),
           (_F(-1, 4), _F(-1, 4), _F(1, 2), _F(0)), (_F(1, 12), _F(1, 12), _F(-2, 3), _F(1, 2))),
    b=(_F(5, 6), _F(-1, 6), _F(-1, 6), _F(1, 2)),
    b_hat=(_F(3, 4), _F(-1, 4), _F(1, 2), _F(0)),
    order=3, order_low=2, w_method=False)


# -- the tableau ------------------------------------------------------------------------
def test_ros34pw2_is_a_w_method_of_order_3_stiffly_accurate_and_index_1():
    ROS34PW2.check()
    T = ROS34PW2
    res = dict(w_order_residuals(T.A, T.Gamma, T.b, 3))
    assert len(res) == 8 and max(abs(float(r)) for r in res.values()) < 1e-15
    # order 4 fails (some tree with 4 vertices)
    four = w_order_residuals(T.A, T.Gamma, T.b, 4)
    assert max(abs(float(r)) for _, r in four) > 1e-2
    assert abs(float(dae_residual(T.A, T.Gamma, T.b))) < 1e-15
    # stiffly accurate: b is the last row of A + Gamma
    assert all(abs(b - (a + g)) < 1e-15 for b, a, g in zip(T.b[:3], T.A[3], T.Gamma[3]))
    # the stepper's floats: y1 weights m = b Gamma^-1 reproduce b
    c = T.transformed()
    Gamma = np.array([[float(v) for v in row] for row in T.Gamma])
    np.testing.assert_allclose(c.m @ Gamma, [float(v) for v in T.b], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(c.alpha, [0, 2 * c.gamma, 0.73157995778885177, 1.0], rtol=1e-15)


def test_rodas5p_is_of_order_5_4_stiffly_accurate_with_a_dense_output_of_order_4():
    T = RODAS5P
    T.check()
    for weights, order in ((T.b, 5), (T.b_hat, 4)):
        res = rosenbrock_residuals(T.A, T.Gamma, weights, order + 1)
        assert max(abs(float(r)) for t, r in res if w_tree_size(t) <= order) < 1e-14
        assert max(abs(float(r)) for t, r in res if w_tree_size(t) == order + 1) > 1e-3
    # not a W-method: its order needs the exact Jacobian
    assert max(abs(float(r)) for _, r in w_order_residuals(T.A, T.Gamma, T.b, 3)) > 1e-3
    assert abs(float(dae_residual(T.A, T.Gamma, T.b))) < 1e-14
    s = T.stages
    assert all(abs(T.b[j] - T.A[-1][j] - T.Gamma[-1][j]) < 1e-15 for j in range(s))
    # the stepper's floats are the published ones: stage times c2..c5 and d1..d5
    c = rodas.COEFFICIENTS
    np.testing.assert_allclose(c.alpha, [0, 0.6358126895828704, 0.4095798393397535,
                                         0.9769306725060716, 0.4288403609558664, 1, 1, 1],
                               rtol=1e-14)
    np.testing.assert_allclose(c.gamma_sum[:5], [0.21193756319429014, -0.42387512638858027,
                                                 -0.3384627126235924, 1.8046452872882734,
                                                 2.325825639765069], rtol=1e-13)
    assert np.all(c.gamma_sum[5:] == 0) and np.all(c.alpha[5:] == 1)
    # the error estimate is the last stage's increment
    assert np.array_equal(c.m - c.m_hat, np.eye(s)[-1])
    # the dense output at 3/5 meets the order 4 conditions, not those of order 5
    theta = Fraction(3, 5)
    res = rosenbrock_residuals(T.A, T.Gamma, T.dense_weights(theta), 5, theta)
    assert max(abs(float(r)) for t, r in res if w_tree_size(t) <= 4) < 1e-13
    assert max(abs(float(r)) for t, r in res if w_tree_size(t) == 5) > 1e-4


def test_a_wrong_coefficient_fails_the_check():
    A = [list(r) for r in ROS34PW2.A]
    A[2][1] += Fraction(1, 10 ** 9)
    bad = dataclasses.replace(ROS34PW2, A=tuple(tuple(r) for r in A))
    with pytest.raises(ValueError, match="fails the order 3 conditions"):
        bad.check()
    with pytest.raises(ValueError, match="is of order 3, not 2"):
        dataclasses.replace(ROS34PW2, b_hat=ROS34PW2.b).check()


def test_rodas3_satisfies_only_the_classical_conditions():
    """An exact-Jacobian method: order 3 on trees of f alone, not as a W-method."""
    T = RODAS3
    assert all(r == 0 for _, r in rosenbrock_residuals(T.A, T.Gamma, T.b, 3))
    assert any(r != 0 for _, r in rosenbrock_residuals(T.A, T.Gamma, T.b, 4))
    assert any(r != 0 for _, r in w_order_residuals(T.A, T.Gamma, T.b, 3))
    # a W-method satisfies the classical ones too
    assert all(abs(r) < 1e-15 for _, r in rosenbrock_residuals(ROS34PW2.A, ROS34PW2.Gamma,
                                                                ROS34PW2.b, 3))


# -- fixed steps: orders of states and sensitivities ------------------------------------------
class TwoScalar(Model):
    """x' = -p x^2 (nonlinear), y' = -lam (y - sin t) + cos t (time-dependent):
    x = x0 / (1 + p x0 t), y = sin t + y0 e^(-lam t)."""

    states = ("x", "y")
    params = ("p", "lam")
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        return [-p[0] * x[0] ** 2, -p[1] * (x[1] - np.sin(t)) + np.cos(t)]

    def output(self, t, x, p, u):
        return [x[0]]

    @staticmethod
    def exact(t, x0, y0, p, lam):
        """(x, G_x (2, 2), G_p (2, 2)) at t."""
        q = 1 + p * x0 * t
        e = np.exp(-lam * t)
        return (np.array([x0 / q, np.sin(t) + y0 * e]),
                np.array([[1 / q ** 2, 0], [0, e]]),
                np.array([[-x0 ** 2 * t / q ** 2, 0], [0, -t * y0 * e]]))


def fixed_steps(model, x0, p, t1, n, coefficients=rodas.COEFFICIENTS):
    """n steps of length t1/n with sensitivities (G_x, G_p), J by differences."""
    nx, N, npar = model.n_states, x0.shape[1], p.shape[0]
    nd = nx + npar
    E = np.zeros((npar, nd))
    E[np.arange(npar), nx + np.arange(npar)] = 1.0
    rhs = BatchRHS(model, None, p, E)
    cols, sign = np.arange(N), np.zeros((0, N))
    x, D = x0.copy(), np.zeros((nx, nd, N))
    D[np.arange(nx), np.arange(nx)] = 1.0
    t, h = np.zeros(N), np.full(N, t1 / n)
    for _ in range(n):
        k1, KD1 = rhs(cols, t, x, D, sign)
        jac, ft = rodas.jacobian_and_time_derivative(rhs, cols, t, x, k1, sign, np.full(N, t1))
        start = rodas.StepStart(cols, t, x, k1, D, KD1, sign, jac, ft)
        step = rodas.rodas_step(rhs, start, h, None, coefficients=coefficients)
        x, D = step.x, step.D
        t = t + h
    return x[:, 0], D[:, :nx, 0], D[:, nx:, 0]


def test_fixed_step_orders_of_states_and_sensitivities():
    """RODAS5P: order 5 for x.  Its directions need the derivative of J
    along them and their f_t (second differences): with them G_x and G_p are
    100x closer than without them at coarse steps and stay within 1e-6;
    without them they fall to order 2.  ROS34PW2 (a W-method) is of
    order 3 for all three without that term."""
    model, x0, y0, p, lam, t1 = TwoScalar(), 1.0, 0.5, 2.0, 3.0, 2.0
    xe, gxe, gpe = TwoScalar.exact(t1, x0, y0, p, lam)
    rodas5p = rodas.COEFFICIENTS
    runs = {"RODAS5P": (rodas5p, np.array([20, 40, 80, 160])),
            "RODAS5P without": (rodas5p._replace(w_method=True), np.array([20, 40, 80, 160])),
            "ROS34PW2": (ROS34PW2.transformed(), np.array([40, 80, 160, 320]))}
    errors = {}
    for name, (coefficients, n) in runs.items():
        errors[name] = np.array([
            [np.abs(a - b).max() for a, b in zip(
                fixed_steps(model, col(x0, y0), col(p, lam), t1, int(k), coefficients),
                (xe, gxe, gpe))]
            for k in n])
    n = runs["RODAS5P"][1]
    with_term, without = errors["RODAS5P"], errors["RODAS5P without"]
    assert 4.6 < slope(n, with_term[:, 0]) < 5.4
    assert np.all(with_term[:, 1:] < 1e-6)
    assert np.all(with_term[0, 1:] * 50 < without[0, 1:])
    for j in (1, 2):
        assert 1.8 < slope(n, without[:, j]) < 2.3
    n = runs["ROS34PW2"][1]
    for j, what in enumerate(("x", "G_x", "G_p")):
        assert 2.8 < slope(n, errors["ROS34PW2"][:, j]) < 3.3, what


# -- adaptive steps ------------------------------------------------------------------------------
def test_tolerance_sweep_error_per_step_follows_order_5():
    model, x0, y0, p, lam, t1 = TwoScalar(), 1.0, 0.5, 2.0, 3.0, 2.0
    xe = TwoScalar.exact(t1, x0, y0, p, lam)[0]
    steps, errs = [], []
    for tol in (1e-5, 1e-6, 1e-7, 1e-8):
        sol = integrate(model, [0.0], [t1], col(x0, y0), col(p, lam), rtol=tol, atol=tol,
                        method="rodas")
        assert sol.steps_by_method == {"rkf45": 0, "rodas": sol.n_steps}
        steps.append(sol.n_steps)
        errs.append(np.abs(sol.x_end[:, 0] - xe).max())
    assert 4.0 < slope(np.array(steps), np.array(errs)) < 6.0


def test_dense_output_is_the_methods_continuous_extension_of_order_4():
    """The quartic (4.57) through (y0, h k_start, y1, h k_end, x35) of a
    RODAS5P step (the method's own quartic y(theta)): between the ends of
    one step from the exact start its error is O(h^5)."""
    model = TwoScalar()
    rhs = BatchRHS(model, None, col(2.0, 3.0), None)
    cols, sign = np.arange(1), np.zeros((0, 1))
    x0, t0 = col(1.0, 0.5), np.zeros(1)
    tau = np.linspace(0.1, 0.9, 9)
    w = interpolant_weights(tau)
    errs = []
    hs = np.array([0.2, 0.1, 0.05, 0.025])
    for h in hs:
        k1, _ = rhs(cols, t0, x0, None, sign)
        jac, ft = rodas.jacobian_and_time_derivative(rhs, cols, t0, x0, k1, sign, np.ones(1))
        start = rodas.StepStart(cols, t0, x0, k1, None, None, sign, jac, ft)
        step = rodas.rodas_step(rhs, start, np.full(1, h), None)
        quartic = w.T @ np.array([x0[:, 0], h * step.k_start[:, 0], step.x[:, 0],
                                  h * step.k_end[:, 0], step.x35[:, 0]])
        exact = np.array([TwoScalar.exact(theta * h, 1.0, 0.5, 2.0, 3.0)[0] for theta in tau])
        errs.append(np.abs(quartic - exact).max())
    assert 4.5 < slope(1 / hs, np.array(errs)) < 6.2


def test_dense_output_and_sensitivities_between_steps():
    model, x0, y0, p, lam = TwoScalar(), 1.0, 0.5, 2.0, 3.0
    sol = integrate(model, [0.0], [2.0], col(x0, y0), col(p, lam), rtol=1e-9, atol=1e-9,
                    method="rodas", sensitivities=True)
    tq = np.linspace(0.0, 2.0, 37)
    x, gx, gp = sol.states(tq, np.zeros(tq.size, int))
    for k, t in enumerate(tq):
        xe, gxe, gpe = TwoScalar.exact(t, x0, y0, p, lam)
        np.testing.assert_allclose(x[:, k], xe, atol=2e-8)
        np.testing.assert_allclose(gx[:, :, k], gxe, atol=5e-7)
        np.testing.assert_allclose(gp[:, :, k], gpe, atol=5e-7)


def central_fd(model, t1, x0, p, tol, eps, method="rodas"):
    def end(xx, pp):
        return integrate(model, [0.0], [t1], xx, pp, rtol=tol, atol=tol,
                         method=method).x_end[:, 0]
    unit = np.eye
    gx = np.column_stack([(end(x0 + eps * unit(len(x0))[:, [i]], p)
                           - end(x0 - eps * unit(len(x0))[:, [i]], p)) / (2 * eps)
                          for i in range(len(x0))])
    gp = np.column_stack([(end(x0, p + eps * p[i, 0] * unit(len(p))[:, [i]])
                           - end(x0, p - eps * p[i, 0] * unit(len(p))[:, [i]]))
                          / (2 * eps * p[i, 0]) for i in range(len(p))])
    return gx, gp


@pytest.mark.parametrize("name,t1,x0,p", [
    ("StiffLinear", 3e-3, col(1.0, 0.2, -0.3), col(2e3, 300.0)),    # stiff, time-dependent
    ("Robertson", 1.0, col(0.99, 0.005, 0.005), col(0.04, 3e7, 1e4)),  # stiff, nonlinear
])
def test_stiff_sensitivities_match_finite_differences(name, t1, x0, p):
    """(Robertson's state stays positive for every perturbed start: y2 < 0
    blows up.)"""
    model = stiff_model(name)()
    sol = integrate(model, [0.0], [t1], x0, p, rtol=1e-8, atol=1e-10, method="rodas",
                    sensitivities=True)
    gx, gp = central_fd(model, t1, x0, p, 1e-9, 1e-4)
    assert np.linalg.norm(sol.Gx_end[:, :, 0] - gx) <= 1e-4 * np.linalg.norm(gx)
    # the parameter columns are compared scaled by p (Robertson's rates span 1e-2..1e7)
    scale = p[:, 0][None, :]
    assert np.linalg.norm((sol.Gp_end[:, :, 0] - gp) * scale) <= 1e-4 * np.linalg.norm(gp * scale)


@pytest.mark.slow
def test_stiff_sensitivities_with_switches_against_a_tight_reference():
    """A stiff spring (lambda 1e3, 1e4) behind a play with switches, forced
    in t: G_x and G_p within 1e-6 of RKF4(5) at rtol 1e-12.  The second
    differences of the directions' extra terms amplify rounding; with the
    step's own direction steps and a forward difference they were 1e-4 ..
    2e-3 off here."""
    model = stiff_model("StiffPlay")()
    p = np.array([[40.0, 40.0], [0.05, 0.05], [0.3, 0.3], [1e3, 1e4], [2.0, 2.0]])
    x0 = np.array([[0.8, 1.2], [0.0, 0.0], [0.0, 0.0]])
    t1 = np.full(2, 3.0)
    ref = integrate(model, np.zeros(2), t1, x0, p, rtol=1e-12, atol=1e-13, sensitivities=True,
                    max_steps=10 ** 6)
    assert len(ref.events) >= 8
    for rtol in (1e-7, 1e-9):
        sol = integrate(model, np.zeros(2), t1, x0, p, rtol=rtol, atol=rtol * 1e-2,
                        sensitivities=True, method="rodas")
        for k in range(2):
            for G, R in ((sol.Gx_end, ref.Gx_end), (sol.Gp_end, ref.Gp_end)):
                assert np.abs(G[..., k] - R[..., k]).max() < 1e-6 * np.abs(R[..., k]).max()


@pytest.mark.parametrize("model,t1,x0,p", [
    (DeadZoneOscillator(), 2.5, col(0.0, 1.0), col(4.0, 0.1, 0.2)),   # switches, no jump
    (BouncingBall(), 2.0, col(1.0, 0.3), col(9.81, 0.8)),              # state jumps
])
def test_sensitivities_across_switches_match_finite_differences(model, t1, x0, p):
    sol = integrate(model, [0.0], [t1], x0, p, rtol=1e-8, atol=1e-8, method="rodas",
                    sensitivities=True)
    assert len(sol.events) >= 2 and sol.steps_by_method["rkf45"] == 0
    gx, gp = central_fd(model, t1, x0, p, 1e-9, 1e-3)
    assert np.linalg.norm(sol.Gx_end[:, :, 0] - gx) <= 1e-4 * np.linalg.norm(gx)
    assert np.linalg.norm(sol.Gp_end[:, :, 0] - gp) <= 1e-4 * np.linalg.norm(gp)


def test_switch_times_as_with_rkf45():
    """Dead zone: the analytic event times (as in test_integrate) to the tolerance."""
    k, c, d, v0 = 4.0, 0.1, 0.2, 1.0
    sol = integrate(DeadZoneOscillator(), [0.0], [4.0], col(0.0, v0), col(k, c, d),
                    rtol=1e-10, atol=1e-10, method="rodas")
    te1, te2, te3 = dead_zone_event_times(k, c, d, v0)
    events = sol.events[:3]
    np.testing.assert_allclose([t for _, t, _ in events], [te1, te2, te3], rtol=1e-8)
    assert [j for _, _, j in events] == [0, 0, 1]


class DrivenStiff(Model):
    """c' = -k (c - u): follows a sampled input with time constant 1/k."""

    states = ("c",)
    params = ("k",)
    controls = ("u",)
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        return [-p[0] * (x[0] - u[0])]

    def output(self, t, x, p, u):
        return [x[0]]


def test_sampled_controls_with_kinks_as_with_rkf45():
    """Steps end at the samples; f_t is the slope after the kink."""
    values = np.array([0.0, 1.0, -0.5, 0.3, 0.3, 2.0, 1.0, 0.0, 0.5, -1.0, 0.0])
    control = SampledControl([(values, 0.2)])
    p = np.array([[1e3, 50.0]])
    args = (DrivenStiff(), [0.0, 0.0], [2.0, 2.0], np.zeros((1, 2)), p)
    ref = integrate(*args, control=control, rtol=1e-11, atol=1e-11, sensitivities=True)
    sol = integrate(*args, control=control, rtol=1e-7, atol=1e-9, sensitivities=True,
                    method="rodas")
    np.testing.assert_allclose(sol.x_end, ref.x_end, atol=1e-7)
    np.testing.assert_allclose(sol.Gp_end, ref.Gp_end, rtol=3e-5, atol=1e-9)
    tq = np.linspace(0.05, 1.95, 20)
    np.testing.assert_allclose(sol.states(tq, np.zeros(20, int), sensitivities=False),
                               ref.states(tq, np.zeros(20, int), sensitivities=False), atol=3e-7)


# -- stiff problems ----------------------------------------------------------------------------
def robertson_reference(p, t1):
    k1, k2, k3 = p

    def f(t, y):
        a, b, c = k1 * y[0], k3 * y[1] * y[2], k2 * y[1] ** 2
        return [-a + b, a - b - c, c]

    def jac(t, y):
        return [[-k1, k3 * y[2], k3 * y[1]],
                [k1, -k3 * y[2] - 2 * k2 * y[1], -k3 * y[1]], [0, 2 * k2 * y[1], 0]]
    return solve_ivp(f, (0, t1), [1.0, 0.0, 0.0], method="Radau", rtol=1e-12, atol=1e-16,
                     jac=jac).y[:, -1]


def test_robertson_against_radau():
    """Batched over three sets of rate constants, to t = 1e5, with J by
    differences and from the model's jacobian()."""
    P = np.array([[0.04, 3e7, 1e4], [0.05, 2e7, 1e4], [0.04, 3e7, 2e4]]).T
    t1 = 1e5
    refs = [robertson_reference(P[:, j], t1) for j in range(3)]
    for name in ("Robertson", "RobertsonWithJacobian"):
        sol = integrate(stiff_model(name)(), np.zeros(3), np.full(3, t1),
                        np.tile(col(1.0, 0.0, 0.0), 3), P, rtol=1e-7, atol=1e-12, method="rodas")
        for j in range(3):
            np.testing.assert_allclose(sol.x_end[:, j], refs[j], rtol=2e-6)
        assert sol.steps_by_method["rodas"] < 3 * 1500


def test_a_small_state_is_differenced_relative_to_its_own_size():
    """Robertson at y2 = 3.6e-5: the difference Jacobian's columns within
    1e-6 of the analytic one when the step is FD_STEP (|x| + atol/rtol);
    with the floor 1 (a step of 1.5e-8, 4e-4 of y2) the y2 column is 2e-4
    off, too far for a method that needs J itself."""
    model = stiff_model("RobertsonWithJacobian")()
    x, p = col(0.98, 3.6e-5, 0.02), col(0.04, 3e7, 1e4)
    exact = np.array(model.jacobian(0.0, x[:, 0], p[:, 0], None))
    errors = {}
    for floor in (solve.state_floor(3, 1e-6, 1e-10), 1.0):
        rhs = BatchRHS(stiff_model("Robertson")(), None, p, None)
        rhs.state_floor = floor
        cols, sign, t = np.arange(1), np.zeros((0, 1)), np.zeros(1)
        f, _ = rhs(cols, t, x, None, sign)
        jac, _ = rodas.jacobian_and_time_derivative(rhs, cols, t, x, f, sign, np.ones(1))
        errors[float(np.max(floor))] = np.abs(jac[:, 1, 0] - exact[:, 1]).max() / np.abs(
            exact[:, 1]).max()
    assert errors[1e-4] < 1e-6 < 2e-5 < errors[1.0]
    np.testing.assert_allclose(solve.state_floor(2, 1e-6, np.array([1e-8, 1e-3])).ravel(),
                               [1e-2, 1.0])


def test_mass_matrix_index_1_dae():
    """x' = -x + z, 0 = z + a x from consistent values: x = e^(-(1+a) t)."""
    model = stiff_model("LinearDAE")()
    a = np.array([0.5, 2.0])
    sol = integrate(model, np.zeros(2), np.full(2, 2.0), np.array([[1.0, 1.0], -a]), a[None],
                    rtol=1e-8, atol=1e-10, method="rodas", sensitivities=True)
    xe = np.exp(-(1 + a) * 2.0)
    np.testing.assert_allclose(sol.x_end, [xe, -a * xe], rtol=1e-6)
    # d x / d a = -t x
    np.testing.assert_allclose(sol.Gp_end[0, 0], -2.0 * xe, rtol=1e-5)
    # between the steps: x cubic, the algebraic z linear (its "slope" rows are g)
    tq = np.linspace(0.0, 2.0, 41)
    x = sol.states(np.tile(tq, 2), np.repeat([0, 1], tq.size), sensitivities=False)
    exact = np.exp(-np.outer(1 + a, tq)).reshape(-1)
    np.testing.assert_allclose(x[0], exact, rtol=1e-6)
    np.testing.assert_allclose(x[1], -np.repeat(a, tq.size) * exact, atol=1e-3)


def test_algebraic_states_need_the_implicit_method():
    model = stiff_model("LinearDAE")()
    args = ([0.0], [1.0], col(1.0, -0.5), col(0.5))
    with pytest.raises(ModelError, match=r"model LinearDAE has algebraic states \(z, "
                       r"mass_diagonal 0.0\): integrate it with the implicit method"):
        integrate(model, *args)
    sol = integrate(model, *args, method="auto")
    assert sol.steps_by_method["rkf45"] == 0 and sol.steps_by_method["rodas"] > 0


# -- bad input --------------------------------------------------------------------------------
def test_singular_iteration_matrix_names_model_time_and_trajectory():
    model = stiff_model("SingularDAE")()
    with pytest.raises(IntegrationError) as info:
        integrate(model, np.zeros(2), np.ones(2), np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]),
                  np.ones((1, 2)), method="rodas")
    msg = str(info.value)
    assert info.value.status is IntegrationStatus.SINGULAR_MATRIX
    assert msg.startswith("trajectory 0 at t = 0: the iteration matrix M/(h gamma) - J of "
                          "the implicit method is singular at step size")
    assert ("the algebraic equations (the rows of z1, z2) have a singular Jacobian with "
            "respect to the algebraic states z1, z2, so the DAE is not of index 1 here") in msg
    assert "states x = 1, z1 = 0, z2 = 1" in msg


def test_wrong_shape_of_a_user_jacobian():
    model = stiff_model("WrongJacobian")()
    with pytest.raises(IntegrationError) as info:
        integrate(model, [0.0, 0.0], [1.0, 1.0], np.zeros((3, 2)), np.full((2, 2), 10.0),
                  method="rodas")
    msg = str(info.value)
    assert info.value.status is IntegrationStatus.BAD_JACOBIAN
    assert msg.startswith("trajectory 0 at t = 0: model WrongJacobian: jacobian() returned "
                          "shape (3, 3), expected (3, 3, 2) (d rhs_i / d x_j, one 3x3 matrix "
                          "per trajectory); ")
    assert "stiff.py" in msg and "in WrongJacobian.jacobian" in msg and "states x1 = 0" in msg


def test_a_user_jacobian_that_is_not_finite():
    model = stiff_model("NaNJacobian")()
    p = np.array([[10.0, 20.0], [10.0, 20.0]])
    with pytest.raises(IntegrationError) as info:
        integrate(model, [0.0, 0.0], [1.0, 1.0], np.zeros((3, 2)), p, method="rodas")
    msg = str(info.value)
    assert msg.startswith("trajectory 0 at t = 0: model NaNJacobian: jacobian() returned "
                          "values that are not finite (d x2'/d x1); ")
    assert "parameters lam = 10, mu = 10" in msg


def test_unknown_method():
    with pytest.raises(ValueError, match="method must be one of rkf45, rodas, auto, got 'bdf'"):
        integrate(TwoScalar(), [0.0], [1.0], col(1.0, 0.0), col(1.0, 1.0), method="bdf")
