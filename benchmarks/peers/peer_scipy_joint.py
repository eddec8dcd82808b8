"""scipy peer for a joint project (several experiments, shared parameters):
single shooting, ``scipy.optimize.least_squares`` (trf, bounds, x_scale)
over one ``solve_ivp`` per experiment per residual evaluation.

    python peer_scipy_joint.py SPEC.json OUT.json      # SPEC from spec.build_joint_spec

One parameter vector is stacked: the free shared parameters once, then per
experiment its own unknowns (free initial states, local parameters, delays,
offsets) in qfit's order,

    y = (p_sh, y_1, ..., y_E),     r(y) = (r_1(p_sh, y_1), ..., r_E(p_sh, y_E)),

each r_e formed exactly as peer_scipy.py forms the residual of one project
(:class:`peer_scipy.SingleShooting`: r = w/sigma (z(tau + d) - xi(tau) - o)
from a dense RK45 solution at tau + d).  The Jacobian is least_squares'
forward differences over the whole of y (``diff_step=1e-3``, as in
peer_scipy.py): every column costs one simulation of every experiment, also
where an experiment's residuals do not depend on that column.

Writes {objective (1/2 |r|^2), values {qfit's joint label: value},
iterations (Jacobian evaluations), nfev, simulations (solve_ivp runs, one per
experiment per residual evaluation), status, message} to OUT.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peer_scipy import SingleShooting, fit, result_record  # noqa: E402


class JointShooting:
    """The experiments' SingleShooting residuals on one stacked vector
    (module doc): ``columns[e][j]`` is where y_e[j] sits in y."""

    def __init__(self, spec):
        self.shootings = [SingleShooting(e) for e in spec["experiments"]]
        shared = set(spec["shared"])
        position, labels, rows = {}, [], []
        for name in spec["shared"]:
            for shooting in self.shootings:
                row = next((e[2] for e in shooting.entries
                            if e[0] == "param" and e[2]["name"] == name), None)
                if row is not None:
                    position[name] = len(labels)
                    labels.append(name)
                    rows.append(row)
                    break
        self.columns = []
        for e, shooting in zip(spec["experiments"], self.shootings):
            columns = []
            for (kind, _, row), label in zip(shooting.entries, e["unknowns"]):
                if kind == "param" and row["name"] in shared:
                    columns.append(position[row["name"]])
                else:
                    columns.append(len(labels))
                    labels.append(f"{label}[{e['name']}]")
                    rows.append(row)
            self.columns.append(np.array(columns, dtype=np.int64))
        if sorted(labels) != sorted(spec["unknowns"]):
            raise SystemExit(f"stacked unknowns {labels} are not qfit's {spec['unknowns']}")
        self.labels = labels
        column = lambda key: np.array([row[key] for row in rows])
        self.y0, self.lower, self.upper, self.scale = (column(k) for k in
                                                       ("init", "lower", "upper", "scale"))

    @property
    def simulations(self) -> int:
        return sum(shooting.simulations for shooting in self.shootings)

    def residual(self, y):
        return np.concatenate([shooting.residual(y[columns])
                               for shooting, columns in zip(self.shootings, self.columns)])


def main(spec_path, out_path):
    spec = json.loads(open(spec_path).read())
    joint = JointShooting(spec)
    res = fit(joint.residual, joint.y0, joint.lower, joint.upper, joint.scale)
    r = joint.residual(res.x)
    result = result_record(res, r, joint.labels, joint.simulations)
    open(out_path, "w").write(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
