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
    """One trajectory from ``s0`` (nx,) with parameters ``p`` (np,) over the horizon."""
    from qfit.integrate import integrate

    nodes = problem.nodes
    return integrate(problem.model, nodes[:1], nodes[-1:], np.asarray(s0, dtype=float)[:, None],
                     np.asarray(p, dtype=float)[:, None], control=problem.control, rtol=rtol,
                     atol=atol, **options)


def integrate_intervals(problem, s, p, *, rtol: float, atol: float, sensitivities: bool = False,
                        max_steps: int = 100_000):
    """All shooting intervals from the nodes ``s`` (m+1, nx) with parameters ``p``
    (np,), at most ``max_steps`` steps per interval."""
    from qfit.integrate import integrate

    nodes = problem.nodes
    m = len(nodes) - 1
    return integrate(problem.model, nodes[:-1], nodes[1:], np.ascontiguousarray(s[:-1].T),
                     np.repeat(p[:, None], m, axis=1), control=problem.control,
                     rtol=rtol, atol=atol, sensitivities=sensitivities,
                     sens_params=problem.free_params if sensitivities else None,
                     max_steps=max_steps)


def interval_of(nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The shooting interval k with t_k <= t < t_{k+1} of each time (clipped)."""
    return np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, len(nodes) - 2)
