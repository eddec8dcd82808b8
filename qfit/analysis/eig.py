"""Eigenvalue analysis of a model linearised along a trajectory (seed 5.5.1).

The right-hand side is linearised at points (t, x, p, u, sign) by central
finite differences, the finite-difference version of (5.52)::

    F[:, j] = (f(x + h_j e_j) - f(x - h_j e_j)) / (2 h_j),
    h_j     = eps * max(|x_j|, scale_j),    eps = mach**(1/3)

(the seed uses forward differences with eps = sqrt(mach); central differences
have error O(h^2), for which mach**(1/3) balances truncation and rounding).
All perturbations of all points go through *one* batched ``rhs`` call.  The
mode ``sign`` is held fixed while differencing, so a point next to a play
edge is differentiated with that mode's (smooth) formula.

Eigenvalues are characterised as in (5.53): a complex-conjugate pair gives
the eigenfrequency ``f_e = |Im lambda| / (2 pi)`` -- the *damped* frequency,
which is what the seed's Tab. 5.6/5.7 list (e.g. -9.589 +- 20.80i gives
3.311 Hz) -- and the damping factor ``D = -Re lambda / |lambda|``; the
undamped natural frequency ``|lambda| / (2 pi)`` is reported as well.  A real
eigenvalue gives the decay constant ``t = -1 / lambda`` (negative for an
unstable real eigenvalue, infinite for a zero one).

:func:`summarize` clusters the eigenvalues of all points: pairs by
frequency, real ones by magnitude, both on a log scale (a gap larger than the
ratio ``gap`` between neighbouring values starts a new cluster, or the
``n_oscillations`` / ``n_real`` largest gaps are split when given).  Results
are plain dataclasses; nothing here prints or plots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Linearization",
    "OscillationCluster",
    "RealCluster",
    "EigSummary",
    "linearize",
    "summarize",
    "eig_analysis",
    "sign_from_state",
]

#: default relative finite-difference step for central differences
DEFAULT_EPS = float(np.finfo(float).eps) ** (1.0 / 3.0)


# -- results -----------------------------------------------------------------
@dataclass(frozen=True)
class Linearization:
    """Linearisations of a model at M points.

    ``jacobian[m]`` is dF/dx (n_states, n_states) at point m; ``eigenvalues``
    (M, n_states) are its eigenvalues, each row sorted by real part, then
    imaginary part; ``f`` (n_states, M) is the right-hand side at the points
    (the constant term of (5.51)); ``step`` (n_states, M) the differencing
    steps used."""

    t: np.ndarray
    x: np.ndarray
    sign: np.ndarray
    f: np.ndarray
    jacobian: np.ndarray
    eigenvalues: np.ndarray
    step: np.ndarray

    @property
    def n_points(self) -> int:
        return self.jacobian.shape[0]


@dataclass(frozen=True)
class OscillationCluster:
    """Complex-conjugate pairs that belong together (one oscillation mode).

    ``eigenvalues`` holds the member with positive imaginary part of each pair
    and ``points`` the index of the point it came from.  Ranges are
    (min, max) over the members: ``frequency_hz`` is the damped eigenfrequency
    f_e = |Im lambda|/2pi of (5.53), ``natural_frequency_hz`` the undamped
    |lambda|/2pi, ``damping`` the damping factor D = -Re lambda/|lambda|."""

    eigenvalues: np.ndarray
    points: np.ndarray
    frequency_hz: tuple[float, float]
    natural_frequency_hz: tuple[float, float]
    damping: tuple[float, float]

    @property
    def count(self) -> int:
        return len(self.eigenvalues)

    @property
    def lowest(self) -> complex:
        """Member with the lowest frequency (the seed's "Lowest" column)."""
        return complex(self.eigenvalues[np.argmin(self.eigenvalues.imag)])

    @property
    def highest(self) -> complex:
        """Member with the highest frequency (the seed's "Highest" column)."""
        return complex(self.eigenvalues[np.argmax(self.eigenvalues.imag)])


@dataclass(frozen=True)
class RealCluster:
    """Real eigenvalues that belong together.  ``eigenvalue`` is the range
    (min, max) of the values, ``decay_constant_s`` the range of t = -1/lambda
    of (5.53) (inf for zero eigenvalues, negative for unstable ones)."""

    eigenvalues: np.ndarray
    points: np.ndarray
    eigenvalue: tuple[float, float]
    decay_constant_s: tuple[float, float]

    @property
    def count(self) -> int:
        return len(self.eigenvalues)


@dataclass(frozen=True)
class EigSummary:
    """Clusters of all eigenvalues of M points.  ``oscillations`` are sorted by
    decreasing frequency, ``real`` by decreasing |lambda| (the seed numbers
    its clusters that way: (1) is the fastest)."""

    n_points: int
    oscillations: tuple[OscillationCluster, ...]
    real: tuple[RealCluster, ...]


# -- linearisation -----------------------------------------------------------
def sign_from_state(model, t, x, p, u) -> np.ndarray:
    """Mode signs (n_switches, N) read off the switching functions at the
    state: +1 where sigma >= 0, else -1.  For choosing the mode of a given
    state (initial values, linearisation points) -- the integrator owns the
    mode along a trajectory."""
    t = np.atleast_1d(np.asarray(t, float))
    sigma = model.eval_switch(t, np.asarray(x, float), p, u)
    return np.where(sigma >= 0.0, 1.0, -1.0)


def _columns(value, n_rows: int, n: int, what: str) -> np.ndarray:
    """(n_rows,) or (n_rows, 1) or (n_rows, n) -> (n_rows, n) float array."""
    if value is None:
        value = np.zeros((n_rows, n))
    a = np.asarray(value, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != n_rows or a.shape[1] not in (1, n):
        raise ValueError(f"{what}: expected shape ({n_rows}, {n}) or ({n_rows},), "
                         f"got {np.shape(value)}")
    return np.broadcast_to(a, (n_rows, n))


def linearize(model, t, x, p, u=None, sign=None, *, eps: float = DEFAULT_EPS,
              scale=None) -> Linearization:
    """Jacobians dF/dx and their eigenvalues at M points.

    ``x`` is (n_states, M) (or (n_states,) for one point); ``t`` scalar or
    (M,); ``p``, ``u``, ``sign`` are (rows, M) or (rows,) to broadcast.  For a
    switched model without ``sign`` the mode is read off the state
    (:func:`sign_from_state`).  The step for state j is
    ``eps * max(|x_j|, scale_j)``; ``scale`` (n_states,) defaults to 1, i.e.
    states in SI units of order one or larger -- pass typical magnitudes for
    states that are always much smaller than one.
    """
    n = model.n_states
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] != n:
        raise ValueError(f"x: expected {n} rows (states of {model.name}), "
                         f"got {x.shape[0]}")
    m = x.shape[1]
    t = np.broadcast_to(np.asarray(t, dtype=float), (m,))
    p = _columns(p, model.n_params, m, "p")
    u = _columns(u, model.n_controls, m, "u")
    if model.n_switches:
        sign = (sign_from_state(model, t, x, p, u) if sign is None
                else _columns(sign, model.n_switches, m, "sign"))
    else:
        sign = np.zeros((0, m))
    scale = np.ones(n) if scale is None else np.asarray(scale, dtype=float)
    floor = np.broadcast_to(scale.reshape(n, -1), (n, m))
    h = eps * np.maximum(np.abs(x), floor)
    h = (x + h) - x                       # representable steps

    # batch layout: column block k = 0 centre, k = 1 + j plus, 1 + n + j minus
    k = 2 * n + 1
    xb = np.repeat(x[:, None, :], k, axis=1)               # (n, k, m)
    idx = np.arange(n)
    xb[idx, 1 + idx, :] += h
    xb[idx, 1 + n + idx, :] -= h
    rep = lambda a: np.repeat(a[:, None, :], k, axis=1).reshape(a.shape[0], k * m)
    fb = model.eval_rhs(np.repeat(t[None, :], k, axis=0).reshape(k * m),
                        xb.reshape(n, k * m), rep(p), rep(u),
                        rep(sign) if model.n_switches else None)
    fb = fb.reshape(n, k, m)
    f0 = fb[:, 0, :]
    # jac[m, i, j] = (f_i(x + h_j) - f_i(x - h_j)) / (2 h_j)
    jac = ((fb[:, 1:1 + n, :] - fb[:, 1 + n:, :]) / (2.0 * h[None, :, :]))
    jac = np.transpose(jac, (2, 0, 1))
    if not np.all(np.isfinite(jac)):
        from qfit.errors import ModelError

        bad = np.unique(np.nonzero(~np.isfinite(jac))[0])
        raise ModelError(f"model {model.name}: rhs is not finite near the "
                         f"linearisation point(s) {bad.tolist()[:10]}; check the "
                         "states and parameters there")
    lam = np.linalg.eigvals(jac)
    lam = np.sort_complex(lam)
    return Linearization(t=np.array(t), x=x.copy(), sign=np.array(sign), f=f0,
                         jacobian=jac, eigenvalues=lam, step=h)


# -- summary -----------------------------------------------------------------
def _split(values: np.ndarray, gap: float, n_clusters: int | None) -> list[np.ndarray]:
    """Index groups of ``values`` (> 0) clustered on a log scale."""
    if len(values) == 0:
        return []
    order = np.argsort(values)
    logv = np.log(values[order])
    d = np.diff(logv)
    if n_clusters is not None:
        n_cut = max(0, min(int(n_clusters) - 1, len(d)))
        cuts = np.sort(np.argsort(d)[len(d) - n_cut:]) if n_cut else np.array([], int)
    else:
        cuts = np.nonzero(d > np.log(gap))[0]
    return [g for g in np.split(order, cuts + 1) if len(g)]


def _range(a) -> tuple[float, float]:
    return (float(np.min(a)), float(np.max(a)))


def summarize(eigenvalues, *, gap: float = 1.3, n_oscillations: int | None = None,
              n_real: int | None = None, imag_tol: float = 1e-8) -> EigSummary:
    """Cluster eigenvalues (M, n) -- or a :class:`Linearization` -- of M points.

    An eigenvalue counts as complex when |Im| > imag_tol * |lambda|.  Pairs are
    clustered by damped frequency, real eigenvalues by |lambda| (negative,
    positive and zero ones never share a cluster)."""
    if isinstance(eigenvalues, Linearization):
        eigenvalues = eigenvalues.eigenvalues
    lam = np.asarray(eigenvalues, dtype=complex)
    if lam.ndim == 1:
        lam = lam[None, :]
    n_points = lam.shape[0]
    point = np.repeat(np.arange(n_points), lam.shape[1])
    lam = lam.ravel()
    mag = np.abs(lam)
    is_complex = np.abs(lam.imag) > imag_tol * mag

    osc = []
    sel = np.nonzero(is_complex & (lam.imag > 0))[0]
    for g in _split(lam.imag[sel], gap, n_oscillations):
        ev, pt = lam[sel[g]], point[sel[g]]
        a = np.abs(ev)
        osc.append(OscillationCluster(
            eigenvalues=ev, points=pt,
            frequency_hz=_range(ev.imag / (2 * np.pi)),
            natural_frequency_hz=_range(a / (2 * np.pi)),
            damping=_range(-ev.real / a)))
    osc.sort(key=lambda c: -c.frequency_hz[1])

    real = []
    rl = np.nonzero(~is_complex)[0]
    re = lam.real[rl]
    zero = rl[re == 0.0]
    groups = []
    for sgn in (-1.0, 1.0):
        s = rl[np.sign(re) == sgn]
        groups += [s[g] for g in _split(np.abs(lam.real[s]), gap,
                                        n_real if sgn < 0 else None)]
    if len(zero):
        groups.append(zero)
    for g in groups:
        ev = lam.real[g]
        with np.errstate(divide="ignore"):
            tau = np.where(ev == 0.0, np.inf, -1.0 / np.where(ev == 0.0, 1.0, ev))
        real.append(RealCluster(eigenvalues=ev, points=point[g],
                                eigenvalue=_range(ev), decay_constant_s=_range(tau)))
    real.sort(key=lambda c: -max(abs(c.eigenvalue[0]), abs(c.eigenvalue[1])))
    return EigSummary(n_points=n_points, oscillations=tuple(osc), real=tuple(real))


def eig_analysis(model, t, x, p, u=None, sign=None, *, eps: float = DEFAULT_EPS,
                 scale=None, **summary_options) -> tuple[Linearization, EigSummary]:
    """:func:`linearize` then :func:`summarize` (options passed through)."""
    lin = linearize(model, t, x, p, u, sign, eps=eps, scale=scale)
    return lin, summarize(lin, **summary_options)
