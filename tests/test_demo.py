"""The demo: synthetic test-track drive (measurements/make_drive.py) and the
projects of projects/ (seed 5.4.1, Tab. 5.2, Listing A.2).

The full 37 s demo fit is timed by benchmarks/bench_demo.py, not here; the
recovery test fits a few-second drive with a few free unknowns."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from qfit import cli
from qfit.models.powertrain import SmallPowertrain
from qfit.project import load_project

ROOT = Path(__file__).resolve().parent.parent
PROJECTS = ROOT / "projects"
MEASUREMENTS = ROOT / "measurements"


def make_drive():
    spec = importlib.util.spec_from_file_location("make_drive", MEASUREMENTS / "make_drive.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def drive():
    return make_drive()


# -- the committed data and projects ------------------------------------------

def test_committed_data_has_the_seed_rates(drive):
    counts = {"M_mot_calc.txt": 3701}
    for name, (_, file, dt, *_rest) in drive.OUTPUTS.items():
        counts[file] = int(round(drive.DURATION / dt)) + 1
    assert sorted(drive.OUTPUTS) == sorted(SmallPowertrain.outputs)
    for file, n in counts.items():
        lines = (MEASUREMENTS / file).read_text().splitlines()
        assert len(lines) == n, file
        assert all(float(v) == float(v) for v in lines[:50])
    total = sum((MEASUREMENTS / f).stat().st_size for f in counts)
    assert total < 5e6


def test_truth_is_documented_and_matches_the_truth_project(drive):
    assert drive.TRUE_PARAMS == SmallPowertrain.default_params
    truth = load_project(MEASUREMENTS / drive.TRUTH_PROJECT, check_files=False)
    assert {p.name: p.init for p in truth.params} == drive.TRUE_PARAMS
    assert all(p.fix for p in truth.params) and all(s.fix for s in truth.states)
    geometry = {o.name: g for o, g in zip(truth.outputs, truth.geometry)}
    assert geometry["z_v_wh"].delay_init == -0.031
    assert geometry["z_v_car"].delay_init == -0.002
    assert geometry["z_M_ss"].offset_init == 15.0
    for name, value in drive.TRUE_PARAMS.items():
        assert f"{name}" in drive.__doc__


def test_engine_torque_has_four_tip_ins(drive):
    m = drive.engine_torque(ripple=False)
    assert len(m) == 3701
    high = m > 60.0
    rising = [i for i in range(1, len(m)) if high[i] and not high[i - 1]]
    assert len(rising) == 4
    levels = [m[i + 50] for i in rising]
    assert levels == sorted(levels)                          # increasing torque
    assert (m < 0).any()                                     # overrun after tip-out
    assert (drive.engine_torque() == drive.engine_torque()).all()   # deterministic


@pytest.mark.parametrize("name", ["small_powertrain.qfp", "powertrain.qfp",
                                  "small_powertrain_csv.qfp", "small_powertrain_mdf.qfp"])
def test_demo_projects_pass_check(name, capsys):
    status = cli.main(["check", str(PROJECTS / name)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "37 s" in out and "8 outputs" in out


def test_small_powertrain_setup_follows_the_seed(drive):
    project = load_project(PROJECTS / "small_powertrain.qfp")
    assert project.model == "SmallPowertrain"
    outputs = {o.name: o for o in project.outputs}
    geometry = {o.name: g for o, g in zip(project.outputs, project.geometry)}
    # Tab. 5.2: M_ss and a_car not fitted; curvature weights on the speeds
    # and the cardan torque; delays expected on the two velocity signals
    assert {n for n, o in outputs.items() if not o.use} == {"z_M_ss", "z_a_car"}
    assert {n for n, o in outputs.items() if o.curvature > 0} == {
        "z_n_mot", "z_M_cs", "z_n_cs", "z_n_ss"}
    assert {n for n, g in geometry.items() if not g.delay_fix} == {"z_v_wh", "z_v_car"}
    assert all(g.offset_fix for g in geometry.values())
    params = {p.name: p for p in project.params}
    for fixed in ("p_i_g", "p_i_tr", "p_eta_g", "p_eta_tr"):
        assert params[fixed].fix and params[fixed].init == drive.TRUE_PARAMS[fixed]
    free = [p for p in project.params if not p.fix]
    assert len(free) >= 10
    for p in free:
        truth = drive.TRUE_PARAMS[p.name]
        assert p.min < truth < p.max, p.name
        assert p.init != truth, p.name                        # a guess, not the answer
    for name in ("z_v_wh", "z_v_car"):
        g = geometry[name]
        assert g.delay_min < drive.TRUE_DELAYS[name] < g.delay_max and g.delay_init == 0


# -- recovery on a short noise-free drive ----------------------------------------

def test_short_noise_free_drive_recovers_the_truth(tmp_path, drive):
    from qfit import api

    drive.generate(tmp_path, duration=3.0, noise=False)
    truth = load_project(tmp_path / drive.TRUTH_PROJECT)
    guesses = {"p_d_ss": 15.0, "p_J_wh": 1.2, "p_m_car": 1450.0}
    params = tuple(dataclasses.replace(p, fix=False, init=guesses[p.name], min=p.init / 10,
                                       max=p.init * 10, scale=p.init)
                   if p.name in guesses else p for p in truth.params)
    outputs = tuple(dataclasses.replace(o, use=o.name in ("z_n_cs", "z_n_ss", "z_v_wh"),
                                        sigma=0.01) for o in truth.outputs)
    geometry = tuple(dataclasses.replace(g, delay_fix=False, delay_min=-0.1, delay_init=0.0,
                                         delay_max=0.1)
                     if o.name == "z_v_wh" else g for o, g in zip(truth.outputs, truth.geometry))
    timing = (dataclasses.replace(truth.timing[0], n_intervals=3),)
    objective = dataclasses.replace(truth.objective, nstop=100)
    from qfit.project.write import format_project

    text = format_project(dataclasses.replace(truth, params=params, outputs=outputs,
                                              geometry=geometry, timing=timing,
                                              objective=objective))
    path = tmp_path / "short.qfp"
    path.write_text(text)
    problem = api.load_problem(path)
    result = api.fit(problem, api.FitOptions())
    assert result.converged, result.message
    est = {e.name if e.kind == "param" else f"{e.kind}({e.name})": e
           for e in result.unknowns if not e.fixed}
    assert set(est) == {"p_d_ss", "p_J_wh", "p_m_car", "delay(z_v_wh)"}
    for name in guesses:
        assert est[name].value == pytest.approx(drive.TRUE_PARAMS[name], rel=1e-4), name
    assert est["delay(z_v_wh)"].value == pytest.approx(-0.031, abs=1e-5)
    # noise-free: weighted residuals far below one per sample
    assert result.objective < 1e-3 * result.n_residuals
    assert math.isfinite(est["p_d_ss"].std)


# -- the demo drive as one CSV table and as an MDF4 recording -------------------

def test_the_table_and_recording_forms_hold_the_text_files(drive):
    from qfit.data import load_series
    from qfit.data.channels import ChannelRequest, load_channels

    rates = {"M_mot_calc": 0.01}
    rates.update({file[:-4]: dt for _, file, dt, *_ in drive.OUTPUTS.values()})
    names = sorted(rates)
    requests = [ChannelRequest(name) for name in names]
    table = load_channels(MEASUREMENTS / "drive.csv", requests)
    recording = load_channels(MEASUREMENTS / "drive.mf4", requests)
    for name, in_table, in_recording in zip(names, table, recording):
        text = load_series(MEASUREMENTS / f"{name}.txt", rates[name])
        assert np.array_equal(in_table.values, text.values), name
        np.testing.assert_allclose(in_table.times(), text.times(), rtol=0, atol=1e-12)
        # the recording: 12 s of steady driving, then the drive from t0 = 12 s
        drive_part = in_recording.window(drive.T0 - 1e-9, drive.T0 + drive.DURATION + 1e-9)
        gain = drive.RAW_CHANNELS.get(name, 1.0)
        assert np.array_equal(drive_part.values * gain, text.values), name
        # on the raster: exactly where the text file's samples lie, 12 s later
        assert np.array_equal(drive_part.shifted(-drive.T0).times(), text.times()), name
        assert in_recording.t_start == 0.0 and in_recording.timed


@pytest.mark.slow
def test_the_three_forms_of_the_demo_give_the_same_estimates():
    """Two iterations from the same start: any difference in the data the
    fits see would show in the iterates."""
    from qfit import api

    results = {}
    for name in ("small_powertrain", "small_powertrain_csv", "small_powertrain_mdf"):
        problem = api.load_problem(PROJECTS / f"{name}.qfp")
        results[name] = api.fit(problem, api.FitOptions(max_iter=2, plot_samples=2))
    text = results.pop("small_powertrain")
    for name, result in results.items():
        assert result.iterations == text.iterations == 2
        for a, b in zip(result.unknowns, text.unknowns):
            assert a.value == pytest.approx(b.value, rel=1e-10, abs=1e-12), (name, a.name)
            assert a.std == pytest.approx(b.std, rel=1e-10, nan_ok=True), (name, a.name)
        assert result.objective == pytest.approx(text.objective, rel=1e-10)


@pytest.mark.slow
def test_make_drive_writes_the_committed_files_byte_for_byte(tmp_path, drive):
    drive.generate(tmp_path, forms=drive.FORMS)
    for path in sorted(MEASUREMENTS.iterdir()):
        if path.suffix in (".txt", ".csv", ".mf4", ".qfp"):
            assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


# -- the two drives of the joint demo ---------------------------------------------

def test_the_second_drive_is_the_coast_down_in_second_gear(drive):
    """measurements/coast holds drive COAST: its truth project has the car's
    parameters in 2nd gear and its own sensor geometry."""
    from qfit import api

    truth = api.load_project(MEASUREMENTS / "coast" / "drive_truth.qfp", check_files=False)
    assert {p.name: p.init for p in truth.params} == {**drive.TRUE_PARAMS, "p_i_g": 2.3}
    delays = {o.name: g.delay_init for o, g in zip(truth.outputs, truth.geometry)}
    assert delays["z_v_wh"] == -0.045 and delays["z_v_car"] == -0.005
    joint = api.load_project(PROJECTS / "two_drives.qfp")
    assert joint.names == ("tipin", "coast")
    assert "p_i_g" not in joint.shared
    gears = [next(p.init for p in project.params if p.name == "p_i_g")
             for project in joint.projects]
    assert gears == [1.6, 2.3]


@pytest.mark.slow
def test_make_drive_writes_the_second_drive_byte_for_byte(tmp_path, drive):
    drive.generate(tmp_path, drive=drive.COAST)
    for path in sorted((MEASUREMENTS / "coast").iterdir()):
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


@pytest.fixture(scope="module")
def demo_fits():
    from qfit import api

    options = api.FitOptions(plot_samples=2)
    return {name: api.fit(api.load_problem(PROJECTS / f"{name}.qfp"), options)
            for name in ("two_drives", "small_powertrain", "coast")}


@pytest.mark.slow
def test_the_joint_demo_recovers_the_truth_within_three_sigma(demo_fits, drive):
    result = demo_fits["two_drives"]
    assert result.converged, result.message
    geometry = {"tipin": drive.TIPIN, "coast": drive.COAST}
    for u in result.unknowns:
        if u.fixed:
            continue
        if u.kind == "param":
            truth = drive.TRUE_PARAMS[u.name]
        elif u.kind == "delay":
            truth = geometry[u.experiment].delays[u.name]
        else:
            continue   # initial states: the quasi-steady truth is checked by the single fits
        assert abs(u.value - truth) < 3 * u.std, (u.label, u.value, truth, u.std)


@pytest.mark.slow
def test_the_joint_demo_determines_the_shared_parameters_better_than_either_drive(demo_fits):
    joint = demo_fits["two_drives"]
    for u in joint.unknowns:
        if u.kind != "param" or u.fixed:
            continue
        for name in ("small_powertrain", "coast"):
            alone = demo_fits[name].unknown(u.name)
            assert u.std < alone.std, (u.name, name, u.std, alone.std)
