"""Two small experiments of one model for the joint-fit tests: a decay driven
by its control and by cos(t) (tests/models/decay.py:ForcedDecay), shared k
and a, each experiment with its own b, initial state, control and offset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fitkit import copy_models, make_data

EXPERIMENT = """\
model = {model}
timing: 1
  0 {T} {n}
objective: 1
  0 LSQ - 0 1 1 0
states: 1
  0 c mol 0 {c0} 5 inf 1 {fix_c}
params: 3
  0 k 1/s 0.01 {k} 10 inf 1 {fix}
  1 b - 0 {b} 10 inf 1 {fix}
  2 a - -5 {a} 5 inf 1 {fix}
controls: 1
  0 u - u.txt n 0.01
outputs: 1
  0 z_c mol z.txt n 0.02 0.001 0 y
geometry: 1
  0 0 0 0 y -1 {o} 1 {fix_o}
"""

JOINT = """\
model = models/decay.py:ForcedDecay
experiments: {n}
** name file
{rows}
params: 2
** name unit min init max sigma sca fix
  0 k 1/s 0.01 1 10 inf 1 n
  1 a - -5 0.3 5 inf 1 n
"""

MODEL = "../models/decay.py:ForcedDecay"
TRUTH = {"k": 2.0, "a": 0.7}
#: name -> (horizon, initial state, b, offset, control)
EXPERIMENTS = {
    "one": (4, 0.5, 1.5, 0.05, lambda t: np.sin(3 * t)),
    "two": (3, 2.0, 0.8, -0.1, lambda t: (t > 1).astype(float)),
    "three": (5, 1.0, 1.2, 0.02, lambda t: np.cos(2 * t) ** 2),
}
#: the experiments of the joint project the tests share
PAIR = ("one", "two")


def experiment_text(T, c0, b, o, *, start: bool) -> str:
    """The truth project (everything fixed at its value) or the fit's
    (``start``: everything free, from wrong values)."""
    if start:
        return EXPERIMENT.format(model=MODEL, T=T, n=T, c0=c0 * 1.2, fix_c="n", k=1.0, b=1.0,
                                 a=0.3, fix="n", o=0, fix_o="n")
    return EXPERIMENT.format(model=MODEL, T=T, n=T, c0=c0, fix_c="y", b=b, fix="y", o=o,
                             fix_o="y", **TRUTH)


def make_experiments(root: Path, names=PAIR, noise=0.001) -> Path:
    """The experiments' folders (data, fit.qfp) and joint.qfp in ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    copy_models(root)
    for seed, name in enumerate(names):
        T, c0, b, o, control = EXPERIMENTS[name]
        folder = root / name
        folder.mkdir(exist_ok=True)
        t = np.arange(int(round(T / 0.01)) + 1) * 0.01
        (folder / "u.txt").write_text("".join(f"{float(v)!r}\n" for v in control(t)))
        make_data(folder, experiment_text(T, c0, b, o, start=False), noise=noise, seed=seed + 1)
        (folder / "fit.qfp").write_text(experiment_text(T, c0, b, o, start=True))
    rows = "\n".join(f"  {i} {name} {name}/fit.qfp" for i, name in enumerate(names))
    (root / "joint.qfp").write_text(JOINT.format(n=len(names), rows=rows))
    return root / "joint.qfp"
