"""The two ways a problem's model is integrated over its horizon.

* :func:`simulate_horizon`: one trajectory from the initial state s_0 over
  the whole horizon [t_0, t_m] (single shooting, switches included).  The
  forward simulation (``qfit simulate``), the eigenvalue analysis along the
  simulated trajectory and the start nodes of a fit all use it.
* :func:`integrate_intervals`: trajectory k from node s_k over the shooting
  interval [t_k, t_{k+1}], all m intervals in one batched call (multiple
  shooting, seed 6.2); optionally with the sensitivities G_k = dx/ds_k and
  P_k = dx/dp of the free parameters.

:func:`interval_of` maps model times to the shooting interval whose dense
output covers them (the last interval includes its end).
"""

from __future__ import annotations

import numpy as np


def simulate_horizon(problem, s0, p, *, rtol: float, atol: float, **options):
    """One trajectory from ``s0`` (nx,) with parameters ``p`` (np,) over the
    horizon, at most m times the step limit of one interval (m intervals;
    :func:`qfit.integrate.control.step_limit`) unless ``max_steps`` is given.
    Raises TrajectoryError naming the simulation."""
    from qfit.integrate import integrate
    from qfit.integrate.control import step_limit
    from qfit.integrate.status import TrajectoryError

    nodes = problem.nodes
    options.setdefault("max_steps", step_limit(rtol, atol, intervals=len(nodes) - 1))
    try:
        return integrate(problem.model, nodes[:1], nodes[-1:],
                         np.asarray(s0, dtype=float)[:, None], np.asarray(p, dtype=float)[:, None],
                         control=problem.control, rtol=rtol, atol=atol,
                         method=problem.integrator, **options)
    except TrajectoryError as exc:
        raise exc.named(f"the simulation over the horizon (t = {nodes[0]:g} .. "
                        f"{nodes[-1]:g})") from None


def integrate_intervals(problem, s, p, *, rtol: float, atol: float, sensitivities: bool = False,
                        max_steps: int | None = None):
    """All shooting intervals from the nodes ``s`` (m+1, nx) with parameters ``p``
    (np,), at most ``max_steps`` steps per interval (None: the integrator's
    limit).  Raises TrajectoryError naming the shooting interval."""
    from qfit.integrate import integrate
    from qfit.integrate.status import TrajectoryError

    nodes = problem.nodes
    m = len(nodes) - 1
    try:
        return integrate(problem.model, nodes[:-1], nodes[1:], np.ascontiguousarray(s[:-1].T),
                         np.repeat(p[:, None], m, axis=1), control=problem.control,
                         rtol=rtol, atol=atol, sensitivities=sensitivities,
                         sens_params=problem.free_params if sensitivities else None,
                         max_steps=max_steps, method=problem.integrator)
    except TrajectoryError as exc:
        raise exc.named(interval_name(nodes, exc.trajectory)) from None


def interval_name(nodes, k: int) -> str:
    """How messages name shooting interval ``k`` (0-based) of the grid ``nodes``."""
    return f"shooting interval {k + 1} of {len(nodes) - 1} (t = {nodes[k]:g} .. {nodes[k + 1]:g})"


def try_model(problem) -> None:
    """Evaluate the model's rhs() and output() once, at the start of the
    horizon with the initial values, so that a model of the wrong shape or
    one that is not finite there fails before any work.  Raises ModelError;
    an exception from the model's own code propagates."""
    from qfit.errors import ModelError

    model = problem.model
    t = problem.nodes[:1]
    x = np.asarray(problem.s0_init, dtype=float)[:, None]
    p = problem.params(problem.q_init)[:, None]
    u = problem.control(t) if problem.control is not None else np.zeros((0, 1))
    sign = None
    if model.n_switches:   # the modes the integrator starts in
        sign = np.where(model.eval_switch(t, x, p, u) < 0.0, -1.0, 1.0)
    if getattr(model, "n_algebraic", 0):
        from qfit.integrate.dae import check_start

        check_start(model, t, x, p, u)
    with np.errstate(all="ignore"):   # what is not finite is reported below, by name
        values = (("rhs", model.states, model.eval_rhs(t, x, p, u, sign)),
                  ("output", model.outputs, model.eval_output(t, x, p, u, sign)))
    for what, names, value in values:
        bad = [name for name, v in zip(names, value[:, 0]) if not np.isfinite(v)]
        if bad:
            raise ModelError(f"model {model.name}: {what}() is not finite at the start "
                             f"(t = {t[0]:g}, the initial values) in {', '.join(bad)}")


def interval_of(nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The shooting interval k with t_k <= t < t_{k+1} of each time (clipped)."""
    return np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, len(nodes) - 2)
