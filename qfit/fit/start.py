"""Where a fit starts: the shooting nodes and the global unknowns q.

* From the project's initial guesses (:func:`initial_nodes`): the nodes are
  read off one forward simulation over the whole horizon
  (:func:`qfit.fit.simulation.simulate_horizon`) with relative tolerance
  :data:`INITIAL_TOL` (or the fit's, if looser) and the fit's absolute
  tolerance.  If that simulation fails, the nodes come interval by
  interval, and an interval that cannot be integrated restarts the next
  node from the previous one.
* From a previous solution (:func:`restart_point`): the nodes and q of the
  restart file, checked against the project's layout of unknowns and its
  shooting grid.
"""

from __future__ import annotations

import numpy as np

from qfit.errors import IntegrationError, QfitError
from qfit.fit.problem import Problem
from qfit.fit.simulation import simulate_horizon

#: relative tolerance of the start simulation: the nodes are a guess, which the
#: first iteration's integration at the fit's tolerance replaces
INITIAL_TOL = 1e-6


def initial_nodes(problem: Problem, q, rtol: float, atol: float) -> np.ndarray:
    """Nodes (m+1, nx) from a forward simulation with the initial guesses."""
    from qfit.integrate import integrate

    nodes = problem.nodes
    m = len(nodes) - 1
    p = problem.params(q)
    # only the relative tolerance is loosened: the absolute one keeps small states accurate
    rtol = max(rtol, INITIAL_TOL)
    s = np.empty((len(nodes), problem.model.n_states))
    s[0] = problem.s0_init
    try:
        sol = simulate_horizon(problem, s[0], p, rtol=rtol, atol=atol, max_steps=100_000 * m)
        s[1:-1] = sol.states(nodes[1:-1], np.zeros(len(nodes) - 2, dtype=np.int64)).T
        s[-1] = sol.x_end[:, 0]
        if np.isfinite(s).all():
            return s
    except IntegrationError:
        pass
    sign = None
    for k in range(m):
        try:
            sol = integrate(problem.model, nodes[k:k + 1], nodes[k + 1:k + 2], s[k][:, None],
                            p[:, None], control=problem.control, sign0=sign, rtol=rtol,
                            atol=atol, dense=False)
            s[k + 1] = sol.x_end[:, 0]
            sign = sol.sign_end if problem.model.n_switches else None
        except IntegrationError:
            s[k + 1] = s[k]
            sign = None
    return s


def restart_point(problem: Problem, restart: dict):
    """(nodes, q) of a restart file that belongs to this project's layout.

    Fixed initial states come from the project, not the file: a changed fixed
    value must take effect on a warm start."""
    where = restart.get("path", "the restart file")
    once = restart.get("advice") or "run without -c/-w once"
    anew = restart.get("advice") or "run without -c/-w"
    project = problem.project
    for key, expected in (("project", project.path.name), ("model", project.model)):
        if key in restart and restart[key] != expected:
            raise QfitError(f"{where} belongs to {key} {restart[key]!r}, not {expected!r}; "
                            f"{once}")
    try:
        nodes = np.asarray(restart.get("nodes"), dtype=float)
        q = np.asarray(restart.get("q"), dtype=float)
    except (TypeError, ValueError):
        raise QfitError(f"{where} is damaged (nodes or unknowns are not numbers); "
                        f"{anew}") from None
    labels = problem.labels
    expected_shape = (len(problem.nodes), problem.model.n_states)
    if (list(restart.get("unknowns", [])) != labels or nodes.shape != expected_shape
            or q.shape != (problem.nq,)
            or list(restart.get("node_times", [])) != [float(x) for x in problem.nodes]):
        raise QfitError(f"the restart file {where} does not match this "
                        f"project's unknowns or shooting grid; {once}")
    if not (np.all(np.isfinite(nodes)) and np.all(np.isfinite(q))):
        raise QfitError(f"{where} is damaged (values that are not finite); {anew}")
    nodes = nodes.copy()
    fixed = ~problem.s0_free
    nodes[0, fixed] = problem.s0_init[fixed]
    return nodes, q
