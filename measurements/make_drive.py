#!/usr/bin/env python3
"""Make the synthetic test-track drive of the demo (seed 5.4.1, Fig. 5.1).

**All data in this folder are synthetic.**  The seed's measurements from the
test track (a Mercedes C-Class) are not published, so this script invents a
drive of the same shape and simulates the reduced powertrain model
``SmallPowertrain`` with known "true" parameters through it:

1. The control: effective engine torque ``M_mot_calc.txt`` sampled at
   100 Hz over 37.0 s -- rolling at about 52 km/h in 3rd gear with a
   neutral torque of 18 Nm, then four acceleration phases (tip-in with a
   0.12 s ramp, 2.5-4 s of 110-165 Nm, tip-out into 1.5 s of -20 Nm engine
   braking) at increasing speed, 52 -> 77 km/h, plus a 0.5 Nm ripple.
2. The truth project ``drive_truth.qfp`` (written here): every parameter at
   its true value, the initial state the quasi-steady operating point at
   14.34 m/s (Tab. 5.1) and 18 Nm, the outputs at the seed's sample rates
   (Tab. 5.5) and the true signal geometry: the wheel speed lags by 31 ms and
   the car speed by 2 ms (delays -0.031 s and -0.002 s: a negative delay
   means the measurement lags the model), the side-shaft torque sensor reads
   15 Nm low (offset +15 Nm).
3. qfit's own simulation (:func:`qfit.simulate.simulate` and
   :func:`qfit.simulate.synthetic_measurements`, what ``qfit simulate
   --write-measurements`` calls) samples each output at its rate with that
   geometry, then this script adds white Gaussian noise of a fixed standard
   deviation per output (:data:`NOISE`, in the output's unit; numpy PCG64,
   seed :data:`SEED`) and writes one value per line with 7 significant digits.

True parameters (:data:`TRUE_PARAMS`; they are the synthetic defaults of
:class:`qfit.models.powertrain.SmallPowertrain`, chosen there so that the
eigenvalue analysis gives the oscillation modes of the seed's Tab. 5.7)::

    p_i_g      1.6       -        gear ratio (3rd gear)
    p_i_tr     3.07      -        axle ratio
    p_eta_g    0.97      -        gearbox efficiency
    p_eta_tr   0.97      -        transmission efficiency
    p_k_dmf_p  500       Nm/rad   DMF spring, traction side
    p_k_dmf_m  340       Nm/rad   DMF spring, coast side
    p_p_dmf    0.005     rad      DMF play (half-width)
    p_d_dmf    5         Nm s/rad DMF spring damping
    p_d_dmf2   0.01      Nm s/rad DMF secondary friction
    p_J_dmf2   0.065     kg m^2   DMF secondary + clutch + gearbox input
    p_c_ss     7500      Nm/rad   side shafts
    p_d_ss     8         Nm s/rad side shaft damping
    p_p_ss     0.003     rad      side shaft play (half-width)
    p_d_wh     0.5       Nm s/rad wheel bearing friction
    p_J_wh     2         kg m^2   rear wheels
    p_mu_roll  0.012     -        rolling resistance
    p_r_tyre   0.31      m        rear tyre radius
    p_A_car    2.2       m^2      frontal area
    p_m_car    1600      kg       car mass
    p_J_dmf1   0.1       kg m^2   DMF primary

    delay(z_v_wh) = -0.031 s, delay(z_v_car) = -0.002 s,
    offset(z_M_ss) = +15 Nm, every other delay and offset 0.

The same drive in two more forms
--------------------------------
Besides the text files, the script writes the drive as a logger or a lab
script would record it (:data:`FORMS`; ``--forms`` picks them).  Channels are
named by the stems of the text files (``M_mot_calc``, ``M_cs``, ``M_ss``,
``ax_car``, ``n_cs``, ``n_mot_avg``, ``n_ss``, ``v_wh_front_avg``,
``v_wh_rear_avg``), each at its own rate, and hold exactly the numbers of the
text files (the written text parsed back, not the unrounded simulation):

* ``drive.csv`` (:mod:`qfit.io.csvdata`): time column ``t`` first, sample i
  of a channel at time i * sampletime from 0 (the text files' convention);
  the rows are the union of the rates, a channel's field is empty where it
  has no sample.
* ``drive.mf4`` (ASAM MDF 4.10 through ``asammdf``, float64): one channel
  group per sample rate (1 ms, 10 ms, 20 ms), as a logger records CAN/ECU
  rasters.  The recording's time runs from 0 and the drive starts at
  :data:`T0` = 12 s: sample i of the drive sits at T0 + i * sampletime.  The
  12 s before it are pre-roll at the truth initial state: every channel
  holds its value at t = 0 (the control its text value, each output its
  noise-free simulated value) plus noise of the drive's level (:data:`NOISE`,
  :data:`RIPPLE`; PCG64 seed :data:`PREROLL_SEED`), 7 significant digits.
  The engine speed (:data:`RAW_CHANNELS`) is stored as a CAN bus carries
  it, in counts of 0.125 rpm (J1939's resolution: text value / 0.125), so a
  project reading it in rpm needs the gain 0.125 (a power of two: the
  product gives back the very samples of the text file); every other
  channel holds the text value in the text file's unit.  The header's start time and the file history's time are fixed
  (:data:`RECORDING_START`), so the file is byte-identical on every run.

The script is deterministic: running it again rewrites identical files.
Run from anywhere: ``python measurements/make_drive.py [--out DIR]
[--duration S] [--no-noise] [--forms csv,mf4]``; without ``asammdf``
installed it says so and writes everything but ``drive.mf4``.  The tests
import it (:func:`generate`) to make short noise-free drives of their own.
"""

from __future__ import annotations

import argparse
import io
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import NamedTuple

import numpy as np

HERE = Path(__file__).resolve().parent
DURATION = 37.0
CONTROL_DT = 0.01
SEED = 20050701
#: neutral engine torque [Nm] (about what holds the speed) and the overrun
#: torque after a tip-out
NEUTRAL = 18.0
OVERRUN = -20.0
RAMP = 0.12
#: (tip-in time [s], duration [s], torque [Nm]) of the four phases
PHASES = ((2.0, 3.0, 110.0), (10.5, 3.5, 130.0), (19.0, 2.5, 150.0), (27.0, 4.0, 165.0))
OVERRUN_TIME = 1.5
RIPPLE = 0.5
V0 = 14.34          # m/s, Tab. 5.1

TRUE_PARAMS = {
    "p_i_g": 1.6, "p_i_tr": 3.07, "p_eta_g": 0.97, "p_eta_tr": 0.97,
    "p_k_dmf_p": 500.0, "p_k_dmf_m": 340.0, "p_p_dmf": 0.005, "p_d_dmf": 5.0,
    "p_d_dmf2": 0.01, "p_J_dmf2": 0.065, "p_c_ss": 7500.0, "p_d_ss": 8.0,
    "p_p_ss": 0.003, "p_d_wh": 0.5, "p_J_wh": 2.0, "p_mu_roll": 0.012,
    "p_r_tyre": 0.31, "p_A_car": 2.2, "p_m_car": 1600.0, "p_J_dmf1": 0.1,
}

#: output name -> (unit, file, sample time [s], noise std dev [unit],
#: true delay [s], true offset [unit]); files named as in Listing A.2
OUTPUTS = {
    "z_M_cs": ("Nm", "M_cs.txt", 0.001, 2.0, 0.0, 0.0),
    "z_M_ss": ("Nm", "M_ss.txt", 0.001, 5.0, 0.0, 15.0),
    "z_a_car": ("m/s^2", "ax_car.txt", 0.001, 0.25, 0.0, 0.0),
    "z_n_cs": ("rpm", "n_cs.txt", 0.001, 2.0, 0.0, 0.0),
    "z_n_mot": ("rpm", "n_mot_avg.txt", 0.01, 1.5, 0.0, 0.0),
    "z_n_ss": ("rpm", "n_ss.txt", 0.001, 0.5, 0.0, 0.0),
    "z_v_car": ("km/h", "v_wh_front_avg.txt", 0.02, 0.03, -0.002, 0.0),
    "z_v_wh": ("km/h", "v_wh_rear_avg.txt", 0.02, 0.03, -0.031, 0.0),
}
NOISE = {name: row[3] for name, row in OUTPUTS.items()}
TRUE_DELAYS = {name: row[4] for name, row in OUTPUTS.items()}
TRUE_OFFSETS = {name: row[5] for name, row in OUTPUTS.items()}
CONTROL_FILE = "M_mot_calc.txt"
TRUTH_PROJECT = "drive_truth.qfp"

#: the multi-channel forms of the drive and their files
FORMS = ("csv", "mf4")
CSV_FILE = "drive.csv"
MDF_FILE = "drive.mf4"
#: [s] recording time at which the drive starts in drive.mf4 (pre-roll before)
T0 = 12.0
#: channels stored in drive.mf4 as bus counts: name -> physical unit per count
#: (rpm in the text files and drive.csv)
RAW_CHANNELS = {"n_mot_avg": 0.125}
PREROLL_SEED = SEED + 2
#: the recording's start in the MDF header (and its file history)
RECORDING_START = datetime(2005, 7, 1, 10, 0, 0, tzinfo=timezone.utc)
#: channel name (text file stem) -> comment in drive.mf4
CHANNEL_COMMENTS = {
    "M_mot_calc": "effective engine torque, ECU calculated (control u_M_mot)",
    "M_cs": "cardan shaft torque (output z_M_cs)",
    "M_ss": "side shaft torque (output z_M_ss)",
    "ax_car": "longitudinal acceleration (output z_a_car)",
    "n_cs": "cardan shaft speed (output z_n_cs)",
    "n_mot_avg": "engine speed (output z_n_mot)",
    "n_ss": "side shaft speed (output z_n_ss)",
    "v_wh_front_avg": "front wheel speed, average = car speed (output z_v_car)",
    "v_wh_rear_avg": "rear wheel speed, average (output z_v_wh)",
}


class Drive(NamedTuple):
    """One synthetic drive: where its files go (relative to this folder), its
    length, start speed, gear, torque phases (tip-in time, duration, torque,
    overrun time after it), its true signal geometry and its noise seed."""
    name: str
    folder: str
    duration: float
    v0: float
    gear: float
    phases: tuple
    delays: dict
    offsets: dict
    seed: int


#: the demo's drive: four tip-ins in 3rd gear
TIPIN = Drive("tipin", ".", DURATION, V0, TRUE_PARAMS["p_i_g"],
              tuple(phase + (OVERRUN_TIME,) for phase in PHASES), TRUE_DELAYS, TRUE_OFFSETS,
              SEED)
#: the second drive of the joint demo (projects/two_drives.qfp): 2nd gear from
#: 40 km/h, two tip-ins, then 10 s of coasting in overrun; its own sensor lags
#: and torque-sensor offset (a different day, another logger setup)
COAST = Drive("coast", "coast", 20.0, 11.0, 2.3,
              ((1.5, 2.5, 90.0, OVERRUN_TIME), (6.0, 3.0, 140.0, 11.0)),
              {**TRUE_DELAYS, "z_v_car": -0.005, "z_v_wh": -0.045},
              {**TRUE_OFFSETS, "z_M_ss": 8.0}, SEED + 10)
DRIVES = {drive.name: drive for drive in (TIPIN, COAST)}


def drive_params(drive: Drive) -> dict[str, float]:
    """The true parameters of a drive: the car's, in the drive's gear."""
    return {**TRUE_PARAMS, "p_i_g": drive.gear}


class Channel(NamedTuple):
    """One channel of the drive as its text file holds it (a NamedTuple: the
    tests load this script without registering it in ``sys.modules``)."""
    name: str               # text file stem
    unit: str               # unit of the text file
    sample_time: float
    values: np.ndarray      # exactly the numbers of the text file
    level: float            # value at t = 0 without noise: the pre-roll level
    noise: float            # noise std dev of the drive [unit]


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def engine_torque(duration: float = DURATION, ripple: bool = True,
                  drive: Drive = TIPIN) -> np.ndarray:
    """Engine torque samples [Nm] at 0, CONTROL_DT, ..., duration."""
    t = np.arange(int(round(duration / CONTROL_DT)) + 1) * CONTROL_DT
    m = np.full(t.size, NEUTRAL)
    for start, length, level, overrun_time in drive.phases:
        # the torque sags a little over each phase (rising engine speed)
        hold = level * (1.0 - 0.04 * np.clip((t - start) / length, 0.0, 1.0))
        on = _smoothstep((t - start) / RAMP) - _smoothstep((t - start - length) / RAMP)
        m += (hold - NEUTRAL) * on
        off = (_smoothstep((t - start - length) / RAMP)
               - _smoothstep((t - start - length - overrun_time) / (4 * RAMP)))
        m += (OVERRUN - NEUTRAL) * off
    if ripple:
        rng = np.random.Generator(np.random.PCG64(drive.seed + 1))
        m += rng.normal(0.0, RIPPLE, t.size)
    return m


def initial_state(m0: float, drive: Drive = TIPIN) -> dict[str, float]:
    """Quasi-steady operating point at the drive's start speed under engine torque m0."""
    from qfit.models.powertrain import SmallPowertrain

    model = SmallPowertrain()
    x, _ = model.quasi_steady_state(drive.v0, m0, model.param_vector(**drive_params(drive)))
    return dict(zip(model.states, (float(v) for v in x)))


def truth_project_text(duration: float, states: dict[str, float], drive: Drive = TIPIN) -> str:
    """The truth project: every unknown fixed at its true value."""
    from qfit.models.powertrain import SmallPowertrain

    model = SmallPowertrain()
    units = model.units
    n_int = max(1, int(round(duration)))
    lines = ["** TRUTH project of the synthetic drive (written by make_drive.py; do not",
             "** edit): every parameter, initial state, delay and offset at the value the",
             "** synthetic measurements were made with.  Synthetic values, not a real car.",
             "model = SmallPowertrain", "",
             "timing: 1", f"   0 {duration!r} {n_int}", "",
             "objective: 1", "   0 LSQ - 0 1 1 0", "",
             f"states: {len(model.states)}"]
    for i, name in enumerate(model.states):
        v = states[name]
        lines.append(f"   {i} {name} {units[name]} {v!r} {v!r} {v!r} inf 1 y")
    lines += ["", f"params: {len(model.params)}"]
    for i, name in enumerate(model.params):
        v = drive_params(drive)[name]
        lines.append(f"   {i} {name} {units[name].replace(' ', '')} {v!r} {v!r} {v!r} inf "
                     f"{v!r} y")
    lines += ["", "controls: 1", f"   0 u_M_mot Nm {CONTROL_FILE} n {CONTROL_DT!r}", "",
              f"outputs: {len(OUTPUTS)}"]
    for i, (name, (unit, file, dt, noise, _, _)) in enumerate(OUTPUTS.items()):
        lines.append(f"   {i} {name} {unit} {file} n {dt!r} {noise!r} 0 y")
    lines += ["", f"geometry: {len(OUTPUTS)}"]
    for i, name in enumerate(OUTPUTS):
        d, o = drive.delays[name], drive.offsets[name]
        lines.append(f"   {i} {d!r} {d!r} {d!r} y {o!r} {o!r} {o!r} y")
    return "\n".join(lines) + "\n"


def format_values(values) -> str:
    """One value per line, 7 significant digits."""
    return "".join(f"{float(v):.7g}\n" for v in values)


def write_values(path: Path, values) -> np.ndarray:
    """Write ``values`` one per line; return the numbers the file now holds."""
    from qfit.atomic import write_text_atomic

    text = format_values(values)
    write_text_atomic(path, text)
    return np.array([float(v) for v in text.split()])


def generate(out: Path = HERE, duration: float | None = None, noise: bool = True,
             rtol: float = 1e-10, forms=(), drive: Drive = TIPIN) -> dict[str, np.ndarray]:
    """Write the control, truth project and measurements of ``drive`` into
    ``out``, and the multi-channel ``forms`` (of :data:`FORMS`); return
    {output name: values written}.  ``duration``: the drive's own by default."""
    from qfit import api
    from qfit.atomic import write_text_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    duration = drive.duration if duration is None else duration
    torque = engine_torque(duration, ripple=True, drive=drive)
    channels = [Channel(Path(CONTROL_FILE).stem, "Nm", CONTROL_DT,
                        write_values(out / CONTROL_FILE, torque),
                        float(f"{torque[0]:.7g}"), RIPPLE if noise else 0.0)]
    # the initial state sees the control file's value (7 digits) at t = 0
    states = initial_state(float(f"{torque[0]:.7g}"), drive)
    write_text_atomic(out / TRUTH_PROJECT, truth_project_text(duration, states, drive))
    project = api.load_project(out / TRUTH_PROJECT, check_files=False)
    problem = api.load_problem(project, simulation=True)
    clean = api.simulate(problem, rtol=rtol, per_interval=1).measurements(problem, noise=0.0)
    rng = np.random.Generator(np.random.PCG64(drive.seed))
    written = {}
    for i, row in enumerate(project.outputs):
        values = clean[i]
        if noise:
            values = values + rng.normal(0.0, NOISE[row.name], size=values.size)
        unit, file, dt, sigma = OUTPUTS[row.name][:4]
        channels.append(Channel(Path(file).stem, unit, dt, write_values(out / row.file, values),
                                float(clean[i][0]), sigma if noise else 0.0))
        written[row.name] = values
    if "csv" in forms:
        write_drive_csv(out / CSV_FILE, channels)
    if "mf4" in forms:
        write_drive_mdf(out / MDF_FILE, channels)
    return written


def write_drive_csv(path: Path, channels: list[Channel]) -> Path:
    """The drive as one CSV table, sample i of a channel at i * sample_time."""
    from qfit.io.csvdata import write_csv

    return write_csv(path, [(c.name, np.arange(c.values.size) * c.sample_time, c.values)
                            for c in channels])


def preroll(channels: list[Channel]) -> dict[str, np.ndarray]:
    """{channel: the T0 seconds before the drive}: its t = 0 level plus noise."""
    rng = np.random.Generator(np.random.PCG64(PREROLL_SEED))
    before = {}
    for c in channels:
        n = int(round(T0 / c.sample_time))
        values = c.level + rng.normal(0.0, 1.0, n) * c.noise
        before[c.name] = np.array([float(f"{v:.7g}") for v in values])
    return before


def mdf_signals(channels: list[Channel]) -> dict[float, list]:
    """{sample time: asammdf Signals of the recording}, pre-roll then drive."""
    from asammdf import Signal

    before = preroll(channels)
    rasters: dict[float, list] = {}
    for c in channels:
        n_pre = before[c.name].size
        times = np.concatenate((np.arange(n_pre) * c.sample_time,
                                T0 + np.arange(c.values.size) * c.sample_time))
        values = np.concatenate((before[c.name], c.values))
        unit = c.unit
        if c.name in RAW_CHANNELS:
            values, unit = values / RAW_CHANNELS[c.name], f"{RAW_CHANNELS[c.name]:g} {unit}"
        rasters.setdefault(c.sample_time, []).append(Signal(
            values.astype(np.float64), times, name=c.name, unit=unit,
            comment=CHANNEL_COMMENTS[c.name]))
    return dict(sorted(rasters.items()))


def write_drive_mdf(path: Path, channels: list[Channel]) -> Path:
    """The drive as an MDF 4 recording (see the module docstring), atomically."""
    from asammdf import MDF
    from asammdf.blocks.v4_blocks import FileHistory

    from qfit.atomic import write_atomic

    mdf = MDF(version="4.10")
    mdf.header.start_time = RECORDING_START
    mdf.header.author = "qfit measurements/make_drive.py"
    mdf.header.project = "qfit demo"
    mdf.header.subject = "synthetic test-track drive (not a real car)"
    mdf.header.comment = (f"Synthetic drive of the qfit demo: pre-roll from 0 s, the drive "
                          f"from T0 = {T0!r} s.  Engine speed n_mot_avg in counts of 0.125 rpm.")
    history = FileHistory()
    history.time_stamp = RECORDING_START
    history.comment = ("<FHcomment><TX>created</TX><tool_id>qfit make_drive.py</tool_id>"
                       "<tool_vendor>qfit</tool_vendor><tool_version>1</tool_version>"
                       "</FHcomment>")
    mdf.file_history.append(history)
    for dt, signals in mdf_signals(channels).items():
        ms = f"{dt * 1000:g} ms"
        mdf.append(signals, acq_name=f"raster {ms}", comment=f"{ms} raster",
                   common_timebase=True)
    buffer = io.BytesIO()
    mdf.save(buffer, add_history_block=False)
    mdf.close()
    return write_atomic(path, lambda handle: handle.write(buffer.getvalue()), binary=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(HERE), help="folder for the files (default: here)")
    parser.add_argument("--drive", choices=(*DRIVES, "all"), default="all",
                        help="which drive to write (default all; each into its folder "
                             "below --out)")
    parser.add_argument("--duration", type=float, default=None,
                        help="seconds (default: the drive's own, 37 and 20)")
    parser.add_argument("--no-noise", action="store_true", help="write noise-free data")
    parser.add_argument("--forms", default=",".join(FORMS),
                        help=f"multi-channel files to write besides the text files, of "
                             f"{','.join(FORMS)} (default all; '' for none)")
    args = parser.parse_args(argv)
    forms = [f for f in args.forms.split(",") if f]
    unknown = sorted(set(forms) - set(FORMS))
    if unknown:
        parser.error(f"--forms: unknown form {unknown[0]!r}; choose from {','.join(FORMS)}")
    if "mf4" in forms and not _have_asammdf():
        print(f"note: asammdf is not installed, so {MDF_FILE} is not written "
              "(pip install 'asammdf>=7.4')")
        forms.remove("mf4")
    drives = DRIVES.values() if args.drive == "all" else [DRIVES[args.drive]]
    for drive in drives:
        folder = Path(args.out) / drive.folder
        written = generate(folder, args.duration, noise=not args.no_noise,
                           forms=forms if drive is TIPIN else (), drive=drive)
        for name, values in written.items():
            print(f"{drive.name}: {name}: {drive.folder}/{OUTPUTS[name][1]}, "
                  f"{values.size} samples")
    for form in forms:
        path = Path(args.out) / (CSV_FILE if form == "csv" else MDF_FILE)
        print(f"{path.name}: {path.stat().st_size} bytes")
    return 0


def _have_asammdf() -> bool:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    sys.exit(main())
