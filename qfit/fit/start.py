r"""Where a fit starts: the shooting nodes and the global unknowns q.

A fit from the project's initial guesses starts at q = q_init and at nodes
chosen by ``FitOptions.start`` (:func:`start_nodes`); a warm start takes both
from the restart file (:func:`restart_point`).

Start ``simulation`` (:func:`initial_nodes`)
--------------------------------------------
The nodes are read off one forward simulation over the whole horizon
(:func:`qfit.fit.simulation.simulate_horizon`) with relative tolerance
:data:`INITIAL_TOL` (or the fit's, if looser) and the fit's absolute
tolerance.  If that simulation fails, the nodes come interval by interval,
and an interval that cannot be integrated restarts the next node from the
previous one (its start node).  Each failure is logged with its reason
(``qfit: ...`` lines on the command line); if the fit cannot be started
from such nodes either, its error names the shooting interval.

Start ``data`` (:func:`data_nodes`)
-----------------------------------
Multiple shooting may start every node anywhere (seed 6.2.3); where the data
say where the state is, the nodes start there, which keeps a poor parameter
guess from dragging the start trajectory away from the measurements.

*Observed states.*  Output :math:`z_j` observes state :math:`x_i` when, at
fixed t, u and p,

.. math::  z_j(t, x, p, u) = a(t, u, p)\, x_i + b(t, u, p), \qquad a \ne 0 .

A model may declare it (``Model.observes``, output -> state); the other
outputs are tested (:func:`affine_outputs`): in groups at
:data:`DETECTION_TIMES` node times spread over the horizon, each with the
start p and with p perturbed by factors :math:`e^{0.1 N(0,1)}`, the output
function is evaluated at :data:`DETECTION_POINTS` states
:math:`x_\text{ref} + 0.1\,(|x_\text{ref}| + \text{sca})\,N(0,1)` around the
start simulation (switched models: modes at random).  :math:`z_j` observes
:math:`x_i` if for exactly one i, in every group, the straight-line fit of
:math:`z_j` against :math:`x_i` leaves residuals below :data:`AFFINE_RTOL`
:math:`\max|z_j|` and the fitted line changes by more than :data:`GAIN_RTOL`
:math:`\max|z_j|` over the points.
All states vary at once, so an output that also depends on another state, or
on x_i nonlinearly, or on the mode, fails the line fit.  Declared entries win
over detection.

*Inverting the residual.*  The residual of sample :math:`\tau` compares
:math:`z(\tau + d)` with :math:`\xi(\tau) + o` (:class:`qfit.fit.shooting.
ResidualRows`).  With the start values of d and o the sample therefore
measures the state at model time :math:`t = \tau + d` (clipped to the horizon
as the residuals are):

.. math::

    v = x_{\text{ref},i}(t) + \frac{\xi(\tau) + o - z(t, x_\text{ref}(t))}{a(t)},
    \qquad a(t) = \frac{z(t, x_\text{ref} + \delta e_i) - z(t, x_\text{ref})}{\delta}

at u(t) and the start p, with :math:`x_\text{ref}` the start simulation's
nodes interpolated linearly and :math:`\delta = 0.01\,(|x_{\text{ref},i}| +
\text{sca}_i)`.  For an affine output this is :math:`(\xi + o - b)/a` exactly
(:math:`x_\text{ref}` drops out); for a declared output that is not affine it
is one Newton step from the simulation.  The samples are those that carry
residuals (missing ones, those outside the horizon and those the nstop rule
leaves out are skipped), and samples of weight 0 (sigma = inf) are skipped.
Outputs with ``use = n`` start a state only if no fitted output observes it:
the user left them out of the objective, so they are trusted less, but they
beat a simulation.

*Smoothing.*  At node :math:`t_k` each observing output gives a weighted
local polynomial least-squares fit of its v over the samples with
:math:`|t - t_k| \le w_k`,

.. math::  w_k = \min(f\, h_k,\ n\, \Delta),

:math:`f` = :data:`WINDOW_FRACTION`, :math:`n` = :data:`WINDOW_SAMPLES`,
:math:`h_k` the shorter interval next to the node and :math:`\Delta` the
median spacing of the output's samples.  A window with fewer than
:data:`MIN_SAMPLES` samples grows to the :data:`MIN_SAMPLES` nearest ones, but
never beyond :math:`h_k` (the neighbouring nodes).  The polynomial is
quadratic with at least :data:`MIN_SAMPLES` samples, linear with two sample
times or more, constant with one; the node value is the fit at :math:`t_k`,
so noiseless data of such a polynomial give its exact value.  Where the node
lies beyond the chosen samples by more than their span (data that begin
after :math:`t_0`, as when a free delay's range excludes the first samples),
every sample within :math:`h_k` is used, with a line if their span is at
least that distance, else a constant: a polynomial of a short window
extrapolated far multiplies the noise.  The weights are
:math:`(a/\sigma)^2`, the inverse variance of v, so the fit's variance at
:math:`t_k` is :math:`[(X^T W X)^{-1}]_{00}`.  Why these: a quadratic over at
most half an interval follows a state that changes a lot per interval, the
cap of :data:`WINDOW_SAMPLES` sample spacings follows dense signals that
oscillate within an interval, and a local polynomial (unlike a kernel mean)
is not biased at the ends of the horizon, where node 0 sits.  Several outputs
of one state are combined by the inverse variances of their fitted values,
i.e. weighted by :math:`1/\sigma^2` and by how many samples they have.  A
node with no sample within :math:`h_k` keeps the simulation's value.

*Node 0 and bounds.*  Fixed initial states keep their project values; free
ones start from the data too, clipped to their [min, max].  Interior nodes
are not clipped: the state block bounds :math:`s_0` only
(:mod:`qfit.fit.problem`), and a state such as a vehicle speed leaves the
range of its initial value during a drive.

*Unobserved states* keep the start simulation's nodes (from the project's
:math:`s_0`: a second simulation from the data's :math:`s_0` would double the
cost of the start, which on a long drive is that of an iteration or more).

Warm start (:func:`restart_point`)
----------------------------------
The nodes and q of the restart file, checked against the project's layout of
unknowns and its shooting grid.
"""

from __future__ import annotations

import logging
import weakref

import numpy as np

from qfit.errors import IntegrationError, QfitError
from qfit.fit.problem import Problem
from qfit.fit.simulation import interval_name, simulate_horizon

log = logging.getLogger("qfit.fit")

#: relative tolerance of the start simulation: the nodes are a guess, which the
#: first iteration's integration at the fit's tolerance replaces
INITIAL_TOL = 1e-6

#: the values of ``FitOptions.start`` (``qfit --start``)
START_CHOICES = ("simulation", "data")

#: the affine test: node times (each with the start p and a perturbed p), states per group
DETECTION_TIMES = 3
DETECTION_POINTS = 6
#: an output is affine in x_i when the line fit leaves less than this times max|z|
AFFINE_RTOL = 1e-9
#: and its gain is real when the line changes z by more than this times max|z|
GAIN_RTOL = 1e-6

#: smoothing window: at most this fraction of the node spacing on each side ...
WINDOW_FRACTION = 0.25
#: ... and at most this many sample spacings, but at least MIN_SAMPLES samples
WINDOW_SAMPLES = 10
MIN_SAMPLES = 7


def start_nodes(problem: Problem, q, rtol: float, atol: float, start: str,
                simulated: np.ndarray | None = None) -> np.ndarray:
    """Nodes (m+1, nx) to start a fit from the initial guesses (module doc);
    ``simulated``: the nodes of :func:`initial_nodes` if the caller has them
    (a joint fit simulates all its experiments in one batch)."""
    if start not in START_CHOICES:
        raise QfitError(f"unknown start {start!r}; choose one of {', '.join(START_CHOICES)}")
    if simulated is None:
        simulated = initial_nodes(problem, q, rtol, atol)
    if start == "simulation":
        return simulated
    return data_nodes(problem, q, rtol, atol, simulated)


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
        sol = simulate_horizon(problem, s[0], p, rtol=rtol, atol=atol)
        s[1:-1] = sol.states(nodes[1:-1], np.zeros(len(nodes) - 2, dtype=np.int64)).T
        s[-1] = sol.x_end[:, 0]
        if np.isfinite(s).all():
            return s
    except IntegrationError:
        pass
    sign = None
    failed = []
    for k in range(m):
        try:
            sol = integrate(problem.model, nodes[k:k + 1], nodes[k + 1:k + 2], s[k][:, None],
                            p[:, None], control=problem.control, sign0=sign, rtol=rtol,
                            atol=atol, dense=False, method=problem.integrator)
            s[k + 1] = sol.x_end[:, 0]
            sign = sol.sign_end if problem.model.n_switches else None
        except IntegrationError as exc:
            failed.append((k, exc))
            s[k + 1] = s[k]
            sign = None
    if failed:
        # once per problem: a fit that falls back from the data start to the
        # simulated one makes this simulation twice
        line = _failed_intervals(nodes, failed)
        reported = _REPORTED.setdefault(problem, set())
        if line not in reported:
            reported.add(line)
            log.info(line)
    return s


#: the start-simulation failures logged, per problem
_REPORTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _failed_intervals(nodes, failed) -> str:
    """The line that reports the intervals the start simulation could not integrate."""
    k, exc = failed[0]
    numbers = ", ".join(str(j + 1) for j, _ in failed[:10]) + (", ..." if len(failed) > 10
                                                                else "")
    reason = str(getattr(exc, "reason", exc)).splitlines()[0]
    reason = reason if len(reason) <= 200 else reason[:197] + "..."
    when = "" if exc.time is None else f", at t = {exc.time:.10g}"
    return (f"the start simulation cannot integrate {len(failed)} of {len(nodes) - 1} shooting "
            f"intervals ({numbers}), whose end nodes start from their start nodes; the first, "
            f"{interval_name(nodes, k)}{when}: {reason}")


# -- start from the data ------------------------------------------------------------
def data_nodes(problem: Problem, q, rtol: float, atol: float,
               simulated: np.ndarray | None = None) -> np.ndarray:
    """Nodes (m+1, nx): observed states from the smoothed measurements, the
    others from the forward simulation (module doc; ``simulated``: its nodes
    if the caller has them)."""
    if simulated is None:
        simulated = initial_nodes(problem, q, rtol, atol)
    estimates = node_estimates(problem, q, simulated, observing_outputs(problem, q, simulated))
    s = simulated.copy()
    for state, values in estimates.items():
        have = np.isfinite(values)
        s[have, state] = values[have]
    s[0] = _first_node(problem, s[0])
    return s


def _first_node(problem: Problem, s0) -> np.ndarray:
    """Node 0: fixed initial states from the project, free ones clipped to their bounds."""
    s0 = np.array(s0, dtype=float)
    fixed = ~problem.s0_free
    s0[fixed] = problem.s0_init[fixed]
    n0 = problem.n_s0_free
    s0[problem.s0_free] = np.clip(s0[problem.s0_free], problem.y_lower[:n0],
                                  problem.y_upper[:n0])
    return s0


def observing_outputs(problem: Problem, q, reference) -> dict[int, int]:
    """Model output index -> index of the state it observes: the model's
    ``observes`` over what :func:`affine_outputs` detects, around the
    reference nodes (m+1, nx)."""
    model = problem.model
    m = len(problem.nodes) - 1
    node_index = np.unique(np.linspace(0, m, DETECTION_TIMES).round().astype(int))
    found = affine_outputs(model, problem.nodes[node_index], reference[node_index].T,
                           problem.params(q), problem.control, problem.s_scale)
    outputs, states = list(model.outputs), list(model.states)
    for output, state in (getattr(model, "observes", None) or {}).items():
        found[outputs.index(output)] = states.index(state)
    return found


def affine_outputs(model, times, x_ref, p, control=None, scale=None,
                   seed: int = 0) -> dict[int, int]:
    """Model output index -> the one state the output depends on, affinely
    with a gain != 0 (the test of the module doc), around the states
    ``x_ref`` (nx, len(times)) at ``times`` with parameters ``p`` (np,)."""
    rng = np.random.default_rng(seed)
    nx, n_points = model.n_states, DETECTION_POINTS
    times = np.asarray(times, dtype=float)
    x_ref = np.asarray(x_ref, dtype=float).reshape(nx, len(times))
    scale = np.ones(nx) if scale is None else np.asarray(scale, dtype=float)
    # each time once with the start p and once with p perturbed
    group_t = np.repeat(times, 2)
    group_x = np.repeat(x_ref, 2, axis=1)
    factors = np.exp(0.1 * rng.standard_normal((len(p), len(group_t))))
    factors[:, ::2] = 1.0
    group_p = np.asarray(p, dtype=float)[:, None] * factors
    t = np.repeat(group_t, n_points)
    spread = 0.1 * (np.abs(group_x) + scale[:, None])
    x = (np.repeat(group_x, n_points, axis=1)
         + np.repeat(spread, n_points, axis=1) * rng.standard_normal((nx, len(t))))
    pp = np.repeat(group_p, n_points, axis=1)
    u = control(t) if control is not None else np.zeros((0, len(t)))
    sign = rng.choice([-1.0, 1.0], size=(model.n_switches, len(t))) if model.n_switches else None
    with np.errstate(all="ignore"):
        z = model.eval_output(t, x, pp, u, sign)
    groups = (len(group_t), n_points)
    x, z = x.reshape(nx, *groups), z.reshape(model.n_outputs, *groups)
    found = {}
    for j in range(model.n_outputs):
        if not np.isfinite(z[j]).all():
            continue
        states = [i for i in range(nx) if _affine_in(x[i], z[j])]
        if len(states) == 1:
            found[j] = states[0]
    return found


def _affine_in(x, z) -> bool:
    """Whether z = a x + b with a != 0 holds to rounding in every group
    (row) of the points x, z (groups, points)."""
    for xg, zg in zip(x, z):
        centred = xg - xg.mean()
        if not np.any(centred):
            return False
        design = np.column_stack([centred, np.ones_like(centred)])
        line, *_ = np.linalg.lstsq(design, zg, rcond=None)
        gain, level = line[0], np.max(np.abs(zg))
        misfit = np.max(np.abs(zg - design @ line))
        if not (misfit <= AFFINE_RTOL * level
                and abs(gain) * np.ptp(xg) > GAIN_RTOL * level):
            return False
    return True


def node_estimates(problem: Problem, q, reference, observing: dict[int, int]) -> dict:
    """State index -> its values (m+1,) at the nodes from the data, NaN where
    no sample lies near a node."""
    by_state: dict[int, list] = {}
    for rs in problem.residual_sets:
        if rs.model_output in observing:
            by_state.setdefault(observing[rs.model_output], []).append(rs)
    estimates = {}
    for state, sets in sorted(by_state.items()):
        sets = [rs for rs in sets if rs.used] or sets
        samples = [state_samples(problem, q, reference, rs, state) for rs in sets]
        samples = [one for one in samples if len(one[0])]
        if samples:
            estimates[state] = _combined_nodes(problem.nodes, samples)
    return estimates


def state_samples(problem: Problem, q, reference, rs, state: int):
    """(t, v, weight) of the samples of residual set ``rs`` as values v of
    ``state`` at model times t, sorted by t (the inversion of the module doc)."""
    model, nodes = problem.model, problem.nodes
    keep = rs.factor > 0
    t = np.clip(rs.tau[keep] + problem.delay_values(q)[rs.output], nodes[0], nodes[-1])
    observed = rs.observed[keep] + problem.offset_values(q)[rs.output]
    x = np.array([np.interp(t, nodes, reference[:, i]) for i in range(model.n_states)])
    p = np.repeat(problem.params(q)[:, None], len(t), axis=1)
    u = problem.control(t) if problem.control is not None else np.zeros((0, len(t)))
    with np.errstate(all="ignore"):
        sign = (np.where(model.eval_switch(t, x, p, u) >= 0, 1.0, -1.0)
                if model.n_switches else None)
        step = 0.01 * (np.abs(x[state]) + problem.s_scale[state])
        shifted = x.copy()
        shifted[state] += step
        z = model.eval_output(t, x, p, u, sign)[rs.model_output]
        gain = (model.eval_output(t, shifted, p, u, sign)[rs.model_output] - z) / step
        v = x[state] + (observed - z) / gain
        weight = (gain / problem.project.outputs[rs.output].sigma) ** 2
    ok = np.isfinite(v) & np.isfinite(weight) & (weight > 0)
    order = np.argsort(t[ok], kind="stable")
    return t[ok][order], v[ok][order], weight[ok][order]


def _combined_nodes(nodes, samples) -> np.ndarray:
    """Node values (m+1,) of one state from the samples (t, v, weight) of one
    or more outputs: the inverse-variance mean of their local fits."""
    spacing = np.diff(nodes)
    near = np.minimum(np.r_[spacing[:1], spacing], np.r_[spacing, spacing[-1:]])
    total = np.zeros(len(nodes))
    precision = np.zeros(len(nodes))
    for t, v, weight in samples:
        step = np.median(np.diff(t)) if len(t) > 1 else near.max()
        for k, t_k in enumerate(nodes):
            half_width = min(WINDOW_FRACTION * near[k], WINDOW_SAMPLES * step)
            fit = local_fit(t, v, weight, t_k, half_width, near[k])
            if fit is not None:
                value, variance = fit
                total[k] += value / variance
                precision[k] += 1.0 / variance
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(precision > 0, total / precision, np.nan)


def local_fit(t, v, weight, t_k: float, half_width: float, reach: float):
    """(value, variance) at ``t_k`` of the weighted local polynomial fit of
    v(t) (t sorted) over the window of the module doc, or None without samples."""
    # a sample at the edge of a window (a node an exact number of samples
    # away) must not drop in or out with the rounding of its time
    reach, half_width = reach * _EDGE, half_width * _EDGE
    lo, hi = np.searchsorted(t, t_k - reach, "left"), np.searchsorted(t, t_k + reach, "right")
    if lo == hi:
        return None
    dt = t[lo:hi] - t_k
    chosen = np.flatnonzero(np.abs(dt) <= half_width)
    if len(chosen) < MIN_SAMPLES:
        chosen = np.sort(np.argsort(np.abs(dt), kind="stable")[:MIN_SAMPLES])
    if _beyond(dt[chosen]) > np.ptp(dt[chosen]):
        # the node lies beyond the samples by more than their span: extrapolate
        # from every sample within reach, by a line only over at most its span
        chosen = np.arange(hi - lo)
        if _beyond(dt) > 0:
            degree = 1 if np.ptp(dt) >= _beyond(dt) else 0
            return _polynomial_at_zero(dt, v[lo:hi], weight[lo:hi], degree)
    n_times = len(np.unique(dt[chosen]))
    degree = 2 if len(chosen) >= MIN_SAMPLES and n_times >= 3 else min(n_times - 1, 1)
    return _polynomial_at_zero(dt[chosen], v[lo:hi][chosen], weight[lo:hi][chosen], degree)


#: windows widened by this factor (see local_fit)
_EDGE = 1.0 + 1e-9


def _beyond(dt) -> float:
    """How far 0 lies outside the sorted times dt (0 if within)."""
    return max(dt[0], -dt[-1], 0.0)


def _polynomial_at_zero(dt, values, weight, degree: int):
    """(value, variance) at dt = 0 of the weighted least-squares polynomial."""
    width = np.max(np.abs(dt)) or 1.0
    root = np.sqrt(weight)
    design = np.vander(dt / width, degree + 1, increasing=True) * root[:, None]
    orthogonal, r = np.linalg.qr(design)
    coef = np.linalg.solve(r, orthogonal.T @ (values * root))
    first_row = np.linalg.inv(r)[0]   # [(X^T W X)^-1]_00 = |row 0 of R^-1|^2
    return float(coef[0]), float(first_row @ first_row)


# -- warm start -----------------------------------------------------------------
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
