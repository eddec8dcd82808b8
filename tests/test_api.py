"""The public API (qfit.api) does what the commands do: the same result
files byte for byte, the same simulation and eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest

from fitkit import make_data, oscillator_text, run_qfit


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    folder = tmp_path_factory.mktemp("api")
    make_data(folder, oscillator_text(), noise=0.001, seed=4)
    path = folder / "fit.qfp"
    path.write_text(oscillator_text(k=3.6, c=0.35))
    return path


def test_fit_and_write_results_as_the_command_does(project):
    from qfit import api

    problem = api.load_problem(project)
    result = api.fit(problem, api.FitOptions(plot_samples=1000))
    assert result.converged and result.unknown("k").value == pytest.approx(4.0, rel=1e-2)
    paths = api.result_paths(project, project.parent / "api")
    paths["m"].parent.mkdir()
    written = api.write_results(result, problem, paths)
    assert [p.name for p in written] == ["fit.m", "fit.yaml", "fit.plot", "fit.residuals"]
    run_qfit(project, "-q", "-o", project.parent / "cli", check=True)
    for name in ("fit.m", "fit.yaml", "fit.plot", "fit.residuals", "fit.restart.json"):
        assert (project.parent / "api" / name).read_bytes() == \
            (project.parent / "cli" / name).read_bytes(), name


def test_simulate_measurements_and_eig(project, tmp_path):
    from qfit import api

    problem = api.load_problem(project, simulation=True)
    simulation = api.simulate(problem, per_interval=10)
    assert simulation.trajectory.time.shape == (10 * 10 + 1,)
    data = simulation.measurements(problem)
    written = api.write_measurements(problem, data, tmp_path / "data")
    assert [(p.relative_to(tmp_path).as_posix(), n) for p, n in written] == \
        [("data/x.txt", 1001), ("data/f.txt", 1001)]
    x = np.loadtxt(tmp_path / "data" / "x.txt")
    np.testing.assert_array_equal(x, data[0])
    times = np.linspace(0.0, 10.0, 5)
    lin, summary = api.eig(problem, times)
    # the linear spring-damper part at k = 3.6, c = 0.35: lambda = -c/2 +- i sqrt(k - c^2/4)
    pair = [z for z in lin.eigenvalues[0] if z.imag > 0]
    assert pair and pair[0] == pytest.approx(complex(-0.175, np.sqrt(3.6 - 0.35 ** 2 / 4)),
                                             rel=1e-5)


def test_start_points_move_pin_and_warm_start(project):
    from qfit import api

    problem = api.load_problem(project)
    free = api.fit(problem, api.FitOptions(plot_samples=10))
    pinned = api.fit(problem, api.FitOptions(plot_samples=10),
                     start=api.StartPoint(pinned={"k": 4.2}))
    assert pinned.converged and pinned.unknown("k").value == 4.2
    assert pinned.objective > free.objective
    assert pinned.unknown("c").value != free.unknown("c").value
    # a warm start at the solution converges at once to the same point
    warm = api.fit(problem, api.FitOptions(plot_samples=10),
                   start=api.StartPoint(nodes=free.nodes, q=free.q))
    assert warm.iterations <= 1
    assert warm.unknown("k").value == pytest.approx(free.unknown("k").value, rel=1e-8)
    # another start value of a free unknown, and of an initial state
    moved = api.fit(problem, api.FitOptions(plot_samples=10),
                    start=api.StartPoint(values={"k": 6.0, problem.labels[0]: 0.9}))
    assert moved.unknown("k").value == pytest.approx(free.unknown("k").value, rel=1e-6)
    with pytest.raises(Exception, match="no free unknown 'kk'"):
        api.fit(problem, start=api.StartPoint(pinned={"kk": 1.0}))
