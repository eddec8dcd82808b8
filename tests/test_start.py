"""Start nodes: from the forward simulation (the old nodes, bitwise) or from
the data where an output observes a state (declared or detected), and what
that buys on a Lotka-Volterra fit that the simulation start gets wrong."""

from __future__ import annotations

import numpy as np
import pytest

from fitkit import make_data, run_qfit

MODELS = '''\
import numpy as np
from qfit import Model


class Probe(Model):
    """Outputs of every kind the detection must tell apart."""

    states = ("x", "y")
    params = ("k",)
    controls = ()
    outputs = ("z_gain", "z_x", "z_y", "z_square", "z_sum", "z_kx", "z_const")

    def rhs(self, t, x, p, u):
        return [-p[0] * x[0], p[0] * x[0]]

    def output(self, t, x, p, u):
        (a, b), (k,) = x, p
        return [2 * a + 3, a, b, a * a, a + b, k * a, k + 0 * a]


class Declared(Probe):
    observes = {"z_sum": "x"}


class WrongState(Probe):
    observes = {"z_x": "xx"}


class WrongOutput(Probe):
    observes = {"z_gian": "x"}


class LotkaVolterra(Model):
    states = ("prey", "predator")
    params = ("alpha", "beta", "delta", "gamma")
    controls = ()
    outputs = ("z_prey", "z_predator")

    def rhs(self, t, x, p, u):
        (x1, x2), (a, b, d, g) = x, p
        return [a * x1 - b * x1 * x2, d * x1 * x2 - g * x2]

    def output(self, t, x, p, u):
        return [x[0], x[1]]
'''

LV = """\
model = models.py:LotkaVolterra
timing: 1
  0 30 10
objective: 1
  0 LSQ - 0 1 1 0
states: 2
  0 prey - 0.1 {x0} 100 inf 1 n
  1 predator - 0.1 {y0} 100 inf 1 n
params: 4
  0 alpha 1/s 0.01 {alpha} 10 inf 1 n
  1 beta 1/s 0.01 {beta} 10 inf 1 n
  2 delta 1/s 0.01 {delta} 10 inf 1 n
  3 gamma 1/s 0.01 {gamma} 10 inf 1 n
outputs: 2
  0 z_prey - prey.txt n 0.1 {sigma} 0 y
  1 z_predator - predator.txt n 0.1 {sigma} 0 y
geometry: 2
  0 0 0 0 y 0 0 0 y
  1 0 0 0 y 0 0 0 y
"""

LV_TRUTH = dict(x0=10, y0=5, alpha=1.1, beta=0.4, delta=0.1, gamma=0.4)
LV_START = dict(LV_TRUTH, alpha=0.8, beta=0.6, delta=0.2, gamma=0.3)
LV_SIGMA = 0.2


def _lotka_volterra(folder):
    (folder / "models.py").write_text(MODELS)
    make_data(folder, LV.format(sigma=LV_SIGMA, **LV_TRUTH))
    rng = np.random.default_rng(1)
    for name in ("prey", "predator"):
        path = folder / f"{name}.txt"
        values = np.loadtxt(path)
        np.savetxt(path, values + LV_SIGMA * rng.standard_normal(values.shape))
    (folder / "fit.qfp").write_text(LV.format(sigma=LV_SIGMA, **LV_START))
    return folder / "fit.qfp"


def test_data_start_fits_lotka_volterra_from_a_poor_guess(tmp_path):
    """From alpha, beta, delta, gamma = 0.8, 0.6, 0.2, 0.3 the nodes from the
    data lead to the truth (1.1, 0.4, 0.1, 0.4) within 3 std and a variance
    factor near 1 (the simulation start ends at a wrong point here)."""
    from qfit import api

    problem = api.load_problem(_lotka_volterra(tmp_path))
    assert api.observed_states(problem) == {"z_prey": "prey", "z_predator": "predator"}
    result = api.fit(problem, api.FitOptions(start="data", plot_samples=10))
    assert result.converged and result.options["start"] == "data"
    labels = {"x0": "prey", "y0": "predator"}
    for name, truth in LV_TRUTH.items():
        estimate = result.unknown(labels.get(name, name))
        assert abs(estimate.value - truth) < 3 * estimate.std, \
            (name, estimate.value, estimate.std, result.iterations)
    assert 0.7 < result.variance_factor < 1.4, result.variance_factor
    assert result.iterations <= 15, result.iterations


def _probe_project(folder, model="Probe", *, sample_time=0.01, delay=0.05, offset=0.2,
                   x_max=10.0, fix_y="y", T=2.0):
    """A Probe project over [0, T] with 4 shooting intervals: z_gain = 2x + 3
    fitted with a fixed delay and offset, z_x (use = n) and z_y (use = n)."""
    (folder / "models.py").write_text(MODELS)
    text = f"""\
model = models.py:{model}
timing: 1
  0 {T} 4
objective: 1
  0 LSQ - 0 1 1 0
states: 2
  0 x - -10 1 {x_max} inf 1 n
  1 y - -10 0.5 10 inf 1 {fix_y}
params: 1
  0 k 1/s 0.01 0.7 10 inf 1 n
outputs: 3
  0 z_gain - gain.txt n {sample_time} 0.1 0 y
  1 z_x - x.txt n {sample_time} 0.1 0 n
  2 z_y - y.txt n {sample_time} 0.1 0 n
geometry: 3
  0 {delay} {delay} {delay} y {offset} {offset} {offset} y
  1 0 0 0 y 0 0 0 y
  2 0 0 0 y 0 0 0 y
"""
    (folder / "probe.qfp").write_text(text)
    return folder / "probe.qfp"


def _write_samples(folder, sample_time, T, x_of_t, y_of_t, delay, offset):
    """Noiseless measurements: gain.txt so that z_gain(tau + d) = xi(tau) + o
    holds for x(t) = x_of_t(t); x.txt off by 100 (an unfitted output that must
    not win over a fitted one); y.txt = y_of_t."""
    tau = np.arange(int(round(T / sample_time)) + 1) * sample_time
    np.savetxt(folder / "gain.txt", 2 * x_of_t(tau + delay) + 3 - offset)
    np.savetxt(folder / "x.txt", x_of_t(tau) + 100)
    np.savetxt(folder / "y.txt", y_of_t(tau))


@pytest.mark.parametrize("sample_time, x_of_t, y_of_t, delay", [
    (0.01, lambda t: 1.5 - 0.8 * t + 0.3 * t ** 2, lambda t: 0.2 + t - 0.4 * t ** 2, 0.05),
    (0.5, lambda t: 1.5 - 0.8 * t, lambda t: 0.2 + 0.6 * t, 0.0),
])
def test_nodes_from_noiseless_polynomial_data_are_exact(tmp_path, sample_time, x_of_t,
                                                        y_of_t, delay):
    """The local quadratic (dense data) or linear (a few samples) fit gives a
    trajectory of that degree exactly at the node times, after inverting the
    gain, offset and delay; the unfitted z_x does not override the fitted
    z_gain, the unfitted z_y starts y because no fitted output observes it,
    and the fixed y_0 keeps its project value."""
    from qfit import api
    from qfit.fit.start import start_nodes

    path = _probe_project(tmp_path, sample_time=sample_time, delay=delay)
    _write_samples(tmp_path, sample_time, 2.0, x_of_t, y_of_t, delay, 0.2)
    problem = api.load_problem(path)
    nodes = start_nodes(problem, problem.q_init, 1e-8, 1e-8, "data")
    t = problem.nodes
    np.testing.assert_allclose(nodes[:, 0], x_of_t(t), rtol=0, atol=1e-10)
    assert nodes[0, 1] == 0.5
    np.testing.assert_allclose(nodes[1:, 1], y_of_t(t[1:]), rtol=0, atol=1e-10)


def test_nodes_beyond_the_data_are_extrapolated_by_a_line(tmp_path):
    """A free delay in [-0.3, 0.3] leaves model times before 0.3 s and after
    3.7 s without data: nodes 0 and 4 come from a line through the samples
    within one interval (std about 0.2 sigma here), not from a quadratic
    through the 7 nearest samples (which multiplies the noise by 100)."""
    from qfit import api
    from qfit.fit.start import start_nodes

    path = _probe_project(tmp_path, T=4.0)
    path.write_text(path.read_text().replace("0 0.05 0.05 0.05 y", "0 -0.3 0 0.3 n"))
    line = lambda t: 1.5 - 0.2 * t                                   # noqa: E731
    _write_samples(tmp_path, 0.01, 4.0, line, line, 0.0, 0.2)
    gain = np.loadtxt(tmp_path / "gain.txt")
    rng = np.random.default_rng(3)
    np.savetxt(tmp_path / "gain.txt", gain + 0.02 * rng.standard_normal(gain.size))
    problem = api.load_problem(path)
    nodes = start_nodes(problem, problem.q_init, 1e-8, 1e-8, "data")
    error = nodes[:, 0] - line(problem.nodes)       # sigma of x: 0.01
    assert abs(error[0]) < 0.005 and abs(error[-1]) < 0.005, error
    assert np.max(np.abs(error)) < 0.01, error


def test_free_initial_state_from_data_is_clipped_fixed_one_kept(tmp_path):
    """x(0) = 1.5 from the data lies above x's max 1.2: node 0 starts at 1.2,
    interior nodes are not clipped (the bounds are those of s_0); y_0, fixed,
    keeps 0.5 although the data say 0.2."""
    from qfit import api
    from qfit.fit.start import start_nodes

    path = _probe_project(tmp_path, x_max=1.2)
    _write_samples(tmp_path, 0.01, 2.0, lambda t: 1.5 + 0 * t, lambda t: 0.2 + 0 * t, 0.05, 0.2)
    problem = api.load_problem(path)
    nodes = start_nodes(problem, problem.q_init, 1e-8, 1e-8, "data")
    assert nodes[0, 0] == 1.2 and nodes[0, 1] == 0.5
    np.testing.assert_allclose(nodes[1:, 0], 1.5, rtol=1e-12)
    np.testing.assert_allclose(nodes[1:, 1], 0.2, rtol=1e-12)


def test_unobserved_states_keep_the_simulated_nodes(tmp_path):
    """With y_0 free and no output of the project observing y, x starts from
    the data (x_0 = 1.5, not the project's 1) and y keeps the forward
    simulation's nodes, bitwise."""
    from qfit import api
    from qfit.fit.start import initial_nodes, start_nodes

    path = _probe_project(tmp_path, fix_y="n")
    text = path.read_text().replace("outputs: 3", "outputs: 1")
    text = text.split("  1 z_x")[0] + "geometry: 1\n  0 0.05 0.05 0.05 y 0.2 0.2 0.2 y\n"
    path.write_text(text)
    _write_samples(tmp_path, 0.01, 2.0, lambda t: 1.5 * np.exp(-0.7 * t), lambda t: 0 * t,
                   0.05, 0.2)
    problem = api.load_problem(path)
    nodes = start_nodes(problem, problem.q_init, 1e-8, 1e-8, "data")
    # the delay leaves model times before 0.05 s without data: a quadratic extrapolates there
    assert abs(nodes[0, 0] - 1.5) < 1e-4
    np.testing.assert_allclose(nodes[1:, 0], 1.5 * np.exp(-0.7 * problem.nodes[1:]), atol=1e-5)
    simulated = initial_nodes(problem, problem.q_init, 1e-8, 1e-8)
    np.testing.assert_array_equal(nodes[:, 1], simulated[:, 1])


def _probe():
    import importlib.util
    import sys
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp())
    (folder / "probe_models.py").write_text(MODELS)
    spec = importlib.util.spec_from_file_location("probe_models", folder / "probe_models.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["probe_models"] = module
    spec.loader.exec_module(module)
    return module


def test_detection_finds_affine_outputs_of_one_state():
    """z = 2x + 3, z = x, z = y and z = k x observe a state; x^2 (nonlinear),
    x + y (two states) and k (no state) do not."""
    from qfit.fit.start import affine_outputs

    model = _probe().Probe()
    times = np.array([0.0, 1.0, 2.0])
    x_ref = np.array([[1.0, 0.5, 0.2], [0.0, 0.5, 0.8]])
    found = affine_outputs(model, times, x_ref, np.array([0.7]), scale=np.ones(2))
    named = {model.outputs[j]: model.states[i] for j, i in found.items()}
    assert named == {"z_gain": "x", "z_x": "x", "z_y": "y", "z_kx": "x"}


def test_detection_in_a_switched_model_rejects_a_mode_dependent_output():
    """DeadZoneOscillator: position = x observes x in every mode; the spring
    force k dz(x) is affine in x within a mode but not across them."""
    from qfit.fit.start import affine_outputs
    from qfit.models.examples import DeadZoneOscillator

    model = DeadZoneOscillator()
    found = affine_outputs(model, np.array([0.0, 5.0]), np.array([[1.0, -0.5], [0.0, 0.3]]),
                           np.array([4.0, 0.3, 0.1]), scale=np.ones(2))
    assert found == {0: 0}


def test_declared_observes_wins_over_detection(tmp_path):
    """Declared: z_sum observes x (detection alone rejects z_sum)."""
    from qfit import api
    from qfit.fit.start import initial_nodes, observing_outputs

    path = _probe_project(tmp_path, model="Declared")
    _write_samples(tmp_path, 0.01, 2.0, lambda t: 1 + t, lambda t: 0 * t, 0.05, 0.2)
    problem = api.load_problem(path)
    reference = initial_nodes(problem, problem.q_init, 1e-8, 1e-8)
    observing = observing_outputs(problem, problem.q_init, reference)
    model = problem.model
    named = {model.outputs[j]: model.states[i] for j, i in observing.items()}
    assert named == {"z_gain": "x", "z_x": "x", "z_y": "y", "z_kx": "x", "z_sum": "x"}


@pytest.mark.parametrize("model, detail", [
    ("WrongState", "model WrongState: observes['z_x']: 'xx' is not a state of the model; "
                   "did you mean 'x'? (states: x, y)"),
    ("WrongOutput", "model WrongOutput: observes: 'z_gian' is not an output of the model; "
                    "did you mean 'z_gain'? (outputs: z_gain, z_x, z_y, z_square, z_sum, z_kx, "
                    "z_const)"),
])
def test_declared_observes_with_unknown_names_is_an_error_at_the_model_line(tmp_path, model,
                                                                            detail):
    from qfit import api
    from qfit.errors import ProjectError

    path = _probe_project(tmp_path, model=model)
    _write_samples(tmp_path, 0.01, 2.0, lambda t: 1 + t, lambda t: 0 * t, 0.05, 0.2)
    with pytest.raises(ProjectError) as error:
        api.load_problem(path)
    assert error.value.detail == detail and error.value.line == 1
    out = run_qfit("check", path)
    assert out.returncode == 2 and detail in out.stderr and "Traceback" not in out.stderr


def test_simulation_start_gives_the_old_nodes_bitwise(tmp_path):
    """start = simulation (the default) is one forward simulation at
    max(rtol, INITIAL_TOL), read at the nodes, as before the data start."""
    from qfit import api
    from qfit.fit.simulation import simulate_horizon
    from qfit.fit.start import INITIAL_TOL, start_nodes

    problem = api.load_problem(_lotka_volterra(tmp_path))
    q = problem.q_init
    sol = simulate_horizon(problem, problem.s0_init, problem.params(q),
                           rtol=max(1e-8, INITIAL_TOL), atol=1e-8,
                           max_steps=100_000 * (len(problem.nodes) - 1))
    old = np.vstack([problem.s0_init,
                     sol.states(problem.nodes[1:-1], np.zeros(len(problem.nodes) - 2,
                                                              dtype=np.int64)).T,
                     sol.x_end[:, 0]])
    np.testing.assert_array_equal(start_nodes(problem, q, 1e-8, 1e-8, "simulation"), old)
    assert api.FitOptions().start == "data"
    assert not np.array_equal(start_nodes(problem, q, 1e-8, 1e-8, "data"), old)


def test_start_option_on_the_command_line(tmp_path):
    """--start is recorded in the results; --start data is the default; a
    wrong value is bad input."""
    from qfit import api
    from qfit.commands import fit as fit_command

    assert fit_command.START_CHOICES == api.START_CHOICES
    path = _lotka_volterra(tmp_path)
    run_qfit(path, "-q", "-o", "plain", check=True, cwd=tmp_path)
    run_qfit(path, "-q", "-o", "data", "--start", "data", check=True, cwd=tmp_path)
    assert ((tmp_path / "plain" / "fit.m").read_text()
            == (tmp_path / "data" / "fit.m").read_text())
    assert "start: data" in (tmp_path / "data" / "fit.yaml").read_text()
    run_qfit(path, "-q", "-o", "sim", "--start", "simulation", cwd=tmp_path)
    assert "start: simulation" in (tmp_path / "sim" / "fit.yaml").read_text()
    bad = run_qfit(path, "--start", "guess")
    assert bad.returncode == 2 and "invalid choice: 'guess'" in bad.stderr


def test_a_warm_start_ignores_the_start_option(tmp_path):
    """-c takes the restart file's nodes whatever FitOptions.start says."""
    from qfit import api
    from qfit.io.restart import read_restart

    path = _lotka_volterra(tmp_path)
    problem = api.load_problem(path)
    first = api.fit(problem, api.FitOptions(max_iter=3, plot_samples=10))
    paths = api.result_paths(path, tmp_path / "out")
    api.write_results(first, problem, paths)
    restart = read_restart(paths["restart"])
    warm = [api.fit(problem, api.FitOptions(start=start, plot_samples=10), restart=restart)
            for start in ("data", "simulation")]
    assert warm[0].history == warm[1].history
    np.testing.assert_array_equal(warm[0].q, warm[1].q)


def test_an_unknown_start_through_the_api_is_an_error(tmp_path):
    from qfit import api
    from qfit.errors import QfitError

    problem = api.load_problem(_lotka_volterra(tmp_path))
    with pytest.raises(QfitError, match="unknown start 'guess'; choose one of simulation, data"):
        api.fit(problem, api.FitOptions(start="guess"))
