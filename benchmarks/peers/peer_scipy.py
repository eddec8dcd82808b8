"""scipy peer: single shooting, ``scipy.optimize.least_squares`` (trf, bounds)
over ``scipy.integrate.solve_ivp`` (RK45) -- the obvious Python way to fit an
ODE model.

    python peer_scipy.py SPEC.json OUT.json

* One forward simulation over the horizon from the unknown initial state per
  residual evaluation, dense output (``dense_output=True``) evaluated at the
  model times tau + d, so the delay is a smooth unknown exactly as in qfit:
  r = w/sigma (z(tau + d) - xi(tau) - o).
* Jacobian by forward differences (least_squares' default '2-point') with
  ``diff_step=1e-3``: with the default step (sqrt(eps) ~ 1.5e-8, relative)
  the differences of an adaptive integration at rtol 1e-8 are mostly
  integrator noise.  Scaling ``x_scale`` = qfit's scales.
* Controls: linear interpolation of the samples (np.interp, held constant
  outside), as qfit sees them.
* Switched models (the powertrain): integrated with solve_ivp events, one
  terminal event per switching function, watching only the crossing that
  leaves the current mode; at an event the mode flips and the integration
  restarts from the event point.  The equations are qfit's SmallPowertrain
  class (its rhs/output/switch with a batch of one), so the model is the same.

Writes {objective (1/2 |r|^2), values {label: value}, iterations (Jacobian
evaluations), nfev, simulations, status, message} to OUT.json.
:class:`SingleShooting` (one project's r(y)) is also what
peer_scipy_joint.py stacks for a joint project.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares


# -- models: f(t, x, p, u) for one trajectory -----------------------------------
def consecutive_rhs(t, x, p, u):
    a, b, _ = x
    k1, k2 = p
    return [-k1 * a, k1 * a - k2 * b, k2 * b]


def consecutive_out(t, x, p, u):
    return np.array([x[1], x[2]])


def duffing_rhs(t, x, p, u):
    pos, vel = x
    k, c, a, b = p
    return [vel, b * u[0] - c * vel - k * pos - a * pos ** 3]


def duffing_out(t, x, p, u):
    return np.array([x[0]])


def twomass_rhs(t, x, p, u):
    x1, v1, x2, v2 = x
    k1, k2, c, b, F, vs = p
    coupling = k2 * (x2 - x1) + c * (v2 - v1)
    return [v1, b * u[0] - k1 * x1 + coupling, v2, -coupling - F * np.tanh(v2 / vs)]


def twomass_out(t, x, p, u):
    return np.array([x[0], x[3], p[1] * (x[2] - x[0])])


SMOOTH = {"consecutive": (consecutive_rhs, consecutive_out),
          "duffing": (duffing_rhs, duffing_out),
          "twomass": (twomass_rhs, twomass_out)}


class Controls:
    def __init__(self, spec):
        self.grids, self.values = [], []
        for c in spec["controls"]:
            v = np.loadtxt(c["file"], ndmin=1)
            self.grids.append(np.arange(v.size) * c["sample_time"])
            self.values.append(v)

    def scalar(self, t):
        return [np.interp(t, g, v) for g, v in zip(self.grids, self.values)]

    def vector(self, t):
        return np.array([np.interp(t, g, v) for g, v in zip(self.grids, self.values)])


class SmoothSimulator:
    def __init__(self, spec, controls):
        self.rhs, self.out = SMOOTH[spec["model"]]
        self.controls = controls
        self.T = spec["nodes"][-1]
        self.rtol = self.atol = spec["tol"]

    def outputs(self, x0, p, t):
        """Model outputs (n_out, len(t)) at model times t; None on failure."""
        rhs, u = self.rhs, self.controls.scalar
        sol = solve_ivp(lambda tt, x: rhs(tt, x, p, u(tt)), (0.0, self.T), x0, method="RK45",
                        rtol=self.rtol, atol=self.atol, dense_output=True)
        if not sol.success:
            return None
        x = sol.sol(t)
        return self.out(t, x, p, self.controls.vector(t) if self.controls.grids else None)


class SwitchedSimulator:
    """Event-restarted solve_ivp over a qfit switched model (batch of one)."""

    def __init__(self, spec, controls):
        from qfit.models.powertrain import SmallPowertrain

        self.model = SmallPowertrain()
        self.controls = controls
        self.T = spec["nodes"][-1]
        self.rtol = self.atol = spec["tol"]
        self.switches = 0

    def outputs(self, x0, p, t):
        m, ctl = self.model, self.controls
        P = np.asarray(p, float)[:, None]
        one = np.zeros(1)

        def u(tt):
            return ctl.vector(np.atleast_1d(tt))

        sign = np.where(m.eval_switch(one, np.asarray(x0)[:, None], P, u(0.0)) >= 0, 1.0, -1.0)

        def make_event(i):
            def ev(tt, x):
                return m.eval_switch(np.array([tt]), x[:, None], P, u(tt))[i, 0]
            ev.terminal = True
            return ev

        events = [make_event(i) for i in range(m.n_switches)]
        segments = []
        t0, x = 0.0, np.asarray(x0, float)
        while t0 < self.T:
            for i, ev in enumerate(events):
                # in mode +1 (sigma >= 0) watch sigma falling through 0, and v.v.
                ev.direction = -sign[i, 0]
            s = sign.copy()
            sol = solve_ivp(lambda tt, xx: m.eval_rhs(np.array([tt]), xx[:, None], P, u(tt), s)[:, 0],
                            (t0, self.T), x, method="RK45", rtol=self.rtol, atol=self.atol,
                            dense_output=True, events=events)
            if sol.status == -1:
                return None
            segments.append((t0, sol.t[-1], sol.sol, s))
            if sol.status == 1:
                fired = [i for i, te in enumerate(sol.t_events) if len(te)]
                i = fired[0]
                sign[i, 0] = -sign[i, 0]
                self.switches += 1
                t0, x = float(sol.t_events[i][0]), sol.y_events[i][0]
                if len(segments) > 200_000:
                    return None
            else:
                break
        out = np.empty((m.n_outputs, len(t)))
        starts = np.array([seg[0] for seg in segments])
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1)
        for j in np.unique(which):
            sel = which == j
            _, _, dense, s = segments[j]
            tt = t[sel]
            xx = dense(tt)
            out[:, sel] = m.eval_output(tt, xx, np.repeat(P, tt.size, axis=1), u(tt),
                                        np.repeat(s, tt.size, axis=1))
        return out


class SingleShooting:
    """One project's residual r(y) by single shooting (module doc), y its
    unknowns in qfit's order (free x0, free params, free delays, free
    offsets) with their start ``y0``, bounds ``lower``/``upper`` and
    ``scale``; ``entries[j]`` = (kind, index, row) says what y[j] is."""

    def __init__(self, spec):
        self.sim = (SwitchedSimulator if spec["model"] == "powertrain"
                    else SmoothSimulator)(spec, Controls(spec))
        states, params, outputs = spec["states"], spec["params"], spec["outputs"]
        self.outputs = outputs
        self.T = spec["nodes"][-1]
        self.observed = [np.loadtxt(o["file"], ndmin=1)[np.asarray(o["index"])] for o in outputs]
        self.taus = [np.asarray(o["index"]) * o["sample_time"] for o in outputs]
        self.factors = [np.asarray(o["factor"]) for o in outputs]
        self.entries = ([("state", i, s) for i, s in enumerate(states) if s["free"]]
                        + [("param", i, p) for i, p in enumerate(params) if p["free"]]
                        + [("delay", i, o["delay"]) for i, o in enumerate(outputs)
                           if o["delay"]["free"]]
                        + [("offset", i, o["offset"]) for i, o in enumerate(outputs)
                           if o["offset"]["free"]])
        column = lambda key: np.array([e[2][key] for e in self.entries])
        self.y0, self.lower, self.upper, self.scale = (column(k) for k in
                                                       ("init", "lower", "upper", "scale"))
        self.x0_base = np.array([s["init"] for s in states])
        self.p_base = np.array([p["init"] for p in params])
        self.n_res = sum(len(tau) for tau in self.taus)
        self.simulations = 0

    def unpack(self, y):
        x0, p = self.x0_base.copy(), self.p_base.copy()
        d = [o["delay"]["init"] for o in self.outputs]
        off = [o["offset"]["init"] for o in self.outputs]
        for (kind, i, _), v in zip(self.entries, y):
            if kind == "state":
                x0[i] = v
            elif kind == "param":
                p[i] = v
            elif kind == "delay":
                d[i] = v
            else:
                off[i] = v
        return x0, p, d, off

    def residual(self, y):
        x0, p, d, off = self.unpack(y)
        times = [np.clip(tau + d[i], 0.0, self.T) for i, tau in enumerate(self.taus)]
        t_all = np.concatenate(times)
        self.simulations += 1
        z = self.sim.outputs(x0, p, t_all)
        if z is None or not np.all(np.isfinite(z)):
            return np.full(self.n_res, 1e10)
        parts, start = [], 0
        for i, o in enumerate(self.outputs):
            n = len(times[i])
            zi = z[o["model_output"], start:start + n]
            parts.append(self.factors[i] * (zi - self.observed[i] - off[i]))
            start += n
        return np.concatenate(parts)


def fit(residual, y0, lower, upper, scale):
    """least_squares as every scipy peer calls it (module doc)."""
    return least_squares(residual, y0, bounds=(lower, upper), x_scale=scale, method="trf",
                         jac="2-point", diff_step=1e-3)


def result_record(res, r, labels, simulations) -> dict:
    """What a scipy peer writes to OUT.json, r the residual at res.x."""
    return dict(tool="scipy", objective=0.5 * float(r @ r),
                values=dict(zip(labels, res.x.tolist())), iterations=int(res.njev),
                nfev=int(res.nfev), simulations=simulations, status=int(res.status),
                success=bool(res.success), message=res.message)


def main(spec_path, out_path):
    spec = json.loads(open(spec_path).read())
    shooting = SingleShooting(spec)
    res = fit(shooting.residual, shooting.y0, shooting.lower, shooting.upper, shooting.scale)
    r = shooting.residual(res.x)
    result = result_record(res, r, spec["unknowns"], shooting.simulations)
    if isinstance(shooting.sim, SwitchedSimulator):
        result["switches"] = shooting.sim.switches
    open(out_path, "w").write(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
