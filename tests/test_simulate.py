"""qfit simulate: the .plot layout of Tab. A.10 and synthetic measurements."""

from __future__ import annotations

import numpy as np

from fitkit import oscillator_text, run_qfit


def test_simulate_writes_plot_and_measurements(tmp_path):
    (tmp_path / "p.qfp").write_text(oscillator_text())
    out = run_qfit("simulate", tmp_path / "p.qfp", "--write-measurements", tmp_path / "data", "-t", "1e-11",
                   check=True)
    assert f"wrote {tmp_path / 'p.sim.plot'}" in out.stdout
    assert f"wrote {tmp_path / 'data' / 'x.txt'} (1001 samples)" in out.stdout
    plot = np.loadtxt(tmp_path / "p.sim.plot")
    header = (tmp_path / "p.sim.plot").read_text().splitlines()[1]
    assert header == ("# columns: 1:time[s] 2:x[m] 3:v[m/s] 4:position[m] 5:spring_force[N] "
                      "6:observed_position[m] 7:observed_spring_force[N]")
    # 10 intervals x 1000 samples + the final time
    assert plot.shape == (10001, 7)
    assert np.allclose(plot[:, 0], np.linspace(0, 10, 10001), atol=1e-12)
    assert plot[0, 1] == 1.0 and plot[0, 2] == 0.0
    # without the data (simulate ran before they existed) the observed columns are NaN
    assert np.all(np.isnan(plot[:, 5]))
    # noise-free data: xi(tau) = z(tau + d) - o with d = 0.02, o = 0.05
    x = np.loadtxt(tmp_path / "data" / "x.txt")
    rows = np.arange(0, 981) * 10 + 20           # plot rows at tau + d
    assert np.allclose(x[:981], plot[rows, 3] - 0.05, atol=1e-9)
    # the second run sees the data, shifted back by delay and offset
    run_qfit("simulate", tmp_path / "p.qfp", "-t", "1e-11", check=True)
    again = np.loadtxt(tmp_path / "p.sim.plot")
    inside = ~np.isnan(again[:, 5])
    assert inside.sum() > 9000
    # at the sample times exactly; in between the display interpolates linearly
    on_samples = np.zeros(len(again), bool)
    on_samples[20:9990:10] = True
    assert np.allclose(again[on_samples, 5], again[on_samples, 3], atol=1e-9)
    assert np.allclose(again[inside, 5], again[inside, 3], atol=1e-3)


def test_noise_is_reproducible_and_has_the_requested_level(tmp_path):
    (tmp_path / "p.qfp").write_text(oscillator_text())
    clean = tmp_path / "clean" / "data"
    run_qfit("simulate", tmp_path / "p.qfp", "--write-measurements", clean, check=True)
    runs = []
    for name in ("a", "b"):
        run_qfit("simulate", tmp_path / "p.qfp", "--write-measurements", tmp_path / name,
                 "--noise", "0.01", "--seed", "42", check=True)
        runs.append((tmp_path / name / "x.txt").read_bytes())
    assert runs[0] == runs[1]
    run_qfit("simulate", tmp_path / "p.qfp", "--write-measurements", tmp_path / "c",
             "--noise", "0.01", "--seed", "43", check=True)
    assert (tmp_path / "c" / "x.txt").read_bytes() != runs[0]
    x0 = np.loadtxt(clean / "x.txt")
    x1 = np.loadtxt(tmp_path / "a" / "x.txt")
    noise = x1 - x0
    assert abs(noise.std() / (0.01 * np.ptp(x0)) - 1) < 0.1
    assert abs(noise.mean()) < 4 * noise.std() / np.sqrt(noise.size)


def test_bad_noise_option(tmp_path):
    (tmp_path / "p.qfp").write_text(oscillator_text())
    out = run_qfit("simulate", tmp_path / "p.qfp", "--noise", "-1")
    assert out.returncode == 2 and "--noise must be a finite number >= 0, got -1" in out.stderr


def test_missing_control_file_points_into_the_project(tmp_path):
    from fitkit import copy_models

    copy_models(tmp_path)
    (tmp_path / "p.qfp").write_text("""\
model = models/decay.py:DrivenDecay
timing: 1
  0 1 1
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c - 0 0 5 inf 1 y
params: 2
  0 k - 0 1 10 inf 1 n
  1 b - 0 1 10 inf 1 n
controls: 1
  0 u - nope.txt n 0.01
outputs: 1
  0 z_c - z.txt n 0.1 1 0 y
""")
    out = run_qfit("simulate", tmp_path / "p.qfp")
    assert out.returncode == 2
    assert out.stderr.startswith(f"qfit: error: {tmp_path / 'p.qfp'}:12:9: data file of control "
                                 f"'u' not found")
