"""Synthetic measurements of the FULL Powertrain on the demo drive.

The demo's data (measurements/, make_drive.py) come from the reduced model,
so the cardan shaft of ``projects/powertrain.qfp`` is not identifiable from
them.  :func:`make` writes data that the full 8-state model itself made, so
that its fit has a truth to recover:

* the control: the demo's engine torque ``measurements/M_mot_calc.txt``
  (100 Hz), cut to ``duration``;
* the truth: :class:`qfit.models.powertrain.Powertrain`'s synthetic defaults
  (seed Tab. 5.6 modes; cardan shaft c_cs = 8000 Nm/rad, d_cs = 45 Nm s/rad,
  real eigenvalues near -620 and -250 1/s) with the DMF primary friction
  d_dmf1 = 0.02 Nm s/rad instead of 0 (an estimate at its bound 0 has no
  interval to check), initial state the quasi-steady operating point at
  14.34 m/s under the first torque sample, and the demo's signal geometry
  (wheel speed 31 ms and car speed 2 ms late, side-shaft torque 15 Nm off);
* the measurements: qfit's own simulation at rtol 1e-10 sampled at the
  demo's rates, plus white Gaussian noise of the demo's levels
  (:data:`NOISE`, PCG64 seed :data:`SEED`), 7 significant digits;
* the fit project ``powertrain_synth.qfp``: ``projects/powertrain.qfp``'s
  unknowns, bounds and start values (its Tab. 5.4 free set, 18 parameters,
  8 initial states, 2 delays) on these data, one shooting interval per
  second, sigma the noise level and no curvature weights, so that the
  reported standard deviations are those of the noise.

``python benchmarks/stiff/powertrain_data.py OUT [--duration S]`` writes
them; the tests and bench_stiff.py call :func:`make` into a temporary folder.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEMO_PROJECT = ROOT / "projects" / "powertrain.qfp"
CONTROL = ROOT / "measurements" / "M_mot_calc.txt"
SEED = 20261217
V0 = 14.34
#: the truth: the model's defaults but for these
TRUTH_OVERRIDES = {"p_d_dmf1": 0.02}
#: output -> (noise std dev in its unit, true delay [s], true offset)
NOISE = {"z_M_cs": 2.0, "z_M_ss": 5.0, "z_a_car": 0.25, "z_n_cs": 2.0, "z_n_mot": 1.5,
         "z_n_ss": 0.5, "z_v_car": 0.03, "z_v_wh": 0.03}
TRUE_DELAYS = {"z_v_car": -0.002, "z_v_wh": -0.031}
TRUE_OFFSETS = {"z_M_ss": 15.0}
FIT_PROJECT = "powertrain_synth.qfp"
TRUTH_PROJECT = "powertrain_synth_truth.qfp"


def truth(duration_torque0: float):
    """(parameters {name: value}, initial states {name: value}, modes)."""
    from qfit.models.powertrain import Powertrain

    model = Powertrain()
    p = model.param_vector(**TRUTH_OVERRIDES)
    x0, sign0 = model.quasi_steady_state(V0, duration_torque0, p)
    return dict(zip(model.params, p)), dict(zip(model.states, x0)), sign0


def _timing(project, duration):
    return (dataclasses.replace(project.timing[0], t_end=float(duration),
                                n_intervals=max(1, int(round(duration)))),)


def _signals(project, out):
    """Controls and outputs read from files in ``out`` named after them,
    sigma the noise level, no curvature weights."""
    controls = tuple(dataclasses.replace(c, file=Path(c.file).name) for c in project.controls)
    outputs = tuple(dataclasses.replace(o, file=o.name + ".txt", sigma=NOISE[o.name],
                                        curvature=0.0) for o in project.outputs)
    return controls, outputs


def _fixed(rows, values):
    return tuple(dataclasses.replace(r, min=values[r.name], init=values[r.name],
                                     max=values[r.name], fix=True) for r in rows)


def _true_geometry(project):
    names = [o.name for o in project.outputs]
    rows = []
    for g, name in zip(project.geometry, names):
        d, o = TRUE_DELAYS.get(name, 0.0), TRUE_OFFSETS.get(name, 0.0)
        rows.append(dataclasses.replace(g, delay_min=d, delay_init=d, delay_max=d, delay_fix=True,
                                        offset_min=o, offset_init=o, offset_max=o,
                                        offset_fix=True))
    return tuple(rows)


def _write_values(path: Path, values) -> None:
    path.write_text("".join(f"{float(v):.7g}\n" for v in values))


def make(out, duration: float = 37.0, noise: bool = True) -> dict:
    """Write the control, the truth project, the measurements and the fit
    project into ``out``; return {"project": fit project path, "truth":
    {unknown label: true value}}."""
    from qfit import api
    from qfit.project.write import format_project

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    demo = api.load_project(DEMO_PROJECT, check_files=False)
    torque = np.loadtxt(CONTROL)[:int(round(duration / 0.01)) + 1]
    _write_values(out / CONTROL.name, torque)
    params, states, _ = truth(float(torque[0]))
    controls, outputs = _signals(demo, out)
    timing = _timing(demo, duration)
    truth_project = dataclasses.replace(
        demo, path=out / TRUTH_PROJECT, timing=timing, states=_fixed(demo.states, states),
        params=_fixed(demo.params, params), controls=controls, outputs=outputs,
        geometry=_true_geometry(demo))
    (out / TRUTH_PROJECT).write_text(format_project(truth_project))
    problem = api.load_problem(api.load_project(out / TRUTH_PROJECT, check_files=False),
                               simulation=True)
    clean = api.simulate(problem, rtol=1e-10, per_interval=1).measurements(problem, noise=0.0)
    rng = np.random.Generator(np.random.PCG64(SEED))
    for i, row in enumerate(outputs):
        values = clean[i]
        if noise:
            values = values + rng.normal(0.0, NOISE[row.name], size=values.size)
        _write_values(out / row.file, values)
    fit_project = dataclasses.replace(demo, path=out / FIT_PROJECT, timing=timing,
                                      controls=controls, outputs=outputs)
    (out / FIT_PROJECT).write_text(format_project(fit_project))
    labels = {**params, **states,
              **{f"delay({name})": d for name, d in TRUE_DELAYS.items()}}
    return {"project": out / FIT_PROJECT, "truth": labels}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--duration", type=float, default=37.0)
    parser.add_argument("--no-noise", action="store_true")
    args = parser.parse_args(argv)
    made = make(args.out, args.duration, noise=not args.no_noise)
    print(f"wrote {made['project']}")


if __name__ == "__main__":
    main()
