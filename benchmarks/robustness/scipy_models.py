"""The robustness families' models for the scipy peer (``benchmarks/peers/
peer_scipy.py``) and for the reference evaluator.

peer_scipy knows its own models by a key in ``SMOOTH`` (scalar right-hand
sides for one trajectory) and the switched ``SmallPowertrain``.  This module
adds

* hand-written scalar right-hand sides for the smooth families (gasoil,
  lotka, pinene), so scipy pays no per-call numpy overhead of qfit's batched
  model interface;
* for any other key, the family's qfit model itself with a batch of one:
  smooth models as a ``SMOOTH`` entry, switched models (the dead-zone
  oscillator) through peer_scipy's event-restarted ``SwitchedSimulator``
  with that model in place of the powertrain.

``simulator(spec, controls)`` picks the simulator for a spec; ``install()``
makes ``peer_scipy.main`` use it.  The qfit model is named in the spec by
``model_source`` and ``model_base`` (added by run.py to spec.py's layout).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "peers"))

import peer_scipy  # noqa: E402


def gasoil_rhs(t, x, p, u):
    y1, y2 = x
    k1, k2, k3 = p
    return [-(k1 + k3) * y1 * y1, k1 * y1 * y1 - k2 * y2]


def lotka_rhs(t, x, p, u):
    prey, predator = x
    alpha, beta, delta, gamma = p
    return [alpha * prey - beta * prey * predator, delta * prey * predator - gamma * predator]


def pinene_rhs(t, x, p, u):
    y1, y2, y3, y4, y5 = x
    p1, p2, p3, p4, p5 = p
    return [-(p1 + p2) * y1, p1 * y1, p2 * y1 - (p3 + p4) * y3 + p5 * y5, p3 * y3,
            p4 * y3 - p5 * y5]


def all_states(t, x, p, u):
    return np.asarray(x)


SCALAR_MODELS = {"gasoil": (gasoil_rhs, all_states), "lotka": (lotka_rhs, all_states),
                 "pinene": (pinene_rhs, all_states)}

_SMOOTH_SIMULATOR = peer_scipy.SmoothSimulator


def load_qfit_model(spec):
    from qfit.models.registry import load_model

    return load_model(spec["model_source"], Path(spec["model_base"]))


def batch_of_one(model):
    """(rhs, out) in peer_scipy's scalar convention over a qfit model."""
    one = np.zeros(1)

    def rhs(t, x, p, u):
        uu = np.asarray(u, float).reshape(-1, 1)
        one[0] = t
        return model.eval_rhs(one, np.asarray(x, float)[:, None], np.asarray(p, float)[:, None],
                              uu)[:, 0]

    def out(t, x, p, u):
        t = np.asarray(t, float)
        uu = np.zeros((0, t.size)) if u is None else np.asarray(u, float)
        P = np.repeat(np.asarray(p, float)[:, None], t.size, axis=1)
        return model.eval_output(t, np.asarray(x, float), P, uu)

    return rhs, out


class QfitSwitchedSimulator(peer_scipy.SwitchedSimulator):
    """peer_scipy's event-restarted integration over any switched qfit model."""

    def __init__(self, spec, controls, model):
        self.model = model
        self.controls = controls
        self.T = spec["nodes"][-1]
        self.rtol = self.atol = spec["tol"]
        self.switches = 0


def simulator(spec, controls):
    key = spec["model"]
    if key == "powertrain":
        return peer_scipy.SwitchedSimulator(spec, controls)
    if key in SCALAR_MODELS:
        peer_scipy.SMOOTH.setdefault(key, SCALAR_MODELS[key])
    if key not in peer_scipy.SMOOTH:
        model = load_qfit_model(spec)
        if model.switches:
            return QfitSwitchedSimulator(spec, controls, model)
        peer_scipy.SMOOTH[key] = batch_of_one(model)
    return _SMOOTH_SIMULATOR(spec, controls)


def _definitions(path: Path, names) -> str:
    """The source text of the named top-level functions and classes of
    ``path`` as the file is now (parsed afresh, so a file edited while a run
    is under way is hashed as the next subprocess will execute it)."""
    import ast

    text = path.read_text()
    found = {node.name: ast.get_source_segment(text, node) for node in ast.parse(text).body
             if isinstance(node, (ast.FunctionDef, ast.ClassDef))}
    missing = [n for n in names if n not in found]
    if missing:
        raise SystemExit(f"{path.name} has no {', '.join(missing)}")
    return "\0".join(f"{n}\0{found[n]}" for n in names)


def code_hash(key: str) -> str:
    """A digest of the code a scipy run (and a reference evaluation) of model
    ``key`` executes: peer_scipy's driver and simulators, the model's
    functions and this module's glue -- not whole files, so that adding a
    model to peer_scipy.py does not invalidate the cached runs of the others."""
    import hashlib

    import scipy

    peer = ["main", "Controls", "SmoothSimulator", "SwitchedSimulator"]
    glue = ["simulator", "install"]
    if key in peer_scipy.SMOOTH:
        peer += [f.__name__ for f in peer_scipy.SMOOTH[key]]
    elif key in SCALAR_MODELS:
        glue += [f.__name__ for f in SCALAR_MODELS[key]]
    elif key != "powertrain":
        glue += ["load_qfit_model", "batch_of_one", "QfitSwitchedSimulator"]
    text = (_definitions(Path(peer_scipy.__file__), peer) + "\0"
            + _definitions(Path(__file__), glue)
            + f"\0scipy {scipy.__version__} numpy {np.__version__}")
    return hashlib.sha256(text.encode()).hexdigest()


def install():
    """Let peer_scipy.main build its simulator with :func:`simulator` (main
    calls ``SmoothSimulator(spec, controls)`` for every key but the powertrain)."""
    peer_scipy.SmoothSimulator = simulator
