"""Benchmark: batched qfit.integrate against scipy's solve_ivp per trajectory.

1,000 trajectories of the 6-state switched chain (qfit.models.examples.
SwitchedChain, a dead-zone coupling spring: implicit switches) over 1 s at
rtol = atol = 1e-8, with and without sensitivities (6 + 4 directions), in one
call; then scipy.integrate.solve_ivp(method="RK45", same tolerances) on
single trajectories, restarting at every switch found by its event location
(so it solves the same switched problem).  Prints the cost per trajectory,
the ratio, and the largest end-state difference between the two.

Run: python benchmarks/bench_integrate.py [n_trajectories] [n_scipy]
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from qfit.integrate import integrate
from qfit.models.examples import SwitchedChain

TOL = 1e-8


def scipy_switched(model, x0, p, t1=1.0):
    """One trajectory with solve_ivp, stopping at each switch, flipping the
    mode and restarting (the classic event loop)."""
    pc = p[:, None]
    sigma0 = model.eval_switch(np.zeros(1), x0[:, None], pc, np.zeros((0, 1)))[:, 0]
    sign = np.where(sigma0 >= 0, 1.0, -1.0)
    t, x = 0.0, x0.copy()
    n_events = 0
    while t < t1:
        def f(tt, y, s=sign.copy()):
            return model.eval_rhs(np.array([tt]), y[:, None], pc, np.zeros((0, 1)), s[:, None])[:, 0]
        events = []
        for j in range(model.n_switches):
            def ev(tt, y, j=j):
                return model.eval_switch(np.array([tt]), y[:, None], pc, np.zeros((0, 1)))[j, 0]
            ev.terminal = True
            ev.direction = -sign[j]
            events.append(ev)
        res = solve_ivp(f, (t, t1), x, method="RK45", rtol=TOL, atol=TOL, events=events)
        t, x = res.t[-1], res.y[:, -1]
        if res.status == 1:
            for j, te in enumerate(res.t_events):
                if te.size:
                    sign[j] = -sign[j]
                    n_events += 1
        elif res.status != 0:
            raise RuntimeError(res.message)
    return x, n_events


def main(n=1000, n_scipy=20):
    model = SwitchedChain()
    rng = np.random.default_rng(0)
    x0 = rng.normal(scale=0.5, size=(6, n))
    p = np.tile(np.array([[100.0], [200.0], [0.5], [0.1]]), (1, n))
    t0, t1 = np.zeros(n), np.ones(n)

    integrate(model, t0[:10], t1[:10], x0[:, :10], p[:, :10])  # warm-up
    start = time.perf_counter()
    sol = integrate(model, t0, t1, x0, p, rtol=TOL, atol=TOL)
    t_plain = time.perf_counter() - start
    start = time.perf_counter()
    sol_s = integrate(model, t0, t1, x0, p, rtol=TOL, atol=TOL, sensitivities=True)
    t_sens = time.perf_counter() - start

    start = time.perf_counter()
    diffs = []
    for i in range(n_scipy):
        x_ref, _ = scipy_switched(model, x0[:, i], p[:, i])
        diffs.append(np.max(np.abs(x_ref - sol.x_end[:, i])))
    t_scipy = (time.perf_counter() - start) / n_scipy

    per_plain = t_plain / n
    per_sens = t_sens / n
    print(f"trajectories: {n}, steps per trajectory: {sol.n_steps / n:.0f}, "
          f"switches per trajectory: {len(sol.events) / n:.1f}")
    print(f"qfit batched, states only      : {t_plain:8.3f} s total, {per_plain * 1e3:8.3f} ms per trajectory")
    print(f"qfit batched, + 10 sensitivity : {t_sens:8.3f} s total, {per_sens * 1e3:8.3f} ms per trajectory "
          f"({per_sens / per_plain:.1f}x states only)")
    print(f"scipy solve_ivp RK45 + events  : {t_scipy * 1e3:8.3f} ms per trajectory (mean of {n_scipy})")
    print(f"ratio scipy / qfit (states)    : {t_scipy / per_plain:8.1f}x")
    print(f"max |x_end qfit - scipy|       : {max(diffs):.2e} (tolerance {TOL:g})")
    assert np.allclose(sol_s.x_end, sol.x_end, rtol=0, atol=0)


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:]]
    main(*args)
