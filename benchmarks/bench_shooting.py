"""Benchmark: the integrator's hot path inside a Gauss-Newton fit.

The fitting code (qfit.fit.shooting) calls, once per iteration,

    sol = integrate(model, t0 (m,), t1 (m,), s (nx, m), p (np, m),
                    control=SampledControl, rtol, atol,
                    sensitivities=True, sens_params=free)
    sol.outputs(t, traj, sensitivities=True, time_derivative=True)

with m ~ 45 shooting intervals, 20-27 directions and ~10^5 residual times.
This script times exactly that pattern for two models:

* SmallPowertrain (6 states, 20 parameters -> 26 directions, 8 switches),
  driven by a SampledControl engine torque sampled at 100 Hz (the integrator
  ends steps at every sample), 45 intervals of 0.1 s;
* SwitchedChain (6 states, 4 parameters -> 10 directions, dead zone), no
  control, 45 intervals of 0.1 s.

Node values come from one forward simulation (as qfit.fit.start.initial_nodes).
Each case prints the time of integrate (states only, as ``evaluate``), of
integrate with sensitivities, of outputs at the residual times, and the sum
(one ``linearize``), best of ``repeats``.

Run: python benchmarks/bench_shooting.py [repeats]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from qfit.integrate import SampledControl, integrate
from qfit.models.examples import SwitchedChain
from qfit.models.powertrain import SmallPowertrain

TOL = 1e-8
M_INTERVALS = 45
N_POINTS = 100_000


def nodes_by_simulation(model, nodes, x0, p, control):
    """Node states s (nx, m+1) and entry modes from one long simulation."""
    sol = integrate(model, nodes[:1], nodes[-1:], x0[:, None], p[:, None], control=control,
                    rtol=TOL, atol=TOL)
    s = sol.states(nodes, np.zeros(nodes.size, dtype=np.int64))
    return s


def best_of(repeats, fn):
    best, out = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def run_case(name, model, x0, p, control, free, repeats):
    m = M_INTERVALS
    nodes = np.linspace(0.0, 0.1 * m, m + 1)
    s = nodes_by_simulation(model, nodes, x0, p, control)
    t0, t1 = nodes[:-1], nodes[1:]
    P = np.repeat(p[:, None], m, axis=1)
    xs = np.ascontiguousarray(s[:, :-1])
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(nodes[0], nodes[-1], N_POINTS))
    traj = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, m - 1)

    def plain():
        return integrate(model, t0, t1, xs, P, control=control, rtol=TOL, atol=TOL)

    def sens():
        return integrate(model, t0, t1, xs, P, control=control, rtol=TOL, atol=TOL,
                         sensitivities=True, sens_params=free)

    plain()  # warm-up
    t_plain, sol = best_of(repeats, plain)
    t_sens, sol_s = best_of(repeats, sens)
    t_out, res = best_of(repeats, lambda: sol_s.outputs(t, traj, sensitivities=True,
                                                        time_derivative=True))
    nd = model.n_states + len(free)
    print(f"{name}: {m} intervals, {nd} directions, {sol.n_steps} steps, "
          f"{len(sol.events)} switches, {N_POINTS} output points")
    print(f"  integrate, states only       : {t_plain * 1e3:9.1f} ms")
    print(f"  integrate, sensitivities     : {t_sens * 1e3:9.1f} ms")
    print(f"  outputs(sens, time_deriv)    : {t_out * 1e3:9.1f} ms")
    print(f"  linearize total (sens + out) : {(t_sens + t_out) * 1e3:9.1f} ms")
    # a checksum to compare runs before/after a change
    y, hx, hp, dydt = res
    print(f"  checksum x_end {np.sum(np.abs(sol_s.x_end)):.12e}  Gp {np.sum(np.abs(sol_s.Gp_end)):.12e}"
          f"  y {np.sum(np.abs(y)):.12e}  Hp {np.sum(np.abs(hp)):.12e}")
    return t_plain, t_sens, t_out


def main(repeats=3):
    model = SmallPowertrain()
    p = model.param_vector()
    x0 = model.state_vector()
    # engine torque at 100 Hz: tip-in / tip-out steps with ripple, so the
    # plays and the coast/drive switches of the driveline are crossed
    ts = 0.01
    tk = np.arange(0.0, 0.1 * M_INTERVALS + ts, ts)
    torque = (60.0 + 80.0 * np.sign(np.sin(2 * np.pi * 0.4 * tk))
              + 15.0 * np.sin(2 * np.pi * 7.0 * tk))
    control = SampledControl([(torque, ts)])
    run_case("SmallPowertrain + SampledControl", model, x0, p, control,
             np.arange(model.n_params), repeats)

    chain = SwitchedChain()
    x0c = np.array([0.3, 0.0, -0.2, 0.5, 0.1, -0.4])
    pc = np.array([100.0, 200.0, 0.5, 0.1])
    run_case("SwitchedChain", chain, x0c, pc, None, np.arange(chain.n_params), repeats)


if __name__ == "__main__":
    main(*[int(a) for a in sys.argv[1:]])
