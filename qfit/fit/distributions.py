r"""The distribution functions the statistics need, in pure Python (no scipy:
importing scipy.special costs ~160 ms, more than a small fit).

What is computed (all in double precision, for real degrees of freedom):

* :func:`normal_quantile` :math:`\Phi^{-1}(p)`: Acklam's rational start,
  refined by Halley steps on :math:`\Phi(x) - p` with ``math.erf``/``erfc``
  (the tail form below 1/4, so tails down to 1e-300 keep full relative
  accuracy).
* :func:`chi2_sf` :math:`Q_{\chi^2_\nu}(x) = Q(\nu/2, x/2)` and
  :func:`chi2_isf`, its inverse in :math:`x`, from the regularized incomplete
  gamma function: :math:`P(a, x)` by its power series for :math:`x < a + 1`,
  :math:`Q(a, x)` by Legendre's continued fraction (modified Lentz) above.
  The prefactor :math:`x^a e^{-x}/\Gamma(a)` is formed in logarithms with
  Stirling's correction and :math:`\ln(1+t) - t` for large :math:`a`, so
  :math:`\nu` up to 1e7 and survival values down to 1e-300 stay accurate.
* :func:`f_quantile` :math:`F^{-1}_{d_1,d_2}(p)` from the regularized
  incomplete beta function, :math:`F_{d_1,d_2}(f) = I_x(d_1/2, d_2/2)` with
  :math:`x = d_1 f / (d_1 f + d_2)`; :math:`I_x(a, b)` by the continued
  fraction of DiDonato and Morris (BFRAC), applied to :math:`I_x(a, b)` or to
  :math:`1 - I_x = I_{1-x}(b, a)`, whichever converges, with :math:`1 - x`
  carried separately so that neither tail loses digits.
* :func:`t_quantile` through :math:`t_\nu(1 - s)^2 = F^{-1}_{1,\nu}(1 - 2s)`
  (the identity (5.39) of the seed uses), solved for :math:`t` directly; the
  normal quantile for :math:`\nu > 10^{20}`.

Inverses solve :math:`\ln G(q) = \ln p` in :math:`\ln q` by Halley's method
(first and second derivatives are known in closed form) inside a bracket
that bisection (geometric mean) keeps whenever a step would leave it, so
they always converge; the start is the usual Wilson-Hilferty / Numerical
Recipes guess.  The tests compare every function with scipy.special on grids
over the degrees of freedom, probabilities and tails: relative differences
are below 1e-12 except where scipy itself is less accurate (checked with
mpmath).
"""

from __future__ import annotations

import math

_EPS = 2.220446049250313e-16
_TINY = 1e-300
_HUGE = 1.7976931348623157e308
_LN_SQRT_2PI = 0.9189385332046727418
_SQRT_2PI = 2.5066282746310005024
_SQRT1_2 = 0.70710678118654752440
_MAX_ITER = 1_000_000
_LIMIT_DOF = 1e20


# ---------------------------------------------------------------- checks

def _probability(p, name="p"):
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"{name} must lie strictly between 0 and 1, got {p!r}")
    return p


def _dof(nu, name, allow_inf=False):
    nu = float(nu)
    if not nu > 0.0 or (nu == math.inf and not allow_inf):
        kind = "positive" if allow_inf else "positive and finite"
        raise ValueError(f"{name} (degrees of freedom) must be {kind}, got {nu!r}")
    return nu


# ---------------------------------------------------------------- helpers

def _log1mexp(l):
    """ln(1 - e^l) for l <= 0."""
    if l > -0.6931471805599453:
        return math.log(-math.expm1(l)) if l < 0.0 else -math.inf
    return math.log1p(-math.exp(l))


def _log1pmx(t):
    """ln(1 + t) - t, accurate also for small t (t > -1)."""
    if -0.5 <= t <= 1.0:
        r = t / (2.0 + t)
        r2 = r * r
        total, power, k = 0.0, 1.0, 3.0
        while True:
            term = power / k
            total += term
            if term <= 1e-17 * total:
                break
            power *= r2
            k += 2.0
        return 2.0 * r * r2 * total - t * r
    return math.log1p(t) - t


_STIRLING = (1.0 / 12.0, -1.0 / 360.0, 1.0 / 1260.0, -1.0 / 1680.0, 1.0 / 1188.0,
             -691.0 / 360360.0, 1.0 / 156.0, -3617.0 / 122400.0)


def _stirlerr(z):
    """ln Gamma(z) - [(z - 1/2) ln z - z + ln sqrt(2 pi)]."""
    if z >= 10.0:
        w = 1.0 / (z * z)
        total = 0.0
        for c in reversed(_STIRLING):
            total = total * w + c
        return total / z
    return math.lgamma(z) - (z - 0.5) * math.log(z) + z - _LN_SQRT_2PI


# ---------------------------------------------------------------- incomplete gamma

def _gamma_log_prefix(a, x):
    """ln(x^a e^-x / Gamma(a))."""
    if a < 10.0:
        return a * math.log(x) - x - math.lgamma(a)
    if x < 0.5 * a:
        ratio = x / a
        lr = math.log(ratio) if ratio > 1e-300 else math.log(x) - math.log(a)
        body = lr - (x - a) / a
    else:
        body = _log1pmx((x - a) / a)
    return a * body + 0.5 * math.log(a / (2.0 * math.pi)) - _stirlerr(a)


def _gamma_log(a, x):
    """(ln P(a, x), ln Q(a, x), ln prefix) for a > 0, 0 < x < inf."""
    lnpre = _gamma_log_prefix(a, x)
    if x < a + 1.0:
        # P = prefix/a * sum_n x^n / ((a+1)...(a+n))
        term = total = 1.0
        ap = a
        for _ in range(_MAX_ITER):
            ap += 1.0
            term *= x / ap
            total += term
            if term < total * 1e-17:
                break
        lnp = lnpre + math.log(total / a)
        return lnp, _log1mexp(lnp), lnpre
    # Q = prefix * 1/(x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...))), modified Lentz
    b = (x - a) + 1.0
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, _MAX_ITER):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        if abs(d) < _TINY:
            d = _TINY
        c = b + an / c
        if abs(c) < _TINY:
            c = _TINY
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) <= _EPS:
            break
    lnq = lnpre + math.log(h)
    return _log1mexp(lnq), lnq, lnpre


# ---------------------------------------------------------------- incomplete beta

def _beta_log_prefix(a, b, x, y):
    """ln(x^a y^b / B(a, b)), with y = 1 - x given separately (accurately)."""
    c = a + b
    u = x * (b / a) - y            # x c / a - 1
    la = a * (math.log1p(u) if -0.5 < u < 1.0 else math.log(x) + math.log1p(b / a))
    v = y * (a / b) - x            # y c / b - 1
    lb = b * (math.log1p(v) if -0.5 < v < 1.0 else math.log(y) + math.log1p(a / b))
    return (la + lb + _stirlerr(c) - _stirlerr(a) - _stirlerr(b)
            + 0.5 * (math.log(a) + math.log(b / c)) - _LN_SQRT_2PI)


def _beta_fraction(a, b, x, y):
    """Continued fraction F with I_x(a, b) = prefix / F (Didonato & Morris
    BFRAC, as in Boost's ibeta_fraction2); converges fast for x below the mean."""
    s = a * y - b * x + 1.0
    f = a * s / (a + 1.0)
    if f == 0.0:
        f = _TINY
    C, D = f, 0.0
    for m in range(1, _MAX_ITER):
        am1 = a + 2 * m - 1.0
        an = (a + m - 1.0) * (a + b + m - 1.0) * m * (b - m) * x * x / (am1 * am1)
        bn = m + m * (b - m) * x / am1 + (a + m) * (s + m * (1.0 + y)) / (am1 + 2.0)
        D = bn + an * D
        if D == 0.0:
            D = _TINY
        C = bn + an / C
        if C == 0.0:
            C = _TINY
        D = 1.0 / D
        delta = C * D
        f *= delta
        if abs(delta - 1.0) <= _EPS:
            break
    return f


def _beta_log(a, b, x, y):
    """(ln I_x(a, b), ln I_y(b, a) = ln(1 - I_x(a, b)), ln prefix)."""
    if x <= 0.0:
        return -math.inf, 0.0, -math.inf
    if y <= 0.0:
        return 0.0, -math.inf, -math.inf
    lnpre = _beta_log_prefix(a, b, x, y)
    if (a + 1.0) * y >= (b + 1.0) * x:
        lni = lnpre - math.log(_beta_fraction(a, b, x, y))
        return lni, _log1mexp(lni), lnpre
    lnj = lnpre - math.log(_beta_fraction(b, a, y, x))
    return _log1mexp(lnj), lnj, lnpre


# ---------------------------------------------------------------- root finding

def _solve(func, q, target, increasing):
    """q > 0 with ln G(q) = target; func(q) -> (ln G, d lnG/d ln q, d2 lnG/d(ln q)^2)."""
    lo, hi = 0.0, math.inf
    g_old = math.inf
    for _ in range(400):
        lng, r, r2 = func(q)
        g = lng - target
        if g == 0.0:
            return q
        if (g > 0.0) == increasing:
            hi = q
        else:
            lo = q
        qn = None
        if math.isfinite(g) and math.isfinite(r) and r != 0.0 and abs(g) <= 0.5 * g_old:
            dw = -g / r                                  # Newton in ln q
            damp = 0.5 * dw * (r2 / r) if math.isfinite(r2) else 0.0
            if damp > -0.5:
                dw = dw / (1.0 + damp)                   # Halley
            if abs(dw) <= 1e-10:
                return q * math.exp(dw)
            if abs(dw) <= 50.0:
                qn = q * math.exp(dw)
                if not lo < qn < hi:
                    qn = None
        g_old = abs(g)
        if qn is None:                                   # bisect / expand
            g_old = math.inf
            if hi == math.inf:
                qn = min(q * 1e4, _HUGE) if q < _HUGE else math.inf
            elif lo == 0.0:
                qn = q * 1e-4 if q > 1e-300 else 0.0
            else:
                qn = math.sqrt(lo) * math.sqrt(hi)
            if qn == math.inf or qn == 0.0 or qn == lo or qn == hi:
                return qn if qn in (math.inf, 0.0) else q
        q = qn
    return q


# ---------------------------------------------------------------- normal

_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
      1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00)
_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
      6.680131188771972e+01, -1.328068155288572e+01)
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
      -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
      3.754408661907416e+00)


def _normal_lower(p):
    """Phi^-1(p) for 0 < p <= 1/2."""
    if p == 0.5:
        return 0.0
    if p >= 0.02425:
        q = p - 0.5
        r = q * q
        x = ((((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * q
             / (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0))
    else:
        q = math.sqrt(-2.0 * math.log(p))
        x = ((((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5])
             / ((((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0))
    for _ in range(3):
        if p > 0.25:
            e = 0.5 * math.erf(x * _SQRT1_2) - (p - 0.5)
        else:
            e = 0.5 * math.erfc(-x * _SQRT1_2) - p
        h = math.exp(0.25 * x * x)
        u = e * h * h * _SQRT_2PI
        dx = u / (1.0 + 0.5 * x * u)
        x -= dx
        if abs(dx) <= 1e-14 * abs(x):
            break
    return x


def normal_quantile(p):
    """Phi^-1(p), the standard normal quantile (scipy.special.ndtri)."""
    p = _probability(p)
    if p > 0.5:
        return -_normal_lower(1.0 - p)
    return _normal_lower(p)


# ---------------------------------------------------------------- gamma / chi-square

def _gamma_inverse(a, lower, upper):
    """x with P(a, x) = lower, Q(a, x) = upper (lower + upper = 1)."""
    use_lower = lower <= upper
    p = lower if use_lower else upper
    # initial guess (Numerical Recipes 3rd ed., invgammp)
    if a > 1.0:
        z = -_normal_lower(p) if use_lower else _normal_lower(p)   # upper-tail z of lower
        base = 1.0 - 1.0 / (9.0 * a) - z / (3.0 * math.sqrt(a))
        x = a * base ** 3 if base > 0 else 0.0
        if x < 1e-3 * a:
            x = math.exp((math.log(p) + math.lgamma(a + 1.0)) / a) if use_lower else 1e-3 * a
    else:
        t = 1.0 - a * (0.253 + a * 0.12)
        if use_lower and lower < t:
            x = (lower / t) ** (1.0 / a)
        elif use_lower:
            x = 1.0 - math.log1p(-(lower - t) / (1.0 - t))
        else:
            x = (lower / t) ** (1.0 / a) if upper > 1.0 - t else 1.0 - math.log(upper / (1.0 - t))
    if not x > 0.0:
        x = 5e-324
    x = min(x, _HUGE)

    def func(x):
        lnp, lnq, lnpre = _gamma_log(a, x)
        lng = lnp if use_lower else lnq
        r = math.exp(lnpre - lng)
        if not use_lower:
            r = -r
        return lng, r, r * (a - x - r)

    return _solve(func, x, math.log(p), use_lower)


def chi2_isf(k, alpha):
    """x with P(chi2_k >= x) = alpha (scipy.special.chdtri)."""
    k = _dof(k, "k")
    alpha = _probability(alpha, "alpha")
    return 2.0 * _gamma_inverse(0.5 * k, 1.0 - alpha, alpha)


def chi2_sf(nu, x):
    """P(chi2_nu >= x) (scipy.special.chdtrc)."""
    nu = _dof(nu, "nu")
    x = float(x)
    if x != x:
        return math.nan
    if x <= 0.0:
        return 1.0
    if x == math.inf:
        return 0.0
    return math.exp(_gamma_log(0.5 * nu, 0.5 * x)[1])


# ---------------------------------------------------------------- F and t

def _f_inverse(d1, d2, lower, upper, power):
    """q with F_{d1,d2}(q**power) = lower (upper = 1 - lower)."""
    a, b = 0.5 * d1, 0.5 * d2
    use_lower = lower <= upper
    p = lower if use_lower else upper
    ratio = d1 / d2

    def xy(q):
        if power == 2:
            if q < 1e150:
                f = q * q
            else:
                r = math.sqrt(d2) / q
                rho = r * r * (1.0 / d1)
                return 1.0 / (1.0 + rho), rho / (1.0 + rho)
        else:
            f = q
        s = f * ratio
        if s <= 1.0:
            return s / (1.0 + s), 1.0 / (1.0 + s)
        rho = (d2 / d1) / f
        return 1.0 / (1.0 + rho), rho / (1.0 + rho)

    def func(q):
        x, y = xy(q)
        lni, lnj, lnpre = _beta_log(a, b, x, y)
        lng = lni if use_lower else lnj
        r = math.exp(lnpre - lng)
        if not use_lower:
            r = -r
        return lng, power * r, power * power * r * (a * y - b * x - r)

    # initial guess: the incomplete beta inverse of NR3 (invbetai), as f
    pl = lower
    if a >= 1.0 and b >= 1.0:
        z = _normal_lower(p)
        z = -z if use_lower else z   # NR's x = -Phi^-1(lower)
        al = (z * z - 3.0) / 6.0
        h = 2.0 / (1.0 / (2.0 * a - 1.0) + 1.0 / (2.0 * b - 1.0))
        w = z * math.sqrt(al + h) / h - (1.0 / (2.0 * b - 1.0) - 1.0 / (2.0 * a - 1.0)) * (
            al + 5.0 / 6.0 - 2.0 / (3.0 * h))
        f = math.exp(max(-700.0, min(700.0, -2.0 * w)))
    else:
        lna, lnb = math.log(a / (a + b)), math.log(b / (a + b))
        t = math.exp(a * lna) / a
        u = math.exp(b * lnb) / b
        w = t + u
        if use_lower and pl < t / w:
            x = (a * w * pl) ** (1.0 / a)
            f = (b / a) * x / (1.0 - x) if x < 1.0 else 1.0
        else:
            y = (b * w * upper) ** (1.0 / b) if not use_lower or pl >= t / w else 0.5
            f = (b / a) * (1.0 - y) / y if 0.0 < y < 1.0 else 1.0
    if not 0.0 < f < math.inf:
        f = 1.0
    q = math.sqrt(f) if power == 2 else f
    return _solve(func, q, math.log(p), use_lower)


def f_quantile(d1, d2, p):
    """f with P(F_{d1,d2} <= f) = p (scipy.special.fdtri)."""
    d1 = _dof(d1, "d1")
    d2 = _dof(d2, "d2")
    p = _probability(p)
    return _f_inverse(d1, d2, p, 1.0 - p, 1)


def t_quantile(nu, p):
    """t with P(T_nu <= t) = p (scipy.special.stdtrit); nu may be inf."""
    nu = _dof(nu, "nu", allow_inf=True)
    p = _probability(p)
    if p == 0.5:
        return 0.0
    if nu > _LIMIT_DOF:
        return normal_quantile(p)
    s = p if p < 0.5 else 1.0 - p
    t = _f_inverse(1.0, nu, 1.0 - 2.0 * s, 2.0 * s, 2)
    return -t if p < 0.5 else t
