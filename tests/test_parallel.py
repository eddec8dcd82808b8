"""qfit.parallel: map order and failures, one result whatever the executor
(in-process, local workers, a Dask LocalCluster), Ctrl-C, and shipping a
project to a worker that cannot see its files."""

from __future__ import annotations

import os
import shutil
import sys
import time

import pytest

from fitkit import copy_models, make_data, oscillator_text
from qfit.errors import OptionError, QfitError
from qfit.parallel import ProblemShipment, TaskFailure, executor
from qfit.parallel.executors import DASK_MISSING, ProcessExecutor, SerialExecutor

# ---------------------------------------------------------------- the tasks
# (module level: the workers import this module to unpickle them)


def square_or_fail(x):
    if x == "qfit":
        raise QfitError("the project is wrong\nsecond line of the message")
    if x == "value":
        raise ValueError("not a number")
    return x * x


def sleep_then(seconds):
    time.sleep(seconds)
    return seconds


def fit_from(payload):
    """The estimates (label, value) and objective of a fit from other start values."""
    from qfit import api

    shipment, values = payload
    problem = shipment.problem()
    result = api.fit(problem, api.FitOptions(max_iter=30, plot_samples=10),
                     start=api.StartPoint(values=values))
    return result.objective, tuple((u.label, u.value) for u in result.unknowns)


def built_problem(shipment):
    """What a worker built from a shipment: labels, the process, and a fit's objective."""
    from qfit import api

    problem = shipment.problem()
    result = api.fit(problem, api.FitOptions(max_iter=30, plot_samples=10))
    return tuple(problem.labels), os.getpid(), result.objective


# ------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return make_data(tmp_path_factory.mktemp("oscillator"), oscillator_text(), noise=0.01)


@pytest.fixture(scope="module")
def pool():
    with executor(2) as two_workers:
        yield two_workers


STARTS = [{}, {"k": 2.0, "c": 1.0}, {"k": 8.0}, {"c": 0.05, "d": 0.3}]


@pytest.fixture(scope="module")
def serial_fits(oscillator):
    shipment = ProblemShipment.from_project(oscillator)
    return SerialExecutor().map(fit_from, [(shipment, s) for s in STARTS])


# ----------------------------------------------------------- map contract

PAYLOADS = [3, "qfit", 4, "value", 5]
EXPECTED = [9, TaskFailure(1, "the project is wrong"), 16,
            TaskFailure(3, "ValueError: not a number"), 25]


def test_executor_choices():
    assert isinstance(executor(1), SerialExecutor)
    with executor(2) as two:
        assert isinstance(two, ProcessExecutor) and two.workers == 2
    with executor() as default:
        assert default.workers == (os.cpu_count() or 1)
    with pytest.raises(OptionError, match=r"^-j \(worker processes\) must be >= 1, got 0$"):
        executor(0)
    with pytest.raises(OptionError, match="^give -j or --scheduler, not both$"):
        executor(2, "tcp://127.0.0.1:8786")


def test_serial_map_in_order_with_failures():
    seen = []
    assert SerialExecutor().map(square_or_fail, PAYLOADS, lambda i, r: seen.append((i, r))) \
        == EXPECTED
    assert seen == list(enumerate(EXPECTED))


def test_process_map_in_order_with_failures(pool):
    seen = {}
    results = pool.map(square_or_fail, PAYLOADS, lambda i, r: seen.setdefault(i, r))
    assert results == EXPECTED
    assert seen == dict(enumerate(EXPECTED))   # each reported once, as it finished


def test_fits_do_not_depend_on_the_workers(oscillator, serial_fits, pool):
    shipment = ProblemShipment.from_project(oscillator)
    fits = pool.map(fit_from, [(shipment, s) for s in STARTS])
    assert len(set(fits)) == len(STARTS)  # each start its own digits: an order swap shows
    assert fits == serial_fits            # bitwise: same floats, same order
    truth = {"k": 4.0, "c": 0.3, "d": 0.1}
    objective, estimates = fits[0]
    for label, value in estimates:
        if label in truth:
            assert value == pytest.approx(truth[label], rel=0.05)


# ----------------------------------------------------------------- Ctrl-C


def _interrupt_after_first(seen, pause=0.0):
    def on_result(index, result):
        seen.append(index)
        if len(seen) == 1:
            time.sleep(pause)   # the second short task finishes meanwhile
            raise KeyboardInterrupt
    return on_result


def test_serial_interrupt_stops_after_the_result_in_hand():
    seen = []
    with pytest.raises(KeyboardInterrupt):
        SerialExecutor().map(square_or_fail, [1, 2, 3], _interrupt_after_first(seen))
    assert seen == [0]


def test_process_interrupt_reports_the_finished_and_abandons_the_rest():
    seen = []
    with executor(2) as two:
        with pytest.raises(KeyboardInterrupt):
            two.map(sleep_then, [0.0, 0.3, 60, 60, 60], _interrupt_after_first(seen, pause=2.0))
    assert sorted(seen) == [0, 1]   # the 60 s tasks were cancelled or stopped, never waited for


# --------------------------------------------------------------- shipment


def test_shipment_rebuilds_the_problem_after_the_files_are_gone(tmp_path, oscillator):
    folder = tmp_path / "project"
    data = tmp_path / "measurements"
    shutil.copytree(oscillator.parent / "data", data)
    copy_models(folder)
    text = oscillator_text(data="../measurements")
    text = text.replace("../measurements/f.txt", str(data / "f.txt"))   # one absolute name
    (folder / "p.qfp").write_text(text)
    from qfit import api

    local = api.fit(api.load_problem(folder / "p.qfp"),
                    api.FitOptions(max_iter=30, plot_samples=10))
    shipment = ProblemShipment.from_project(folder / "p.qfp")
    assert [name for name, _ in shipment.files] == [
        "project/p.qfp", "measurements/x.txt", "measurements/f.txt"]
    shutil.rmtree(tmp_path)
    with executor(2) as two:
        (labels, pid, objective), again = two.map(built_problem, [shipment, shipment])
    assert pid != os.getpid()
    assert labels == ("x", "k", "c", "d", "delay(position)", "offset(position)")
    assert objective == local.objective
    assert again[2] == objective


def test_shipment_carries_a_model_file(tmp_path):
    copy_models(tmp_path)
    (tmp_path / "d.qfp").write_text(
        "model = models/decay.py:Decay\ntiming: 1\n  0 1 2\nobjective: 1\n  0 LSQ - 0 1 1 0\n"
        "states: 1\n  0 c - 0 1 2 inf 1 n\nparams: 1\n  0 k 1/s 0 1 5 inf 1 n\n"
        "outputs: 1\n  0 z_c - z.txt n 0.1 0.01 0 y\n")
    (tmp_path / "z.txt").write_text("\n".join(f"{2.718281828 ** (-0.1 * i):.9f}"
                                              for i in range(11)) + "\n")
    shipment = ProblemShipment.from_project(tmp_path / "d.qfp")
    names = [name for name, _ in shipment.files]
    assert names == ["d.qfp", "z.txt", "models/decay.py"]
    shutil.rmtree(tmp_path)
    assert shipment.problem().model.params == ("k",)
    assert shipment.problem() is shipment.problem()   # built once per process


def test_shipment_of_a_missing_file_is_a_clear_error(tmp_path):
    (tmp_path / "p.qfp").write_text(oscillator_text(data="nowhere"))
    with pytest.raises(QfitError, match=r"data file of output 'position' not found"):
        ProblemShipment.from_project(tmp_path / "p.qfp")


# ------------------------------------------------------------------ Dask


def test_missing_dask_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(OptionError) as caught:
        executor(scheduler="tcp://127.0.0.1:8786")
    assert str(caught.value) == DASK_MISSING == (
        "--scheduler needs the optional package dask.distributed: pip install 'qfit[dask]'")


def test_local_cluster_gives_the_local_results(oscillator, serial_fits):
    distributed = pytest.importorskip("dask.distributed")
    shipment = ProblemShipment.from_project(oscillator)
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        with executor(scheduler=cluster.scheduler_address) as dask:
            assert dask.workers == 2
            assert dask.map(square_or_fail, PAYLOADS) == EXPECTED
            assert dask.map(fit_from, [(shipment, s) for s in STARTS]) == serial_fits
