"""The integrators compared in benchmarks/bench_stiff.py, one driver each.

Every driver solves one problem (:mod:`problems`) at (rtol, atol) and
returns a :class:`Run`: the states at the problem's output times, the rhs
columns evaluated per trajectory (the model counts them, Jacobian columns
included) and the wall time per trajectory.

* ``qfit-<method>``: :func:`qfit.integrate.integrate` on a batch of N
  trajectories in one call, states read from its dense output; the wall time
  is the call's divided by N.
* ``scipy-Radau``, ``scipy-BDF``, ``scipy-LSODA``: ``solve_ivp`` on one
  trajectory, output by ``t_eval`` (its dense output), the Jacobian by
  scipy's own differences (``num_jac``).
* ``cvode``: SUNDIALS CVODE, BDF with the dense direct linear solver and
  its difference-quotient Jacobian, through scikit-sundae
  (``sksundae.cvode.CVODE``; the forward solver of CVODES without the
  sensitivity module), output at ``tspan``.
* ``qfit-rodas-dae``: qfit's linearly implicit method on the mass-matrix
  form of a problem's model with algebraic states (index 1).
* ``ida``: SUNDIALS IDA on the DAE form (residual F(t, y, y') = 0) of a
  problem with a ``constraint``; consistent y'(0) from the ODE form.

Wall times are per solve on one trajectory for the peers; scipy's and
SUNDIALS' drivers call the same Python rhs (one column per call), so the
times compare integrators with the same per-call Python overhead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from qfit.integrate import integrate


@dataclass
class Run:
    tool: str
    rtol: float
    states: np.ndarray        # (nx, n_out) at the problem's output times
    columns: float            # rhs columns per trajectory
    seconds: float            # wall time per trajectory
    steps: dict | None = None  # qfit: steps_by_method summed over the batch
    n_traj: int = 1


def _single(model, p):
    """f(t, y) of one trajectory through the model's batched rhs."""
    pc = np.asarray(p, float)[:, None]
    u = np.zeros((model.n_controls, 1))
    tt = np.zeros(1)

    def f(t, y):
        tt[0] = t
        return model.eval_rhs(tt, np.asarray(y, float)[:, None], pc, u)[:, 0]
    return f


def run_qfit(problem, rtol, method="rkf45", n=1, seed=0, dae=False):
    """qfit on n trajectories at once (the first is the nominal one); with
    ``dae`` the problem's model with algebraic states."""
    model = problem.dae_model if dae else problem.model
    x0, p = problem.batch(n, seed)
    t0, t1 = np.zeros(n), np.full(n, problem.t1)
    model.reset()
    start = time.perf_counter()
    sol = integrate(model, t0, t1, x0, p, rtol=rtol, atol=rtol * problem.atol_factor,
                    method=method)
    seconds = time.perf_counter() - start
    columns = model.columns / n
    t_out = problem.t_out
    states = sol.states(t_out, np.zeros(t_out.size, int))
    steps = getattr(sol, "steps_by_method", {"rkf45": sol.n_steps})
    tool = f"qfit-{method}" + ("-dae" if dae else "")
    return Run(tool, rtol, states, columns, seconds / n, steps, n)


def run_scipy(problem, rtol, method):
    from scipy.integrate import solve_ivp

    model = problem.model
    f = _single(model, problem.p)
    model.reset()
    start = time.perf_counter()
    res = solve_ivp(f, (0.0, problem.t1), problem.x0, method=method, rtol=rtol,
                    atol=rtol * problem.atol_factor, t_eval=problem.t_out)
    seconds = time.perf_counter() - start
    if not res.success:
        raise RuntimeError(f"scipy {method} on {problem.name} at rtol {rtol:g}: {res.message}")
    return Run(f"scipy-{method}", rtol, res.y, model.columns, seconds)


def run_cvode(problem, rtol):
    import sksundae

    model = problem.model
    f = _single(model, problem.p)

    def rhsfn(t, y, yp):
        yp[:] = f(t, y)

    model.reset()
    start = time.perf_counter()
    solver = sksundae.cvode.CVODE(rhsfn, method="BDF", rtol=rtol,
                                  atol=rtol * problem.atol_factor, max_num_steps=1_000_000)
    res = solver.solve(np.concatenate([[0.0], problem.t_out]), problem.x0)
    seconds = time.perf_counter() - start
    if not res.success:
        raise RuntimeError(f"CVODE on {problem.name} at rtol {rtol:g}: {res.message}")
    return Run("cvode", rtol, np.asarray(res.y)[1:].T, model.columns, seconds)


def run_ida(problem, rtol):
    """IDA on y = (x, lam) with F = (x' - f_x(x, lam), g(x, lam)).

    The differential part of the residual is the model's rhs with the
    multiplier given, so the model's own count holds: one rhs column per
    residual evaluation."""
    import sksundae

    model = problem.model
    p = problem.p
    nx = model.n_states
    pc, tt, u = p[:, None], np.zeros(1), np.zeros((0, 1))

    def resfn(t, y, yp, res):
        tt[0] = t
        x, z = np.asarray(y[:nx])[:, None], np.asarray(y[nx:])[:, None]
        res[:nx] = yp[:nx] - model.rhs_with_multiplier(x, z, p)[:, 0]
        model.columns += 1
        res[nx:] = np.asarray(model.constraint(tt, x, z, pc, u), float)[:, 0]

    x0 = problem.x0
    # consistent start: lam from g = 0, x' = f(x, lam); lam' is not needed
    lam0 = model.multiplier(*x0, p[1])
    y0 = np.concatenate([x0, [lam0]])
    yp0 = np.concatenate([_single(model, p)(0.0, x0), [0.0]])
    model.reset()
    start = time.perf_counter()
    solver = sksundae.ida.IDA(resfn, algebraic_idx=[nx], rtol=rtol,
                              atol=rtol * problem.atol_factor, max_num_steps=1_000_000)
    res = solver.solve(np.concatenate([[0.0], problem.t_out]), y0, yp0)
    seconds = time.perf_counter() - start
    if not res.success:
        raise RuntimeError(f"IDA on {problem.name} at rtol {rtol:g}: {res.message}")
    return Run("ida", rtol, np.asarray(res.y)[1:, :nx].T, model.columns, seconds)


def reference(problem, rtol=1e-13):
    """The problem's states at its output times from scipy Radau at a tight
    tolerance (checked against DOP853 at the same tolerance in the bench)."""
    from scipy.integrate import solve_ivp

    f = _single(problem.model, problem.p)
    res = solve_ivp(f, (0.0, problem.t1), problem.x0, method="Radau", rtol=rtol,
                    atol=rtol * problem.atol_factor, t_eval=problem.t_out)
    if not res.success:
        raise RuntimeError(f"reference of {problem.name}: {res.message}")
    return res.y


def error(states, ref):
    """Largest error over the output times and components, each component
    relative to its own largest magnitude over the output times."""
    scale = np.max(np.abs(ref), axis=1, keepdims=True)
    return float(np.max(np.abs(states - ref) / scale))


PEERS = {
    "scipy-Radau": lambda pr, tol: run_scipy(pr, tol, "Radau"),
    "scipy-BDF": lambda pr, tol: run_scipy(pr, tol, "BDF"),
    "scipy-LSODA": lambda pr, tol: run_scipy(pr, tol, "LSODA"),
    "cvode": run_cvode,
}
