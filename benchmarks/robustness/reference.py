"""The one reference evaluator that judges every tool's final estimate.

    python reference.py SPEC.json VALUES.json      # prints {"objective": ...}

Single shooting over the whole horizon from the estimated initial state
(scipy ``solve_ivp`` RK45, dense output, rtol = atol = 1e-10; switched
models by terminal events and restarts), through the simulators of the scipy
peer (scipy_models.simulator), then

    F = 1/2 sum_ij r_ij^2,   r_ij = w_ij / sigma_i (z_i(tau_j + d_i) - xi_i(tau_j) - o_i)

on exactly the residual samples and weights of the spec (qfit's own
selection, spec.py).  This is the objective of a *continuous* trajectory at
the estimate, independent of either tool's own objective (qfit's
multiple-shooting objective can sit below it while matching conditions are
open).  A failed integration gives F = inf.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

import scipy_models

REFERENCE_TOL = 1e-10


class ReferenceEvaluator:
    def __init__(self, spec: dict, tol: float = REFERENCE_TOL):
        spec = dict(spec, tol=tol)
        self.spec = spec
        self.sim = scipy_models.simulator(spec, scipy_models.peer_scipy.Controls(spec))
        self.T = spec["nodes"][-1]
        self.outputs = spec["outputs"]
        self.observed = [np.loadtxt(o["file"], ndmin=1)[np.asarray(o["index"], dtype=int)]
                         for o in self.outputs]
        self.taus = [np.asarray(o["index"], dtype=float) * o["sample_time"] for o in self.outputs]
        self.factors = [np.asarray(o["factor"], float) for o in self.outputs]

    def unpack(self, values: dict):
        """Initial state, parameters, delays and offsets: the estimate where
        it has a value, the spec's (fixed) start value elsewhere."""
        x0 = np.array([values.get(s["name"], s["init"]) for s in self.spec["states"]], float)
        p = np.array([values.get(q["name"], q["init"]) for q in self.spec["params"]], float)
        d = [values.get(f"delay({o['name']})", o["delay"]["init"]) for o in self.outputs]
        off = [values.get(f"offset({o['name']})", o["offset"]["init"]) for o in self.outputs]
        return x0, p, d, off

    def residuals(self, values: dict):
        x0, p, d, off = self.unpack(values)
        times = [np.clip(tau + d[i], 0.0, self.T) for i, tau in enumerate(self.taus)]
        z = self.sim.outputs(x0, p, np.concatenate(times))
        if z is None or not np.all(np.isfinite(z)):
            return None
        parts, start = [], 0
        for i, o in enumerate(self.outputs):
            n = len(times[i])
            zi = z[o["model_output"], start:start + n]
            parts.append(self.factors[i] * (zi - self.observed[i] - off[i]))
            start += n
        return np.concatenate(parts)

    def objective(self, values: dict) -> float:
        missing = [label for label in self.spec["unknowns"] if label not in values]
        if missing:
            raise ValueError(f"no value for {', '.join(missing)}")
        try:
            r = self.residuals(values)
        except (ArithmeticError, ValueError):
            return math.inf
        return math.inf if r is None else 0.5 * float(r @ r)


def main(spec_path, values_path):
    spec = json.loads(open(spec_path).read())
    values = json.loads(open(values_path).read())
    with np.errstate(all="ignore"):
        objective = ReferenceEvaluator(spec).objective(values)
    print(json.dumps({"objective": objective if math.isfinite(objective) else None}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
