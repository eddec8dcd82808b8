"""Algebraic states (index-1 DAEs): consistent starts by Newton's method,
integration in mass-matrix form by the linearly implicit method, total
sensitivities by the implicit function theorem, the clear errors, and a
fit of a DAE model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from qfit.errors import ModelError
from qfit.integrate import integrate
from qfit.integrate.dae import AlgebraicSystem, start_sensitivities
from qfit.models.algebraic import NEWTON_TOL, solve_algebraic
from qfit.integrate.status import IntegrationStatus, TrajectoryError
from qfit.models.registry import load_model

HERE = Path(__file__).parent


def model(name):
    return load_model(f"models/dae.py:{name}", HERE)


@pytest.fixture(scope="module")
def cubic():
    return model("CubicDecay")


@pytest.fixture(scope="module")
def pendulum():
    return model("Pendulum")


def pendulum_start(theta, omega=0.0, length=1.0):
    """Consistent states on the circle: q = L (sin, -cos), v = L omega (cos, sin)."""
    return np.array([length * np.sin(theta), -length * np.cos(theta),
                     length * omega * np.cos(theta), length * omega * np.sin(theta)])


# -- Newton's method -----------------------------------------------------------------

def test_newton_finds_the_root_of_a_nonlinear_constraint_for_every_column(cubic):
    rng = np.random.default_rng(1)
    n = 40
    x = rng.uniform(-3, 3, (1, n))
    p = np.vstack([np.full(n, 0.5), rng.uniform(0.5, 4, n)])
    t = np.zeros(n)
    solved = solve_algebraic(cubic, t, x, p, np.zeros((0, n)))
    assert solved.converged.all()
    np.testing.assert_allclose(solved.z[0], p[1] * x[0], rtol=10 * NEWTON_TOL, atol=1e-14)
    assert np.all(solved.g_norm < 1e-12)


def test_newton_marks_the_columns_it_cannot_solve_and_keeps_the_others():
    root = model("RootDecay")
    x = np.array([[4.0, -1.0, 0.25, -0.5]])
    solved = solve_algebraic(root, np.zeros(4), x, np.ones((1, 4)), np.zeros((0, 4)))
    assert solved.converged.tolist() == [True, False, True, False]
    np.testing.assert_allclose(solved.z[0, [0, 2]], [2.0, 0.5], rtol=1e-13)
    assert np.isnan(solved.z[0, [1, 3]]).all()
    assert set(solved.reasons) == {1, 3}


def test_start_sensitivities_are_the_implicit_function_theorems(cubic):
    x = np.array([[0.7, -1.3]])
    p = np.array([[0.5, 0.5], [2.0, 3.0]])
    t = np.zeros(2)
    z = solve_algebraic(cubic, t, x, p, np.zeros((0, 2))).z
    zx, zp = start_sensitivities(cubic, t, x, z, p, np.zeros((0, 2)), [0, 1])
    # z = a x: dz/dx = a, dz/dk = 0, dz/da = x
    np.testing.assert_allclose(zx[0, 0], p[1], rtol=1e-6)
    np.testing.assert_allclose(zp[0, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(zp[0, 1], x[0], rtol=1e-6)


def test_the_state_space_form_solves_z_for_code_that_sees_the_states_only(cubic, pendulum):
    x = np.array([[0.5, 2.0]])
    p = np.array([[0.8, 0.8], [2.0, 2.0]])
    u = np.zeros((0, 2))
    np.testing.assert_allclose(cubic.eval_rhs(np.zeros(2), x, p, u), -0.8 * x, rtol=1e-12)
    np.testing.assert_allclose(cubic.eval_output(np.zeros(2), x, p, u), [2 * x[0], x[0]],
                               rtol=1e-12)
    # the pendulum at rest at the bottom: the rod carries gravity
    y = pendulum_start(0.0)[:, None]
    tension = pendulum.eval_output(np.zeros(1), y, np.array([[0.0], [9.81]]), np.zeros((0, 1)))
    assert tension[1, 0] == pytest.approx(9.81, rel=1e-12)


# -- the clear errors --------------------------------------------------------------------

def test_rkf45_on_a_model_with_algebraic_states_is_an_error(cubic):
    with pytest.raises(ModelError) as info:
        integrate(cubic, [0.0], [1.0], [[1.0]], [[1.0], [2.0]], method="rkf45")
    assert str(info.value) == (
        "model CubicDecay has algebraic states (z): the explicit rkf45 cannot solve its "
        "constraint(); integrate it with the linearly implicit method (integrator = rodas "
        "or auto in the project, or --integrator rodas)")


def test_inconsistent_values_newton_cannot_fix_name_the_model_time_and_trajectory():
    root = model("RootDecay")
    with pytest.raises(TrajectoryError) as info:
        integrate(root, [0.0, 0.5, 0.5], [1.0, 1.0, 1.0], [[1.0, 4.0, -1.0]], [[1.0] * 3],
                  method="rodas")
    err = info.value
    assert err.status is IntegrationStatus.ALGEBRAIC_START
    assert (err.trajectory, err.time) == (2, 0.5)
    text = str(err)
    assert text.startswith(
        "trajectory 2 at t = 0.5: the algebraic states s of model RootDecay cannot be made "
        "consistent with the states: Newton's method on constraint() ")
    assert "algebraic_guess()" in text and "states x = -1" in text
    assert "(|g| = " in text and "at the last iterate, s = " in text
    assert err.named("shooting interval 3 of 3 (t = 0.5 .. 1)").args[0].startswith(
        "shooting interval 3 of 3 (t = 0.5 .. 1) at t = 0.5: the algebraic states s")


def test_auto_integrates_a_model_with_algebraic_states_by_the_implicit_method(cubic):
    sol = integrate(cubic, [0.0], [1.0], [[1.0]], [[0.7], [2.0]], method="auto")
    assert sol.steps_by_method["rodas"] == sol.n_steps > 0
    assert sol.method_per_trajectory == ["rodas"]
    assert sol.x_end[0, 0] == pytest.approx(math.exp(-0.7), rel=1e-6)


def test_the_command_line_names_the_integrator_to_use_for_algebraic_states(tmp_path):
    import shutil

    from fitkit import run_qfit

    shutil.copytree(HERE / "models", tmp_path / "models")
    (tmp_path / "p.qfp").write_text(PENDULUM.format(integrator="rkf45", c=0.1, grav=8.0))
    out = run_qfit("simulate", "p.qfp", cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.startswith("qfit: error: model Pendulum has algebraic states (lam): "
                                 "the explicit rkf45 cannot solve its constraint()")
    assert run_qfit("simulate", "p.qfp", "--integrator", "rodas", cwd=tmp_path).returncode == 0


def test_a_constraint_of_the_wrong_shape_is_a_model_error(cubic):
    wrong = model("WrongRows")
    with pytest.raises(ModelError) as info:
        integrate(wrong, [0.0], [1.0], [[1.0]], [[1.0], [2.0]], method="rodas")
    text = str(info.value)
    assert "constraint() returned 2 rows, expected 1 (one per algebraic state: z)" in text
    assert "dae.py" in text and "WrongRows.constraint" in text


# -- integration (the linearly implicit method) ------------------------------------------

def _cubic_run(cubic, sensitivities=False, **options):
    t1 = np.array([1.0, 2.0, 0.5])
    x0 = np.array([[1.0, -0.4, 2.0]])
    p = np.array([[0.7, 1.3, 0.2], [2.0, 0.5, 1.5]])
    sol = integrate(cubic, np.zeros(3), t1, x0, p, method="rodas", rtol=1e-9, atol=1e-9,
                    sensitivities=sensitivities, **options)
    return sol, t1, x0, p


def test_a_nonlinear_constraint_follows_its_analytic_solution(cubic):
    sol, t1, x0, p = _cubic_run(cubic)
    exact = x0[0] * np.exp(-p[0] * t1)
    np.testing.assert_allclose(sol.x_end[0], exact, rtol=1e-6)
    np.testing.assert_allclose(sol.z_end[0], p[1] * exact, rtol=1e-6)
    # dense output and the outputs, which use the algebraic state
    t = np.linspace(0, 1, 9)
    traj = np.zeros(9, dtype=np.int64)
    y = sol.outputs(t, traj)
    np.testing.assert_allclose(y[1], np.exp(-0.7 * t), rtol=1e-6)
    np.testing.assert_allclose(y[0], 2.0 * np.exp(-0.7 * t), rtol=1e-6)
    assert sol.steps_by_method["rodas"] > 0 and sol.steps_by_method["rkf45"] == 0


def test_the_algebraic_states_stay_consistent_at_the_start_and_at_every_output_time(pendulum):
    theta0 = np.array([0.3, 1.2, 2.5])
    x0 = np.stack([pendulum_start(th, 0.4) for th in theta0], axis=1)
    p = np.array([[0.2] * 3, [9.81] * 3])
    # inconsistent starts for lam: made consistent first
    y0 = np.vstack([x0, [[-50.0, 0.0, 80.0]]])
    sol = integrate(pendulum, np.zeros(3), np.full(3, 3.0), y0, p, method="rodas",
                    rtol=1e-8, atol=1e-8)
    u = np.zeros((0, 3))
    g0 = pendulum.eval_algebraic("constraint", np.zeros(3), x0, sol.z0, p, u)
    assert np.abs(g0).max() < 1e-12
    t = np.tile(np.linspace(0, 3, 61), 3)
    traj = np.repeat(np.arange(3), 61)
    x, z = sol.states(t, traj), sol.algebraic(t, traj)
    g = pendulum.eval_algebraic("constraint", t, x, z, p[:, traj], np.zeros((0, t.size)))
    assert np.abs(g).max() < 1e-10
    # the integrator's own end values, stiffly accurate, hold the constraint too
    g_end = pendulum.eval_algebraic("constraint", np.full(3, 3.0), sol.x_end, sol.z_end, p, u)
    assert np.abs(g_end).max() < 1e-6 * 9.81


def test_the_pendulum_follows_a_tight_reference_of_its_angle(pendulum):
    from scipy.integrate import solve_ivp

    c, grav, theta0 = 0.3, 9.81, 1.0
    t = np.linspace(0, 4, 41)
    ref = solve_ivp(lambda _, y: [y[1], -grav * np.sin(y[0]) - c * y[1]], (0, 4), [theta0, 0.0],
                    t_eval=t, rtol=1e-12, atol=1e-12, method="DOP853")
    theta = ref.y[0]
    sol = integrate(pendulum, [0.0], [4.0], pendulum_start(theta0)[:, None],
                    [[c], [grav]], method="rodas", rtol=1e-9, atol=1e-9)
    y = sol.outputs(t, np.zeros(t.size, dtype=np.int64))
    np.testing.assert_allclose(y[0], np.sin(theta), atol=2e-6)
    # tension = L omega^2 + grav cos(theta) on the circle
    tension = ref.y[1] ** 2 + grav * np.cos(theta)
    np.testing.assert_allclose(y[1], tension, atol=2e-5 * grav)


def test_end_and_output_sensitivities_match_finite_differences(pendulum):
    """Against central differences of batched integrations, all 12 perturbed
    starts (x0 and p, up and down) in one call."""
    x0 = pendulum_start(0.9, 0.5)
    p0 = np.array([0.25, 9.81])
    t_out = np.array([0.4, 1.1, 1.9])
    opts = dict(method="rodas", rtol=1e-9, atol=1e-9)
    sol = integrate(pendulum, [0.0], [2.0], x0[:, None], p0[:, None], sensitivities=True,
                    **opts)
    traj = np.zeros(3, dtype=np.int64)
    y, hx, hp, dydt = sol.outputs(t_out, traj, sensitivities=True, time_derivative=True)

    base = np.concatenate([x0, p0])
    h = 1e-4 * np.maximum(1.0, np.abs(base))
    values = np.repeat(base[:, None], 12, axis=1)
    values[np.arange(6), 2 * np.arange(6)] += h
    values[np.arange(6), 2 * np.arange(6) + 1] -= h
    fd = integrate(pendulum, np.zeros(12), np.full(12, 2.0), values[:4], values[4:], **opts)
    end = fd.x_end.reshape(4, 6, 2)
    G = (end[:, :, 0] - end[:, :, 1]) / (2 * h)
    np.testing.assert_allclose(sol.Gx_end[:, :, 0], G[:, :4], atol=2e-5)
    np.testing.assert_allclose(sol.Gp_end[:, :, 0], G[:, 4:], atol=2e-5)
    ys = fd.outputs(np.tile(t_out, 12), np.repeat(np.arange(12), 3)).reshape(2, 6, 2, 3)
    H = (ys[:, :, 0] - ys[:, :, 1]) / (2 * h[None, :, None])          # (ny, 6, M)
    np.testing.assert_allclose(hx, H[:, :4], atol=1e-4)
    np.testing.assert_allclose(hp, H[:, 4:], atol=1e-4)
    # dy/dt of both outputs against a difference of the dense output
    dt = 1e-5
    fd_t = (sol.outputs(t_out + dt, traj) - sol.outputs(t_out - dt, traj)) / (2 * dt)
    np.testing.assert_allclose(dydt, fd_t, atol=1e-4)


def test_sensitivities_in_a_parameter_of_the_constraint(cubic):
    sol, t1, x0, p = _cubic_run(cubic, sensitivities=True)
    exact = x0[0] * np.exp(-p[0] * t1)
    np.testing.assert_allclose(sol.Gx_end[0, 0], np.exp(-p[0] * t1), rtol=1e-5)
    np.testing.assert_allclose(sol.Gp_end[0, 0], -t1 * exact, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(sol.Gp_end[0, 1], 0.0, atol=1e-6)
    # the output z = a x depends on a directly and through nothing else
    t = np.array([0.5])
    y, hx, hp = sol.outputs(t, [0], sensitivities=True)
    x_t = math.exp(-0.7 * 0.5)
    np.testing.assert_allclose(hx[:, 0, 0], [2.0 * x_t, x_t], rtol=1e-5)
    np.testing.assert_allclose(hp[:, :, 0], [[-0.5 * 2 * x_t, x_t], [-0.5 * x_t, 0.0]],
                               rtol=1e-5, atol=2e-6)


def test_the_augmented_system_is_the_mass_matrix_form(cubic):
    system = AlgebraicSystem(cubic)
    assert system.states == ("x", "z") and system.name == "CubicDecay"
    assert system.mass_diagonal.tolist() == [1.0, 0.0]
    y = np.array([[1.0], [2.0]])
    F = system.eval_rhs(np.zeros(1), y, np.array([[0.5], [2.0]]), np.zeros((0, 1)))
    np.testing.assert_allclose(F[:, 0], [-0.5, 0.0], atol=1e-15)


def test_a_bad_declaration_is_a_model_error(cubic):
    from qfit.integrate.dae import check_declaration

    class Clash(type(cubic)):
        algebraic = ("x",)

    class NoConstraint(type(cubic)):
        constraint = __import__("qfit").Model.constraint

    with pytest.raises(ModelError, match=r"model Clash: algebraic = \('x',\): x is also a state"):
        check_declaration(Clash())
    with pytest.raises(ModelError, match=r"model NoConstraint declares algebraic states \(z\) "
                                         r"but does not implement constraint\(t, x, z, p, u\)"):
        check_declaration(NoConstraint())


# -- a fit ---------------------------------------------------------------------------------

PENDULUM = """\
model = models/dae.py:Pendulum
integrator = {integrator}
timing: 1
  0 4 8
objective: 1
  0 LSQ - 0 1 1 0
states: 4
  0 q1 m -2 0.8414709848078965 2 inf 1 y
  1 q2 m -2 -0.5403023058681398 2 inf 1 y
  2 v1 m/s -10 0 10 inf 1 y
  3 v2 m/s -10 0 10 inf 1 y
params: 2
  0 c 1/s 0 {c} 5 inf 0.1 n
  1 grav m/s^2 1 {grav} 30 inf 1 n
outputs: 2
  0 x_pos m data/x_pos.txt n 0.02 0.002 0 y
  1 tension m/s^2 data/tension.txt n 0.02 0.05 0 y
"""


@pytest.mark.slow
def test_a_fit_of_a_dae_model_recovers_its_parameters(tmp_path):
    import shutil

    from fitkit import make_data

    from qfit import api

    shutil.copytree(HERE / "models", tmp_path / "models")
    make_data(tmp_path, PENDULUM.format(integrator="rodas", c=0.3, grav=9.81), noise=0.002,
              seed=7)
    start = tmp_path / "fit.qfp"
    start.write_text(PENDULUM.format(integrator="rodas", c=0.1, grav=8.0))
    result = api.fit(api.load_problem(start), api.FitOptions(plot_samples=10))
    assert result.converged, result.message
    for label, truth in (("c", 0.3), ("grav", 9.81)):
        u = result.unknown(label)
        assert abs(u.value - truth) < 4 * u.std, (label, u.value, u.std)
        assert u.std < 0.05 * truth
    assert result.integrator["method"] == "rodas" and result.integrator["steps"]["rodas"] > 0
    # rkf45 cannot fit it: the clear error, not a traceback
    with pytest.raises(ModelError, match="the explicit rkf45 cannot solve its constraint"):
        api.fit(api.load_problem(start), api.FitOptions(integrator="rkf45"))


def test_the_fit_names_the_shooting_interval_whose_start_newton_cannot_fix(tmp_path):
    from qfit.fit.simulation import integrate_intervals

    root = model("RootDecay")
    nodes = np.array([0.0, 1.0, 2.0, 3.0])

    class Stub:
        """The fields of a Problem that integrate_intervals reads."""

    problem = Stub()
    problem.model, problem.nodes, problem.control = root, nodes, None
    problem.free_params, problem.integrator = np.array([0]), "rodas"
    s = np.array([[1.0], [0.5], [-0.2], [0.1]])
    with pytest.raises(TrajectoryError) as info:
        integrate_intervals(problem, s, np.array([1.0]), rtol=1e-8, atol=1e-8)
    assert str(info.value).startswith("shooting interval 3 of 3 (t = 2 .. 3) at t = 2: the "
                                      "algebraic states s of model RootDecay cannot be made "
                                      "consistent")


def test_a_switch_on_an_algebraic_state_fires_and_the_jump_keeps_z_consistent():
    switched = model("SwitchedCubic")
    k, a, x0 = np.array([0.7, 1.1]), np.array([2.0, 3.0]), np.array([1.0, 0.8])
    t1 = np.array([3.0, 3.0])
    sol = integrate(switched, np.zeros(2), t1, x0[None], np.vstack([k, a]), method="rodas",
                    rtol=1e-9, atol=1e-9, sensitivities=True)
    t_s = np.log(a * x0 / switched.level) / k
    assert [(e[0], e[2]) for e in sol.events] == [(0, 0), (1, 0)]
    np.testing.assert_allclose([e[1] for e in sol.events], t_s, rtol=1e-6)
    exact = x0 * np.exp(-k * t_s) / 2 * np.exp(-2 * k * (t1 - t_s))
    np.testing.assert_allclose(sol.x_end[0], exact, rtol=1e-5)
    np.testing.assert_allclose(sol.z_end[0], a * exact, rtol=1e-5)
    # dx(t1)/dx0: the switch time moves with x0 (the jump and the rate change
    # both enter, seed 4.47-4.48): x(t1) = x0^-1 (level/a)^2 / 2 e^{-2 k t1} e^{0}...
    # in closed form x(t1) = (level / a)^2 / (2 x0) e^{-2 k t1} * e^{2 k t_s} / e^{k t_s}
    def x_end(x0_, k_, a_):
        ts = np.log(a_ * x0_ / switched.level) / k_
        return x0_ * np.exp(-k_ * ts) / 2 * np.exp(-2 * k_ * (t1 - ts))

    h = 1e-6
    np.testing.assert_allclose(sol.Gx_end[0, 0], (x_end(x0 + h, k, a) - x_end(x0 - h, k, a))
                               / (2 * h), rtol=1e-4)
    np.testing.assert_allclose(sol.Gp_end[0, 0], (x_end(x0, k + h, a) - x_end(x0, k - h, a))
                               / (2 * h), rtol=1e-4)
    np.testing.assert_allclose(sol.Gp_end[0, 1], (x_end(x0, k, a + h) - x_end(x0, k, a - h))
                               / (2 * h), rtol=1e-4)


def test_numpy_warnings_in_the_constraint_name_the_function(cubic, caplog):
    from qfit.integrate.model_warnings import watch_model_warnings

    with watch_model_warnings(fresh=True), caplog.at_level("WARNING", logger="qfit.model"):
        AlgebraicSystem(cubic).eval_rhs(np.zeros(1), np.array([[1.0], [1.0]]),
                                        np.array([[1.0], [0.0]]), np.zeros((0, 1)))
    messages = [r.getMessage() for r in caplog.records]
    assert any("division by zero in rhs() of model CubicDecay at t = 0" in m for m in messages)
    assert any("division by zero in constraint() of model CubicDecay at t = 0" in m
               and "w = z[0] / p[1]" in m for m in messages)
