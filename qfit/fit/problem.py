r"""The estimation problem of a project: unknowns, bounds, scales, residuals.

Unknowns (seed 5.3, 6.2.3)
--------------------------
Multiple-shooting nodes :math:`s_0,\dots,s_m` on the grid of the ``timing``
block and the global unknowns

.. math::  q = (p_\text{free},\; d_\text{free},\; o_\text{free})

(free parameters in model order, then the free delays and the free offsets in
output order).  Fixed entries (``y`` in the fix column) are not unknowns.
The state block's [min, max] bounds the *initial* value :math:`s_0` only;
interior nodes are free (a state such as engine speed varies far beyond the
bounds of its initial value over a drive).  Parameters, delays and offsets
are bounded by [min, max].  The ``sca`` column scales the unknowns inside the
solver; delays are scaled by their range (or 10 ms if fixed range is 0),
offsets by the output's sigma.

Residuals
---------
For every output with ``use = y`` and every residual time :math:`\tau_j`
(measurement time) of the residual grid:

.. math::

    r_{ij} = \frac{w_{ij}}{\sigma_i}\,\bigl(z_i(\tau_j + d_i) - \xi_i(\tau_j) - o_i\bigr)

which is :math:`z_i(t) - (\xi_i(t - d_i) + o_i)` at :math:`t = \tau_j + d_i`:
a negative delay means the measurement lags the model.  The residual times
and the observations :math:`\xi_i(\tau_j)` are fixed when the problem is
built; the model's smooth dense output is evaluated at the shifted time, so
the objective is smooth in :math:`d` (interpolating noisy samples at shifted
times makes it ripple with the sample period).  :math:`\bar d` below is the
centre of the delay's range if it is free and bounded, else its start value,
so the residual set is the project's, not the start's: fits from other start
values minimise the same objective.

Residual grid (key ``residual_grid``):

* ``samples`` (the default): the residual times are measurement samples
  :math:`\tau_j = j\,\Delta t`, or the file's own times (missing samples
  skipped), so no measurement
  is interpolated.  ``nstop = 0``: every sample; ``nstop = n > 0``: per
  shooting interval the samples nearest to ``n`` equidistant times
  :math:`t_k + l (t_{k+1}-t_k)/n - \bar d`, :math:`l=0..n-1` (duplicates
  dropped, so coarse data can give fewer).
* ``equidistant`` (QuickFit: "number of least-squares residuals to be
  taken per multiple-shooting interval, using an equidistant time grid",
  seed A.2.2): ``n`` grid steps per shooting interval, that is the
  ``n + 1`` times

  .. math::  \tau_{kl} = (1 - l/n)\,t_k + (l/n)\,t_{k+1} - \bar d, \qquad l = 0..n,

  both ends included, so a node time is the end of one interval and the
  start of the next and carries two residuals (equal here: the same model
  time on the same interval).  The observation is interpolated linearly
  between the two samples around :math:`\tau` (:func:`interpolate_samples`),
  the curvature weight likewise; a time outside the data or next to a
  missing sample carries no residual.  Every
  output then has :math:`m(n+1)` residuals whatever its sample rate, which
  is what the seed's Tab. 5.5 shows: overall / per-sample
  :math:`\ell_2 = 121.8 = \sqrt{37 \cdot 401}` for outputs at 50 Hz to
  1 kHz: m = 37 one-second intervals and 401 residuals per interval, which
  is n = 400 with both ends (n = 401 with one end would give the same
  count, but 401 is prime and 400 the kind of value the seed's listing
  uses, nstop = 200).  Interpolated residuals are not independent
  observations, but the statistics count each residual as one: an
  interpolated value has the noise variance :math:`((1-a)^2 + a^2)\,\sigma^2`
  (a the fraction between the samples, 2/3 on average), and on a grid finer
  than the samples neighbouring residuals share the noise of the same two
  samples, so there the variance factor comes out near 2/3 and the
  standard deviations too small by about
  :math:`\sqrt{(2/3)\,n_\text{samples}/n_\text{grid}}`.  On exact data
  the interpolation errs by up to :math:`\Delta t^2 |\ddot z| / 8`.
* Horizon rule (both grids): a residual time is used only if
  :math:`\tau_j + d` lies in :math:`[t_0, t_m]` for *every* allowed delay
  (``[min_d, max_d]`` if the delay is free, its value if fixed).  The
  residual set then never changes while the delay moves, which keeps the
  objective continuous; with a free delay the equidistant grid loses the
  times within half the delay's range of the ends.

Curvature weights (factor ``f`` of the outputs block): with
:math:`\tilde\xi^{(-j)}` the observation smoothed by a Gaussian of
:data:`CURVATURE_SIGMA` samples (normalized convolution, missing samples
skipped) *leaving sample j out*, and
:math:`\kappa_j = |\tilde\xi^{(-j)}_{j+1} - 2\tilde\xi^{(-j)}_j + \tilde\xi^{(-j)}_{j-1}|`,

.. math::  w_{ij} = 1 + f\,\kappa_j / \bar\kappa

where :math:`\bar\kappa` is the mean of :math:`\kappa` over the signal; so the
mean weight is :math:`1+f` and weights grow where the observed trajectory
bends (oscillations).  ``f = 0`` gives :math:`w = 1`.  Leaving sample j out
makes :math:`w_j` independent of the noise of sample j: weights computed
from the sample itself correlate with its noise and bias the estimate (by
more than a standard deviation in a test with f = 5).  The weights are
deliberate, not inverse noise levels, so the statistics use the sandwich
covariance (:mod:`qfit.fit.stats`).

Priors (5.1.6): a free parameter or free initial state whose sigma is finite
adds :math:`(v - v_\text{init})/\sigma`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from qfit.bind import BoundProject
from qfit.fit.unknowns import Unknown

CURVATURE_SIGMA = 5.0
#: the largest |observation / sigma| a residual set takes: no measurement is
#: 1e100 standard deviations large, and beyond about 1e150 the squares of
#: the residuals overflow (and the curvature weights before them)
MAX_SCALED_OBSERVATION = 1e100
#: a grid time within this many sample periods of a sample takes that sample
#: alone (grid times are sums of rounded products, exact sample times rarely)
SNAP_SAMPLES = 1e-7


@dataclass(frozen=True, eq=False)
class ResidualSet:
    """Residual rows of one output with data."""

    output: int              # project output index
    model_output: int        # index into the model's outputs
    used: bool               # in the objective (use = y); unused outputs are only reported
    tau: np.ndarray          # measurement times of the residuals (samples or grid times)
    observed: np.ndarray     # xi at tau (interpolated on the equidistant grid)
    factor: np.ndarray       # w / sigma per residual
    weight: np.ndarray       # the curvature weight w alone (noise scale of the residual)


@dataclass(frozen=True, eq=False)
class Problem:
    bound: BoundProject
    nodes: np.ndarray                # (m+1,)
    s0_init: np.ndarray              # (nx,) model state order
    s0_free: np.ndarray              # (nx,) bool
    s_scale: np.ndarray              # (nx,)
    p_init: np.ndarray               # (np,) model parameter order
    free_params: np.ndarray          # model parameter indices in q
    delay_outputs: np.ndarray        # project output indices with free delay
    offset_outputs: np.ndarray       # project output indices with free offset
    delays: np.ndarray               # (n_outputs,) initial/fixed delays
    offsets: np.ndarray              # (n_outputs,)
    unknowns: tuple[Unknown, ...]    # all, fixed too, in the order of the results
    y_order: tuple[int, ...]         # y = (free s_0, q) as indices into unknowns
    residual_sets: tuple[ResidualSet, ...]
    control: object = field(repr=False)
    #: the stepper of every integration (qfit.integrate.solve.METHODS): the
    #: project's ``integrator`` key, or an override (dataclasses.replace)
    integrator: str = "rkf45"

    @property
    def model(self):
        return self.bound.model

    @property
    def estimated(self) -> tuple[Unknown, ...]:
        """The free unknowns in the order of y."""
        return tuple(self.unknowns[i] for i in self.y_order)

    @property
    def project(self):
        return self.bound.project

    @property
    def n_s0_free(self) -> int:
        return int(self.s0_free.sum())

    @property
    def nq(self) -> int:
        return len(self.free_params) + len(self.delay_outputs) + len(self.offset_outputs)

    @property
    def q_init(self) -> np.ndarray:
        return np.array([u.init for u in self.estimated[self.n_s0_free:]])

    @property
    def y_lower(self) -> np.ndarray:
        return np.array([u.lower for u in self.estimated])

    @property
    def y_upper(self) -> np.ndarray:
        return np.array([u.upper for u in self.estimated])

    @property
    def q_scale(self) -> np.ndarray:
        return np.array([u.scale for u in self.estimated[self.n_s0_free:]])

    # -- views of q -----------------------------------------------------------
    def params(self, q) -> np.ndarray:
        p = self.p_init.copy()
        p[self.free_params] = q[:len(self.free_params)]
        return p

    def delay_values(self, q) -> np.ndarray:
        d = self.delays.copy()
        start = len(self.free_params)
        d[self.delay_outputs] = q[start:start + len(self.delay_outputs)]
        return d

    def offset_values(self, q) -> np.ndarray:
        o = self.offsets.copy()
        start = len(self.free_params) + len(self.delay_outputs)
        o[self.offset_outputs] = q[start:start + len(self.offset_outputs)]
        return o

    @property
    def delay_column(self) -> dict[int, int]:
        """Project output index -> column of q."""
        start = len(self.free_params)
        return {int(o): start + i for i, o in enumerate(self.delay_outputs)}

    @property
    def offset_column(self) -> dict[int, int]:
        start = len(self.free_params) + len(self.delay_outputs)
        return {int(o): start + i for i, o in enumerate(self.offset_outputs)}

    @property
    def n_residuals(self) -> int:
        return sum(len(r.tau) for r in self.fitted_sets)

    @property
    def fitted_sets(self) -> tuple[ResidualSet, ...]:
        """The residual sets of the outputs in the objective."""
        return tuple(r for r in self.residual_sets if r.used)

    @property
    def labels(self) -> list[str]:
        """Labels of the components of y."""
        return [u.label for u in self.estimated]


def curvature_weights(observed: np.ndarray, factor: float) -> np.ndarray:
    """w_j = 1 + f * kappa_j / mean(kappa), with kappa_j from a leave-one-out
    smoothing (module docstring): w_j does not depend on sample j itself."""
    observed = np.asarray(observed, dtype=float)
    if factor == 0 or observed.size < 3:
        return np.ones_like(observed)
    from qfit.data.smooth import gaussian_kernel

    kernel = gaussian_kernel(CURVATURE_SIGMA)
    centre = kernel.size // 2
    g0, g1 = kernel[centre], kernel[centre + 1]
    valid = np.isfinite(observed)
    values = np.where(valid, observed, 0.0)
    numerator = _correlate_zero_padded(values, kernel)
    denominator = _correlate_zero_padded(valid.astype(float), kernel)
    own = np.where(valid, 1.0, 0.0)

    def without_sample_j(i_shift, g):
        """Smoothed value at j + i_shift with sample j left out."""
        num = np.roll(numerator, -i_shift) - g * values
        den = np.roll(denominator, -i_shift) - g * own
        with np.errstate(invalid="ignore", divide="ignore"):
            return num / den

    kappa = np.abs(without_sample_j(1, g1) - 2 * without_sample_j(0, g0)
                   + without_sample_j(-1, g1))
    kappa[[0, -1]] = np.nan  # the rolled neighbours wrap around at the ends
    kappa[0], kappa[-1] = kappa[1], kappa[-2]
    finite = np.isfinite(kappa)
    mean = kappa[finite].mean() if finite.any() else 0.0
    level = np.max(np.abs(values)) if values.size else 0.0
    if not mean > 1e-12 * level:  # no curvature beyond rounding (constant signal)
        return np.ones_like(observed)
    kappa[~finite] = 0.0
    return 1.0 + factor * kappa / mean


def _correlate_zero_padded(values: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """sum_i kernel[i] * values[j + i - centre], zeros outside (odd kernel)."""
    centre = kernel.size // 2
    return np.convolve(values, kernel[::-1])[centre:centre + values.size]


def _selected_samples(series, nodes, nstop, delay_lo, delay_hi, delay_centre) -> np.ndarray:
    """Indices of the measurement samples that carry residuals."""
    n = series.n_samples
    if nstop == 0:
        index = np.arange(n)
    else:
        h = np.diff(nodes)
        grid = (nodes[:-1, None] + h[:, None] * (np.arange(nstop) / nstop)[None, :]).ravel()
        # clipped before the cast: a delay of -1e308 puts the grid beyond int64
        with np.errstate(over="ignore", invalid="ignore"):
            position = np.clip(np.rint(series.positions(grid - delay_centre)), 0, n - 1)
        index = np.unique(position.astype(np.int64))
    keep = _inside_horizon(series.times()[index], nodes, delay_lo, delay_hi)
    keep &= np.isfinite(series.values[index])
    return index[keep]


def _inside_horizon(tau, nodes, delay_lo, delay_hi) -> np.ndarray:
    """The horizon rule: tau + d in [t_0, t_m] for every allowed delay d."""
    eps = 1e-9 * max(nodes[-1] - nodes[0], 1.0)
    return (tau + delay_lo >= nodes[0] - eps) & (tau + delay_hi <= nodes[-1] + eps)


def _delay_window(geo) -> tuple[float, float, float]:
    """(lowest, highest, centre) delay: the allowed range and the d-bar of the
    module docstring."""
    lo, hi = ((geo.delay_min, geo.delay_max) if not geo.delay_fix
              else (geo.delay_init, geo.delay_init))
    centre = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else geo.delay_init
    return lo, hi, centre


def residual_samples(project, output: int, series) -> np.ndarray:
    """Indices of the samples of project output ``output`` that carry
    residuals on the ``samples`` grid (the nstop and horizon rules of the
    module docstring)."""
    lo, hi, centre = _delay_window(project.geometry[output])
    return _selected_samples(series, project.shooting_grid(), project.objective.nstop, lo, hi,
                             centre)


def equidistant_times(nodes: np.ndarray, nstop: int, delay_centre: float) -> np.ndarray:
    """The measurement times tau_kl = (1 - l/n) t_k + (l/n) t_{k+1} - d-bar,
    l = 0..n, of every interval k, in order (node times twice)."""
    a = np.arange(nstop + 1) / nstop
    grid = (1.0 - a)[None, :] * nodes[:-1, None] + a[None, :] * nodes[1:, None]
    return grid.ravel() - delay_centre


def interpolate_samples(values: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Samples ``values[i]`` interpolated linearly at the fractional sample
    indices ``position`` (:meth:`qfit.data.Series.positions` of the times):
    v_i + a (v_{i+1} - v_i) (exact for constant data); a position within
    SNAP_SAMPLES of a sample takes that sample alone; NaN outside the
    samples or where a sample used is missing."""
    values = np.asarray(values, dtype=float)
    position = np.asarray(position, dtype=float)
    if not values.size:
        return np.full(position.shape, np.nan)
    nearest = np.rint(position)
    on_sample = np.abs(position - nearest) <= SNAP_SAMPLES
    lower = np.where(on_sample, nearest, np.floor(position))
    last = values.size - 1
    inside = (lower >= 0) & ((lower < last) | ((lower == last) & on_sample))
    i = np.clip(lower, 0, last).astype(np.int64)
    j = np.minimum(i + 1, last)
    with np.errstate(invalid="ignore"):
        between = values[i] + (position - lower) * (values[j] - values[i])
    return np.where(inside, np.where(on_sample, values[i], between), np.nan)


def _equidistant_rows(project, output: int, series, weights):
    """(tau, observed, weight) of output ``output`` on the equidistant grid."""
    nodes = project.shooting_grid()
    lo, hi, centre = _delay_window(project.geometry[output])
    tau = equidistant_times(nodes, project.objective.nstop, centre)
    tau = tau[_inside_horizon(tau, nodes, lo, hi)]
    position = series.positions(tau)
    observed = interpolate_samples(series.values, position)
    weight = interpolate_samples(weights, position)
    keep = np.isfinite(observed) & np.isfinite(weight)
    return tau[keep], observed[keep], weight[keep]


def residual_rows(project, output: int, series, weights):
    """(tau, observed xi(tau), curvature weight w) of the residuals of project
    output ``output`` on the project's residual grid (module docstring)."""
    if project.residual_grid == "equidistant":
        return _equidistant_rows(project, output, series, weights)
    index = residual_samples(project, output, series)
    return (series.times()[index], np.asarray(series.values, dtype=float)[index],
            weights[index])


def _delay_scale(geo) -> float:
    """Delays are scaled by their range (10 ms when the range is empty or infinite)."""
    width = geo.delay_max - geo.delay_min
    return width if math.isfinite(width) and width > 0 else 0.01


def project_unknowns(project) -> tuple[Unknown, ...]:
    """Every parameter, initial state, delay and offset of a project, fixed
    ones too, in the order of the results: parameters and states in the
    project's order, then the delays and the offsets of the outputs."""
    unknowns = [Unknown("param", row.name, row.unit, row.init, row.min, row.max, row.scale,
                        fixed=row.fix, sigma=row.sigma) for row in project.params]
    unknowns += [Unknown("state", row.name, row.unit, row.init, row.min, row.max, row.scale,
                         fixed=row.fix, sigma=row.sigma) for row in project.states]
    pairs = list(zip(project.outputs, project.geometry))
    unknowns += [Unknown("delay", out.name, "s", geo.delay_init, geo.delay_min, geo.delay_max,
                         _delay_scale(geo), fixed=geo.delay_fix) for out, geo in pairs]
    unknowns += [Unknown("offset", out.name, out.unit, geo.offset_init, geo.offset_min,
                         geo.offset_max, out.sigma, fixed=geo.offset_fix) for out, geo in pairs]
    return tuple(unknowns)


def _check_magnitude(out, series) -> None:
    """DataError at the first sample beyond MAX_SCALED_OBSERVATION sigmas."""
    from qfit.errors import DataError

    values = np.asarray(series.values, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):   # NaN: missing; a tiny sigma
        bad = np.flatnonzero(np.abs(values) > MAX_SCALED_OBSERVATION * out.sigma)
    if bad.size:
        i = int(bad[0])
        raise DataError(series.path, f"sample {values[i]:g} of output '{out.name}' is more than "
                        f"{MAX_SCALED_OBSERVATION:g} times its sigma {out.sigma:g}: its residuals "
                        "would overflow (check the sample, and the sigma in the project)",
                        line=i + 1)


def _inside_window(project, output: int, series):
    """The samples of ``series`` that can carry residuals: times within the
    horizon widened by the largest allowed delay (and, on the equidistant
    grid, one sample for the interpolation).  A recording longer than the
    window then weighs (curvature weights, their mean) as the window alone."""
    if series is None:
        return None
    lo, hi, _ = _delay_window(project.geometry[output])
    reach = max(abs(lo), abs(hi))
    if not math.isfinite(reach):
        return series
    nodes = project.shooting_grid()
    margin = reach + 1e-9 * max(nodes[-1] - nodes[0], 1.0)
    if project.residual_grid == "equidistant":
        margin += series.spacing
    return series.window(nodes[0] - margin, nodes[-1] + margin)


def _residual_sets(bound: BoundProject, require_outputs: bool) -> tuple[ResidualSet, ...]:
    """The residual rows of every output with data; only the used ones enter the fit."""
    project, model_outputs = bound.project, list(bound.model.outputs)
    sets = []
    for i, (out, series) in enumerate(zip(project.outputs, bound.outputs)):
        if series is None and (not require_outputs or not out.use):
            continue
        series = _inside_window(project, i, series)
        _check_magnitude(out, series)
        weights = curvature_weights(np.asarray(series.values, dtype=float), out.curvature)
        tau, observed, weight = residual_rows(project, i, series, weights)
        if require_outputs and out.use and not len(tau):
            raise project.error(out, "file", f"output '{out.name}' has no measured sample "
                                "inside the horizon for every allowed delay (all missing, or "
                                "the file too short); fix the data or set use = n")
        sets.append(ResidualSet(
            output=i, model_output=model_outputs.index(out.name), used=out.use, tau=tau,
            observed=observed, factor=weight / out.sigma, weight=weight))
    if require_outputs and project.outputs and not any(r.used for r in sets):
        raise project.error(project.outputs[0], "use", "no output is fitted (use = n on every "
                            "output): there is nothing to estimate from; set use = y on one")
    return tuple(sets)


def build_problem(bound: BoundProject, require_outputs: bool = True) -> Problem:
    """Lay out the unknowns and residuals of a bound project.  Without
    ``require_outputs`` (simulation), outputs whose data is missing carry no
    residuals."""
    from qfit.integrate import SampledControl

    project, model = bound.project, bound.model
    states = [project.states[i] for i in bound.state_order]
    params = [project.params[i] for i in bound.param_order]
    geometry = project.geometry
    unknowns = project_unknowns(project)
    index = {(u.kind, u.name): i for i, u in enumerate(unknowns)}
    # y = (free s_0 in model order, free p in model order, free delays, free offsets)
    y_order = ([index["state", s.name] for s in states if not s.fix]
               + [index["param", p.name] for p in params if not p.fix]
               + [i for i, u in enumerate(unknowns) if u.kind == "delay" and not u.fixed]
               + [i for i, u in enumerate(unknowns) if u.kind == "offset" and not u.fixed])

    control = None
    if model.n_controls:
        order = bound.control_order
        control = SampledControl.from_times([(bound.controls[j].times(),
                                   np.asarray(bound.controls[j].values, dtype=float))
                                  for j in order])
    return Problem(
        bound=bound, nodes=project.shooting_grid(), s0_init=np.array([s.init for s in states]),
        s0_free=np.array([not s.fix for s in states], dtype=bool),
        s_scale=np.array([s.scale for s in states]), p_init=np.array([p.init for p in params]),
        free_params=np.array([i for i, p in enumerate(params) if not p.fix], dtype=np.int64),
        delay_outputs=np.array([i for i, g in enumerate(geometry) if not g.delay_fix],
                               dtype=np.int64),
        offset_outputs=np.array([i for i, g in enumerate(geometry) if not g.offset_fix],
                                dtype=np.int64),
        delays=np.array([g.delay_init for g in geometry]),
        offsets=np.array([g.offset_init for g in geometry]), unknowns=unknowns,
        y_order=tuple(y_order), residual_sets=_residual_sets(bound, require_outputs),
        control=control, integrator=project.integrator)
