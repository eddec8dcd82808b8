"""Tests of qfit.integrate: order, accuracy, dense output, batching,
switches and jumps, sensitivities, controls and the error classes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fitkit import dead_zone_event_times
from qfit.errors import IntegrationError, ModelError
from qfit.integrate import IntegrationStatus, SampledControl, integrate
from qfit.integrate.rkf45 import BatchRHS, rk_step
from qfit.integrate.switches import brent_roots
from qfit.integrate.working import PARK_AGE, PARK_FRACTION, EndValues, WorkingSet
from qfit.models.base import Model
from qfit.models.examples import BouncingBall, DeadZoneOscillator, SwitchedChain


# -- models used only here -----------------------------------------------------

class Oscillator(Model):
    """x'' = -w^2 x: x = cos(w t), v = -w sin(w t) from (1, 0)."""
    states = ("x", "v")
    params = ("w",)
    outputs = ("x",)

    def rhs(self, t, x, p, u):
        return [x[1], -p[0] ** 2 * x[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class Logistic(Model):
    """c' = r c (1 - c): c(t) = 1 / (1 + (1/c0 - 1) exp(-r t))."""
    states = ("c",)
    params = ("r",)
    outputs = ("c",)

    def rhs(self, t, x, p, u):
        return [p[0] * x[0] * (1 - x[0])]

    def output(self, t, x, p, u):
        return [x[0]]


class VanDerPol(Model):
    states = ("x", "y")
    params = ("mu",)
    outputs = ("x",)

    def rhs(self, t, x, p, u):
        return [x[1], p[0] * (1 - x[0] ** 2) * x[1] - x[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class Driven(Model):
    """x' = u(t)."""
    states = ("x",)
    controls = ("u",)
    outputs = ("x",)

    def rhs(self, t, x, p, u):
        return [u[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class SlidingMode(Model):
    """x' = -sign: at x = 0 both modes push back (inconsistent switch)."""
    states = ("x",)
    outputs = ("x",)
    switches = ("zero",)

    def rhs(self, t, x, p, u, sign):
        return [-sign[0]]

    def output(self, t, x, p, u, sign):
        return [x[0]]

    def switch(self, t, x, p, u):
        return [x[0]]


class Tangential(Model):
    """x = (t - 1/2)^3 crosses zero with vanishing derivative."""
    states = ("x", "s")
    outputs = ("x",)
    switches = ("zero",)

    def rhs(self, t, x, p, u, sign):
        return [3 * (x[1] - 0.5) ** 2, np.ones_like(x[1])]

    def output(self, t, x, p, u, sign):
        return [x[0]]

    def switch(self, t, x, p, u):
        return [x[0]]


class Chatter(Model):
    """x' = -1 and x is reset to 1e-8 at every zero: unbounded switching."""
    states = ("x",)
    outputs = ("x",)
    switches = ("zero",)

    def rhs(self, t, x, p, u, sign):
        return [-np.ones_like(x[0])]

    def output(self, t, x, p, u, sign):
        return [x[0]]

    def switch(self, t, x, p, u):
        return [x[0]]

    def jump(self, index, t, x, p, u, sign):
        return [np.full_like(x[0], 1e-8)]


def col(*values):
    return np.array(values, dtype=float).reshape(-1, 1)


# -- order and accuracy --------------------------------------------------------

def fixed_step_error(n_steps):
    model = Oscillator()
    rhs = BatchRHS(model, None, col(1.0), None)
    cols = np.array([0])
    t, x = np.zeros(1), col(1.0, 0.0)
    h = np.full(1, 2.0 / n_steps)
    k1, _ = rhs(cols, t, x, None, None)
    for _ in range(n_steps):
        x, _, _, _, _ = rk_step(rhs, cols, t, h, x, k1, None, None, None)
        t = t + h
        k1, _ = rhs(cols, t, x, None, None)
    return abs(x[0, 0] - np.cos(2.0))


def test_global_order_from_log_log_slope():
    ns = np.array([8, 16, 32, 64])
    errors = np.array([fixed_step_error(n) for n in ns])
    slope = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert slope >= 4.5


@pytest.mark.parametrize("tol", [1e-6, 1e-9, 1e-12])
def test_accuracy_against_analytic_solutions(tol):
    sol = integrate(Logistic(), [0.0], [5.0], col(0.1), col(1.3), rtol=tol, atol=tol)
    exact = 1 / (1 + 9 * np.exp(-1.3 * 5))
    assert abs(sol.x_end[0, 0] - exact) <= 50 * tol
    sol = integrate(Oscillator(), [0.0], [3.0], col(1.0, 0.0), col(2.0), rtol=tol, atol=tol)
    assert abs(sol.x_end[0, 0] - np.cos(6.0)) <= 50 * tol
    assert abs(sol.x_end[1, 0] + 2 * np.sin(6.0)) <= 100 * tol


def test_dense_output_between_steps():
    tol = 1e-10
    sol = integrate(Oscillator(), [0.0], [3.0], col(1.0, 0.0), col(2.0), rtol=tol, atol=tol)
    t = np.linspace(0, 3, 1001)
    x = sol.states(t, np.zeros(t.size, int))
    np.testing.assert_allclose(x[0], np.cos(2 * t), atol=100 * tol)
    np.testing.assert_allclose(x[1], -2 * np.sin(2 * t), atol=200 * tol)
    assert sol.n_steps < 200  # the points came from interpolation, not steps


def test_agrees_with_scipy_dop853_on_van_der_pol():
    sol = integrate(VanDerPol(), [0.0], [6.0], col(2.0, 0.0), col(1.5), rtol=1e-11, atol=1e-11)
    ref = solve_ivp(lambda t, y: [y[1], 1.5 * (1 - y[0] ** 2) * y[1] - y[0]], (0, 6), [2.0, 0.0],
                    method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    np.testing.assert_allclose(sol.x_end[:, 0], ref.y[:, -1], atol=1e-8)
    t = np.linspace(0, 6, 50)
    np.testing.assert_allclose(sol.states(t, np.zeros(50, int)), ref.sol(t), atol=1e-8)


# -- batching --------------------------------------------------------------------

def dead_zone_batch(n):
    rng = np.random.default_rng(3)
    t0 = rng.uniform(0, 1, n)
    t1 = t0 + rng.uniform(2, 4, n)
    x0 = np.vstack([rng.uniform(-0.1, 0.1, n), rng.uniform(0.8, 1.5, n)])
    p = np.vstack([rng.uniform(3, 5, n), rng.uniform(0.05, 0.2, n), rng.uniform(0.1, 0.3, n)])
    return t0, t1, x0, p


def test_batch_equals_single_runs():
    t0, t1, x0, p = dead_zone_batch(5)
    model = DeadZoneOscillator()
    batch = integrate(model, t0, t1, x0, p, sensitivities=True, sens_params=[0, 2])
    tq = (t0 + t1) / 2
    xq, gxq, gpq = batch.states(tq, np.arange(5))
    for i in range(5):
        one = integrate(model, t0[i:i + 1], t1[i:i + 1], x0[:, i:i + 1], p[:, i:i + 1],
                        sensitivities=True, sens_params=[0, 2])
        np.testing.assert_allclose(batch.x_end[:, i], one.x_end[:, 0], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(batch.Gx_end[:, :, i], one.Gx_end[:, :, 0], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(batch.Gp_end[:, :, i], one.Gp_end[:, :, 0], rtol=1e-13, atol=1e-13)
        assert [(tt, j) for k, tt, j in batch.events if k == i] == [(tt, j) for _, tt, j in one.events]
        x1, gx1, gp1 = one.states(tq[i:i + 1], [0])
        np.testing.assert_allclose(xq[:, i], x1[:, 0], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(gpq[:, :, i], gp1[:, :, 0], rtol=1e-13, atol=1e-13)
    assert batch.Gp_end.shape == (2, 2, 5)


# -- switches and jumps ----------------------------------------------------------

def test_bouncing_ball_event_times():
    g, e, h0 = 9.81, 0.8, 1.0
    sol = integrate(BouncingBall(), [0.0], [3.0], col(h0, 0.0), col(g, e), rtol=1e-12, atol=1e-12)
    t_fall = np.sqrt(2 * h0 / g)
    expected = [t_fall, t_fall + 2 * e * t_fall, t_fall + 2 * e * t_fall + 2 * e * e * t_fall]
    times = [t for _, t, _ in sol.events][:3]
    np.testing.assert_allclose(times, expected, rtol=1e-9)
    # right after the first bounce the velocity is reversed and damped
    x = sol.states(np.array([expected[0]]), [0])
    np.testing.assert_allclose(x[1, 0], e * g * t_fall, rtol=1e-9)


def test_dead_zone_event_times_and_modes():
    k, c, d, v0 = 4.0, 0.1, 0.2, 1.0
    sol = integrate(DeadZoneOscillator(), [0.0], [4.0], col(0.0, v0), col(k, c, d),
                    rtol=1e-12, atol=1e-12)
    te1, te2, te3 = dead_zone_event_times(k, c, d, v0)
    events = sol.events[:3]
    np.testing.assert_allclose([t for _, t, _ in events], [te1, te2, te3], rtol=1e-9)
    assert [j for _, _, j in events] == [0, 0, 1]
    # at the switch time exactly the post-switch piece applies: spring engaged
    y = sol.outputs(np.array([te1 + 1e-3]), [0])
    assert y[1, 0] > 0


def test_initial_mode_given_and_default():
    model = DeadZoneOscillator()
    sol = integrate(model, [0.0], [0.1], col(0.5, 0.0), col(4, 0.1, 0.2))
    np.testing.assert_array_equal(sol.sign_end[:, 0], [1, 1])
    # with the spring mode switched off by sign0 the mass stays put
    sol = integrate(model, [0.0], [0.1], col(0.5, 0.0), col(4, 0.1, 0.2), sign0=col(-1, 1))
    assert sol.x_end[0, 0] == 0.5


# -- sensitivities ---------------------------------------------------------------

def central_fd(model, t1, x0, p, tol=1e-12, eps=1e-6):
    def end(xx, pp):
        return integrate(model, [0.0], [t1], xx, pp, rtol=tol, atol=tol).x_end[:, 0]
    gx = np.column_stack([(end(x0 + eps * np.eye(len(x0))[:, [i]], p)
                           - end(x0 - eps * np.eye(len(x0))[:, [i]], p)) / (2 * eps)
                          for i in range(len(x0))])
    gp = np.column_stack([(end(x0, p + eps * np.eye(len(p))[:, [i]])
                           - end(x0, p - eps * np.eye(len(p))[:, [i]])) / (2 * eps)
                          for i in range(len(p))])
    return gx, gp


@pytest.mark.parametrize("model,t1,x0,p", [
    (DeadZoneOscillator(), 5.0, col(0.0, 1.0), col(4.0, 0.1, 0.2)),   # switches, no jump
    (BouncingBall(), 2.0, col(1.0, 0.3), col(9.81, 0.8)),              # state jumps
    (VanDerPol(), 3.0, col(1.0, 0.5), col(1.2)),                       # smooth, nonlinear
])
def test_sensitivities_match_finite_differences_of_resimulations(model, t1, x0, p):
    sol = integrate(model, [0.0], [t1], x0, p, rtol=1e-12, atol=1e-12, sensitivities=True)
    gx, gp = central_fd(model, t1, x0, p)
    assert np.linalg.norm(sol.Gx_end[:, :, 0] - gx) <= 1e-5 * np.linalg.norm(gx)
    assert np.linalg.norm(sol.Gp_end[:, :, 0] - gp) <= 1e-5 * np.linalg.norm(gp)
    assert sol.events or isinstance(model, VanDerPol)


def test_parameter_subset_and_output_sensitivities():
    model = DeadZoneOscillator()
    x0, p = col(0.0, 1.0), col(4.0, 0.1, 0.2)
    sol = integrate(model, [0.0], [3.0], x0, p, rtol=1e-12, atol=1e-12, sensitivities=True,
                    sens_params=[0, 2])
    assert sol.Gp_end.shape == (2, 2, 1)
    t = np.array([0.7, 1.5, 2.9])
    traj = np.zeros(3, int)
    y, hx, hp, dydt = sol.outputs(t, traj, sensitivities=True, time_derivative=True)
    eps = 1e-6

    def outputs_at(xx, pp):
        return integrate(model, [0.0], [3.0], xx, pp, rtol=1e-12, atol=1e-12).outputs(t, traj)
    for k, i in enumerate([0, 2]):
        dp = eps * np.eye(3)[:, [i]]
        fd = (outputs_at(x0, p + dp) - outputs_at(x0, p - dp)) / (2 * eps)
        np.testing.assert_allclose(hp[:, k, :], fd, rtol=1e-5, atol=1e-6)
    dx = eps * np.eye(2)[:, [1]]
    fd = (outputs_at(x0 + dx, p) - outputs_at(x0 - dx, p)) / (2 * eps)
    np.testing.assert_allclose(hx[:, 1, :], fd, rtol=1e-5, atol=1e-6)
    x = sol.states(t, traj, sensitivities=False)
    np.testing.assert_allclose(dydt[0], x[1], rtol=1e-7)


# -- controls ----------------------------------------------------------------------

def test_sampled_control_interpolates_and_holds():
    control = SampledControl([(np.array([0.0, 2.0, 1.0]), 0.5), (np.array([3.0]), 1.0)])
    u = control(np.array([-1.0, 0.25, 0.5, 0.75, 2.0]))
    np.testing.assert_allclose(u[0], [0.0, 1.0, 2.0, 1.5, 1.0])
    np.testing.assert_allclose(u[1], 3.0)


def test_integrating_a_sampled_control():
    control = SampledControl([(np.array([0.0, 2.0, 1.0]), 0.5)])
    sol = integrate(Driven(), [0.0], [2.0], col(0.0), np.zeros((0, 1)), control=control)
    # area under the piecewise linear input, held at 1 after t = 1
    np.testing.assert_allclose(sol.x_end[0, 0], 0.5 + 0.75 + 1.0, rtol=1e-7)


def test_model_with_controls_needs_a_control():
    with pytest.raises(ModelError, match="has controls u but no control input"):
        integrate(Driven(), [0.0], [1.0], col(0.0), np.zeros((0, 1)))


# -- errors ------------------------------------------------------------------------

def test_step_underflow_names_trajectory_and_time():
    with pytest.raises(IntegrationError) as info:
        integrate(Logistic(), [0.0, 0.0], [1.0, 1.0], np.array([[0.1, 0.1]]),
                  np.array([[1.0, 300.0]]), rtol=1e-10, atol=1e-10, h_min=0.05)
    err = info.value
    assert err.status is IntegrationStatus.STEP_UNDERFLOW
    assert err.trajectory == 1
    assert str(err).startswith("trajectory 1 at t = 0: local error exceeds the tolerance")
    assert "h_min = 0.05" in str(err)


def test_max_steps():
    with pytest.raises(IntegrationError) as info:
        integrate(Oscillator(), [0.0], [10.0], col(1.0, 0.0), col(3.0), max_steps=5)
    assert info.value.status is IntegrationStatus.MAX_STEPS
    assert "trajectory 0 at t = " in str(info.value)
    assert "more than max_steps = 5 steps" in str(info.value)


def test_inconsistent_switch():
    with pytest.raises(IntegrationError) as info:
        integrate(SlidingMode(), [0.0, 0.0], [0.5, 2.0], np.array([[1.0, 1.0]]), np.zeros((0, 2)))
    err = info.value
    assert err.status is IntegrationStatus.INCONSISTENT
    assert err.trajectory == 1 and abs(err.time - 1.0) < 1e-9
    assert "switch 'zero' is inconsistent" in str(err)


def test_vanishing_derivative():
    with pytest.raises(IntegrationError) as info:
        integrate(Tangential(), [0.0], [1.0], col(-0.125, 0.0), np.zeros((0, 1)),
                  rtol=1e-12, atol=1e-12)
    assert info.value.status is IntegrationStatus.VANISHING_DERIVATIVE
    assert "switch 'zero' is touched tangentially" in str(info.value)


def test_chattering_ends_with_an_error():
    with pytest.raises(IntegrationError) as info:
        integrate(Chatter(), [0.0], [1.0], col(0.5), np.zeros((0, 1)))
    assert info.value.status is IntegrationStatus.CHATTERING
    assert "switch 'zero' chatters" in str(info.value)
    assert abs(info.value.time - 0.5) < 1e-5


def test_zeno_ball_ends_with_an_error_not_a_hang():
    with pytest.raises(IntegrationError) as info:
        integrate(BouncingBall(), [0.0], [5.0], col(1.0, 0.0), col(9.81, 0.5))
    assert info.value.status in (IntegrationStatus.CHATTERING,
                                 IntegrationStatus.VANISHING_DERIVATIVE,
                                 IntegrationStatus.STEP_UNDERFLOW)


def test_brent_vectorized_roots():
    c = np.array([0.3, 1.7, 5.0])
    roots = brent_roots(lambda x, live: x[live] ** 2 - c[live], np.zeros(3), np.full(3, 2.0),
                        -c, 4 - c, np.full(3, 1e-15))
    np.testing.assert_allclose(roots[:2], np.sqrt(c[:2]), rtol=1e-14)
    assert roots[2] == 0.0  # no bracket: the left end


def test_six_state_chain_runs_with_switches():
    model = SwitchedChain()
    x0 = col(0.3, 0.0, -0.2, 0.5, 0.1, -0.3)
    sol = integrate(model, [0.0], [1.0], x0, col(100.0, 200.0, 0.5, 0.1), sensitivities=True)
    assert len(sol.events) >= 2
    assert sol.Gx_end.shape == (6, 6, 1) and sol.Gp_end.shape == (6, 4, 1)


@pytest.mark.parametrize("method", ["rkf45", "rodas"])
@pytest.mark.parametrize("sens", [False, True])
def test_parked_crossings_give_the_results_of_single_trajectories(sens, method):
    """Park-and-batch switch handling (crossing steps wait and are located in
    larger batches) leaves every trajectory bitwise as integrated alone,
    with either stepper."""
    model = SwitchedChain()
    n = 60
    rng = np.random.default_rng(3)
    x0 = rng.normal(scale=0.5, size=(6, n))
    p = np.tile(np.array([[100.0], [200.0], [0.5], [0.1]]), (1, n))
    t1 = rng.uniform(0.3, 1.0, n)
    sol = integrate(model, np.zeros(n), t1, x0, p, sensitivities=sens, method=method)
    assert len(sol.events) > 2 * n
    for j in (0, 7, 33, n - 1):
        one = integrate(model, np.zeros(1), t1[j:j + 1], x0[:, j:j + 1], p[:, j:j + 1],
                        sensitivities=sens, method=method)
        np.testing.assert_array_equal(sol.x_end[:, j], one.x_end[:, 0])
        assert [e[1:] for e in sol.events if e[0] == j] == [e[1:] for e in one.events]
        assert sol.steps_per_trajectory[j] == one.steps_per_trajectory[0]
        if sens:
            np.testing.assert_array_equal(sol.Gp_end[:, :, j], one.Gp_end[:, :, 0])


def _working_set(N=6, cols=(0, 2, 3, 5)):
    class NominalRHS:
        nd = 0
    columns = {name: None for name in WorkingSet.COLUMNS}
    for name in WorkingSet.COLUMNS:
        if name not in ("D", "KD1"):
            rows = (2,) if name in ("x", "k1", "sign", "side") else ()
            columns[name] = np.arange(float(np.prod(rows) * N)).reshape(rows + (N,)) + 0.5
    for name in ("attempts", "accepted", "parked", "burst"):
        columns[name] = np.zeros(N, dtype=np.int64)
    return WorkingSet(np.array(cols), columns, NominalRHS()), columns


def test_working_set_take_keep_and_retire_columns():
    ws, columns = _working_set()
    np.testing.assert_array_equal(ws.x, columns["x"][:, [0, 2, 3, 5]])
    part = ws.take(np.array([1, 3]))
    np.testing.assert_array_equal(part.cols, [2, 5])
    np.testing.assert_array_equal(part.t, [2.5, 5.5])
    part.x[:] = -1.0                      # a copy: the working set is unchanged
    assert ws.x.min() >= 0
    ws.accepted[:] = [4, 5, 6, 7]
    end = EndValues(np.zeros((2, 6)), np.zeros((2, 6)), None)
    ws.retire(np.array([False, True, False, True]), end)
    np.testing.assert_array_equal(ws.cols, [0, 3])
    np.testing.assert_array_equal(ws.t, [0.5, 3.5])
    np.testing.assert_array_equal(end.x[:, [2, 5]], columns["x"][:, [2, 5]])
    assert end.x[:, [0, 1, 3, 4]].max() == 0.0
    np.testing.assert_array_equal(end.accepted, [0, 0, 5, 0, 0, 7])


def test_working_set_parks_until_due():
    ws, _ = _working_set(N=10, cols=range(10))
    one = np.array([4])
    for _ in range(PARK_AGE - 1):         # one of ten waits PARK_AGE iterations
        ws.count_attempts()
        assert ws.park(one)
    ws.count_attempts()
    assert not ws.park(one)
    assert not ws.parked.any() and not ws.any_parked
    # a parked column repeats an attempt already counted
    np.testing.assert_array_equal(ws.attempts, [PARK_AGE] * 4 + [1] + [PARK_AGE] * 5)
    assert not ws.park(np.arange(int(PARK_FRACTION * 10)))   # enough crossings: due at once
    assert ws.park(np.array([1, 2]))
    ws.park(np.array([2]))                # column 1 no longer crosses: its mark is reset
    np.testing.assert_array_equal(np.flatnonzero(ws.parked), [2])
    assert ws.parked[2] == 2


def test_a_rhs_that_turns_nan_fails_at_once_as_not_finite():
    """NaN for t > 6: the start-step estimate and every step size are NaN
    there; the trajectory must stop with NOT_FINITE at t = 6 within a few
    attempts, not run into the step limit."""
    class NanLate(Model):
        states, params, controls, outputs = ("c",), ("k",), (), ("z_c",)

        def rhs(self, t, x, p, u):
            return [np.where(t > 6, np.nan, -p[0] * x[0])]

        def output(self, t, x, p, u):
            return [x[0]]

    for t0 in (6.0, 0.0):   # starting on the edge, and running into it
        with pytest.raises(IntegrationError) as info:
            integrate(NanLate(), np.array([t0]), np.array([8.0]), np.array([[1.0]]),
                      np.array([[0.5]]), max_steps=200)
        assert info.value.status is IntegrationStatus.NOT_FINITE
        assert info.value.time == pytest.approx(6.0, abs=1e-9)


def test_a_blow_up_fails_without_numpy_warnings():
    """x' = x^2 from x(0) = 1 blows up at t = 1: a clear IntegrationError and no
    RuntimeWarning from the integrator's arithmetic on the way there."""
    import warnings

    class BlowUp(Model):
        states, params, controls, outputs = ("x",), ("a",), (), ("z",)

        def rhs(self, t, x, p, u):
            return [p[0] * x[0] ** 2]

        def output(self, t, x, p, u):
            return [x[0]]

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(IntegrationError) as info:
            integrate(BlowUp(), np.array([0.0]), np.array([2.0]), np.array([[1.0]]),
                      np.array([[1.0]]))
    assert info.value.time == pytest.approx(1.0, abs=1e-3)
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == []
