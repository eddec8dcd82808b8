r"""The distribution functions the statistics need, in pure Python with only
:mod:`math` (no numpy, no scipy: importing ``scipy.special`` costs ~160 ms,
more than a small fit).  All arguments are real scalars; degrees of freedom
need not be integers.

Building blocks
===============

Regularized incomplete gamma :math:`P(a,x) = \gamma(a,x)/\Gamma(a)`,
:math:`Q = 1 - P` (chi-square: :math:`P(\chi^2_\nu \le x) = P(\nu/2, x/2)`).
Everything is evaluated as a logarithm, so nothing underflows before the
final ``exp``; whichever of :math:`P`, :math:`Q` is computed directly, the
other is :math:`\ln(1 - e^{\ln(\cdot)})` (``log1p``/``expm1``), which is
accurate because the direct one is never close to 1.

* Prefactor :math:`\ln(x^a e^{-x}/\Gamma(a))`: for :math:`a < 10`
  :math:`a\ln x - x - \ln\Gamma(a)` (``math.lgamma``); for :math:`a \ge 10`
  :math:`a\,\varphi(t) + \tfrac12\ln\frac{a}{2\pi} - s(a)`, where
  :math:`t = (x-a)/a` (:math:`x-a` is exact near the peak),
  :math:`\varphi(t) = \ln(1+t) - t` is summed as
  :math:`-tr + 2r^3(\tfrac13 + \tfrac{r^2}5 + \dots)`, :math:`r = t/(2+t)`, for
  :math:`-\tfrac12 \le t \le 1`, and :math:`s(a) = \ln\Gamma(a) -
  (a-\tfrac12)\ln a + a - \ln\sqrt{2\pi}` is Stirling's series
  :math:`\sum_{k=1}^{8} B_{2k}/(2k(2k-1)a^{2k-1})`.  Without this the
  cancellation in :math:`a\ln x - x - \ln\Gamma(a)` (each term ~1e8 for
  :math:`\nu = 10^7`) would cost 8 digits.
* :math:`x < a+1`: the series
  :math:`P = \frac{x^a e^{-x}}{\Gamma(a+1)} \sum_{n\ge0} \frac{x^n}{(a+1)\cdots(a+n)}`.
* :math:`x \ge a+1`: Legendre's continued fraction
  :math:`Q = \frac{x^a e^{-x}}{\Gamma(a)}\cdot\frac{1}{x+1-a-}
  \frac{1\cdot(1-a)}{x+3-a-}\frac{2(2-a)}{x+5-a-}\cdots` by the modified
  Lentz method.
* :math:`a \ge 100` and :math:`|x-a| \le 0.3a` (where the two above need
  :math:`O(\sqrt a)` terms): Temme's uniform expansion (DLMF 8.12.8-10),
  :math:`Q = \tfrac12\operatorname{erfc}(\eta\sqrt{a/2}) + R`,
  :math:`R = \frac{e^{-a\eta^2/2}}{\sqrt{2\pi a}}\sum_{k\ge0} c_k(\eta)a^{-k}`,
  :math:`\eta = \operatorname{sign}(x-a)\sqrt{-2\varphi(t)}`, with the Taylor
  coefficients of :math:`c_0,\dots,c_9` (derived exactly from
  :math:`c_0 = 1/t - 1/\eta`, :math:`c_k = \eta^{-1}c_{k-1}' + (-1)^k g_k/t`,
  :math:`g_k` the Stirling coefficients of :math:`\Gamma^*`).  The small side
  is formed as :math:`e^{-a\eta^2/2}\,[\tfrac12\operatorname{erfcx}(z) \pm
  \sum/\sqrt{2\pi a}]` with :math:`a\eta^2/2 = -a\varphi(t)` taken exactly
  (``erfcx`` = :math:`e^{z^2}\operatorname{erfc} z`, with an exact product for
  :math:`z^2`), so the rounding of :math:`z` costs nothing in the far tail.

Regularized incomplete beta :math:`I_x(a,b)` (F:
:math:`P(F_{d_1,d_2} \le f) = I_x(d_1/2, d_2/2)`,
:math:`x = d_1f/(d_1f+d_2)`; Student t: :math:`P(|T_\nu| \le t) =
I_{t^2/(\nu+t^2)}(1/2, \nu/2)`), always with :math:`y = 1-x` passed
separately (computed from :math:`f` or :math:`t` without subtracting), so
that neither tail loses digits.

* Prefactor :math:`\ln(x^a y^b/B(a,b))` from Stirling's form of the three
  gamma functions:
  :math:`a\ln\frac{xc}{a} + b\ln\frac{yc}{b} + s(c) - s(a) - s(b) +
  \tfrac12\ln\frac{ab}{2\pi c}`, :math:`c = a+b`, with
  :math:`\frac{xc}{a} - 1 = x\frac ba - y` and :math:`\frac{yc}{b} - 1 =
  y\frac ab - x` fed to ``log1p``: no large terms cancel even for
  :math:`a` or :math:`b` ~ 1e7 (plain ``lgamma`` would lose 8 digits there).
* The continued fraction of DiDonato and Morris (BFRAC, as Boost's
  ``ibeta_fraction2``): :math:`I_x(a,b) = \text{prefactor} /
  (\beta_0 + \frac{\alpha_1}{\beta_1+}\frac{\alpha_2}{\beta_2+}\cdots)`,
  :math:`\alpha_m = \frac{(a+m-1)(a+b+m-1)m(b-m)x^2}{(a+2m-1)^2}`,
  :math:`\beta_m = m + \frac{m(b-m)x}{a+2m-1} +
  \frac{(a+m)(ay - bx + 1 + m(1+y))}{a+2m+1}` (modified Lentz), applied to
  :math:`I_x(a,b)` when :math:`(a+1)y \ge (b+1)x` and to
  :math:`I_y(b,a) = 1 - I_x(a,b)` otherwise, i.e. always below the mean,
  where it converges in a few dozen terms even for huge :math:`a, b`.

Functions
=========

* :func:`normal_quantile` :math:`\Phi^{-1}(p)`: Acklam's rational start
  (relative error 1.2e-9), then Halley steps on
  :math:`\Phi(x) - p = \tfrac12\operatorname{erfc}(-x/\sqrt2) - p`
  (:math:`\tfrac12\operatorname{erf}(x/\sqrt2) - (p - \tfrac12)` above
  :math:`p = 1/4`, where :math:`p - \tfrac12` is exact); :math:`p > 1/2` by
  symmetry with the exact :math:`1-p`; below :math:`p = 10^{-300}`, where
  :math:`\Phi` is subnormal, Newton steps on :math:`\ln\Phi(x) =
  \ln(\tfrac12\operatorname{erfcx}(z)) - z^2`, :math:`z = -x/\sqrt2`.  Within
  about 1 ulp on all of (0, 1), down to 5e-324.
* :func:`chi2_sf` :math:`Q(\nu/2, x/2)`; :func:`chi2_isf` its inverse.
* :func:`f_quantile` and :func:`t_quantile`: inverses of :math:`I_x`; the t
  quantile solves :math:`P(|T| > t) = 2\min(p, 1-p)` (or its complement
  :math:`1 - 2\min(p,1-p)` when that is the smaller, both exact in double)
  for :math:`t` directly, so :math:`t_\nu(1-\alpha/2)^2 =
  F^{-1}_{1,\nu}(1-\alpha)` holds to rounding.

Inversion: the target :math:`G(q) = p` is solved for the *smaller* of the two
tail probabilities (exactly representable in double as given), as
:math:`g(w) = \ln G(e^w) - \ln p = 0` in :math:`w = \ln q`.  Power-law tails
are straight lines there and exponential ones nearly so; both derivatives
are closed form (:math:`d\ln G/dw = \pm\text{prefactor}/G`, and
:math:`d\,\text{prefactor}/dw` is :math:`a - x` resp. :math:`ay - bx`
times it), so the steps are Halley's.  A bracket is kept from the signs of
:math:`g`; a step that would leave it, is longer than 50 in :math:`w` where
:math:`g` is not nearly linear, or follows a step that failed to halve
:math:`|g|`, is replaced by bisection (geometric mean of the bracket, or
expansion by 1e4 while one side is open), so the iteration always converges;
it stops when the Halley step is below 1e-10 (the next error being of its
cube).  A quantile beyond the double range is returned as ``inf`` (or 0.0):
:math:`x`, :math:`y` and their logarithms are formed from :math:`\ln q`
where :math:`q` or :math:`q^2` would over- or underflow, so :math:`G` stays
exact out to the limits.  The starts are Wilson-Hilferty (chi-square), the
Numerical Recipes beta guess (F) and Cornish-Fisher capped by the power tail
(t); typically 2-4 evaluations, 5-50 us per call.  Extreme degrees of freedom
take limits that are exact in double: :math:`t_\nu \to \Phi^{-1}` for
:math:`\nu > 10^{20}` (difference :math:`\sim z^3/(4\nu)`),
:math:`F_{d_1,d_2} \to \chi^2_{d_1}/d_1` for :math:`d_2 > 10^{100}` (the
mirror image for :math:`d_1`, a log-normal when both are large).

Accuracy, measured against mpmath (tests/test_distributions.py compares with
scipy.special and settles disagreements with mpmath): the quantiles are
within a few 1e-14 (relative) of the exact quantile of the double arguments
on the grids of the tests, and within 3e-13 even for probabilities down to
1e-300 and quantiles up to 1e300 -- the error there is that of
:math:`\ln G`, about :math:`|\ln p|\cdot 10^{-16}` divided by the slope
:math:`|d\ln G/d\ln q|`.  :func:`normal_quantile` is within 1.2 eps
(scipy's ``ndtri``: 3 eps).  :func:`chi2_sf` is within about
:math:`(|\ln Q| + 30)\cdot 4\cdot10^{-16}` relative (the conditioning of
``exp``), i.e. 1e-14 for ordinary values and 3e-13 at 1e-300.
scipy.special is itself off by up to 1e-11 (``fdtri``, ``chdtrc``), 1e-5
(``chdtri`` for :math:`k \sim 10^7`, :math:`\alpha \to 1`) and caps
``stdtrit`` near 1e153.  Invalid arguments (probabilities outside (0, 1),
degrees of freedom that are not positive, NaN) raise :class:`ValueError`.
"""

from __future__ import annotations

import math

_EPS = 2.220446049250313e-16
_TINY = 1e-300
_HUGE = 1.7976931348623157e308
_LN_SQRT_2PI = 0.9189385332046727418
_SQRT_2PI = 2.5066282746310005024
_SQRT_PI = 1.7724538509055160273
_SQRT1_2 = 0.70710678118654752440
_MAX_ITER = 1_000_000
_LIMIT_T = 1e20          # t -> normal beyond
_LIMIT_F = 1e100         # F -> chi-square limits beyond
_TEMME_A = 100.0         # Temme's expansion for a >= this ...
_TEMME_T = 0.3           # ... and |x - a| <= _TEMME_T * a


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


def _erfcx(z):
    """e^(z^2) erfc(z) for z >= 0, insensitive to the rounding of z."""
    if z < 0.5:
        return math.exp(z * z) * math.erfc(z)
    if z < 26.0:
        c = 134217729.0 * z                  # Dekker: z*z = sq + err exactly
        hi = c - (c - z)
        lo = z - hi
        sq = z * z
        err = ((hi * hi - sq) + 2.0 * hi * lo) + lo * lo
        return math.erfc(z) * math.exp(sq) * (1.0 + err)
    w = 0.5 / (z * z)                        # asymptotic series, < 10 terms here
    term = total = 1.0
    k = 1.0
    while abs(term) > 1e-17:
        term *= -k * w
        total += term
        k += 2.0
    return total / (z * _SQRT_PI)


# Taylor coefficients in eta of Temme's c_0 ... c_9 (DLMF 8.12.9-10); derived in
# exact rational arithmetic from the recurrence of the module docstring (they
# agree with the table of Cephes' igam.c).
_TEMME = (
    (-0.3333333333333333, 0.08333333333333333, -0.014814814814814815,
     0.0011574074074074073, 0.0003527336860670194, -0.0001787551440329218,
     3.919263178522438e-05, -2.185448510679992e-06, -1.85406221071516e-06,
     8.296711340953087e-07, -1.7665952736826078e-07, 6.707853543401498e-09,
     1.0261809784240309e-08, -4.382036018453353e-09, 9.14769958223679e-10,
     -2.5514193994946248e-11, -5.830772132550426e-11, 2.4361948020667415e-11,
     -5.0276692801141755e-12, 1.1004392031956135e-13, 3.371763262400985e-13,
     -1.392388722418162e-13),
    (-0.001851851851851852, -0.003472222222222222, 0.0026455026455026454,
     -0.0009902263374485596, 0.00020576131687242798, -4.018775720164609e-07,
     -1.8098550334489977e-05, 7.64916091608111e-06, -1.6120900894563446e-06,
     4.647127802807434e-09, 1.378633446915721e-07, -5.752545603517705e-08,
     1.1951628599778148e-08, -1.7543241719747647e-11, -1.0091543710600413e-09,
     4.162792991842583e-10, -8.56390702649298e-11, 6.067215101604758e-14,
     7.1624989648114856e-12, -2.933186643771437e-12),
    (0.004133597883597883, -0.0026813271604938273, 0.0007716049382716049,
     2.0093878600823047e-06, -0.0001073665322636516, 5.2923448829120125e-05,
     -1.2760635188618728e-05, 3.423578734096138e-08, 1.3721957309062934e-06,
     -6.298992138380055e-07, 1.4280614206064242e-07, -2.0477098421990866e-10,
     -1.409252991086752e-08, 6.228974084922022e-09, -1.3670488396617114e-09,
     9.428356159014678e-13, 1.2872252400089318e-10, -5.5645956134363323e-11),
    (0.0006494341563786008, 0.00022947209362139917, -0.0004691894943952557,
     0.00026772063206283885, -7.561801671883977e-05, -2.396505113867297e-07,
     1.1082654115347302e-05, -5.6749528269915965e-06, 1.4230900732435883e-06,
     -2.7861080291528143e-11, -1.6958404091930278e-07, 8.099464905388083e-08,
     -1.9111168485973655e-08, 2.3928620439808118e-12, 2.0620131815488797e-09,
     -9.460496661855133e-10),
    (-0.0008618882909167117, 0.0007840392217200666, -0.0002990724803031902,
     -1.4638452578843418e-06, 6.641498215465122e-05, -3.968365047179435e-05,
     1.1375726970678419e-05, 2.507497226237533e-10, -1.6954149536558305e-06,
     8.907507532205309e-07, -2.292934834000805e-07, 2.956794137544049e-11,
     2.8865829742708783e-08, -1.4189739437803219e-08),
    (-0.00033679855336635813, -6.972813758365857e-05, 0.0002772753244959392,
     -0.00019932570516188847, 6.797780477937208e-05, 1.419062920643967e-07,
     -1.3594048189768693e-05, 8.018470256334202e-06, -2.291481176508095e-06,
     -3.252473551298454e-10, 3.4652846491085265e-07, -1.8447187191171344e-07),
    (0.0005313079364639922, -0.0005921664373536939, 0.0002708782096718045,
     7.902353232660328e-07, -8.153969367561969e-05, 5.61168275310625e-05,
     -1.8329116582843375e-05, -3.0796134506033047e-09, 3.465155368803609e-06,
     -2.0291327396058603e-06),
    (0.00034436760689237765, 5.171790908260592e-05, -0.00033493161081142234,
     0.0002812695154763237, -0.00010976582244684731, -1.2741009095484485e-07,
     2.7744451511563645e-05, -1.8263488805711332e-05),
    (-0.0006526239185953094, 0.0008394987206720873, -0.000438297098541721,
     -6.969091458420552e-07, 0.00016644846642067547, -0.00012783517679769218),
    (-0.0005967612901927463, -7.204895416020011e-05, 0.0006782308837667328,
     -0.0006401475260262758),
)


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


def _gamma_temme_log(a, x):
    """(ln P, ln Q) by Temme's uniform expansion (a large, x near a)."""
    t = (x - a) / a
    phi = _log1pmx(t)                        # -eta^2 / 2
    eta = math.copysign(math.sqrt(-2.0 * phi), t)
    total, power, inv_a = 0.0, 1.0, 1.0 / a
    for row in _TEMME:
        c = 0.0
        for d in reversed(row):
            c = c * eta + d
        total += c * power
        power *= inv_a
        if power < 1e-15:
            break
    half = 0.5 * _erfcx(abs(eta) * math.sqrt(0.5 * a))
    r = total / math.sqrt(2.0 * math.pi * a)
    if t >= 0.0:
        lnq = math.log(half + r) + a * phi
        return _log1mexp(lnq), lnq
    lnp = math.log(half - r) + a * phi
    return lnp, _log1mexp(lnp)


def _gamma_log(a, x):
    """(ln P(a, x), ln Q(a, x), ln prefix) for a > 0, 0 < x < inf."""
    lnpre = _gamma_log_prefix(a, x)
    if a >= _TEMME_A and abs(x - a) <= _TEMME_T * a:
        lnp, lnq = _gamma_temme_log(a, x)
        return lnp, lnq, lnpre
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
    # Q = prefix / (x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...))), modified Lentz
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

def _beta_log_prefix(a, b, x, y, lnx, lny):
    """ln(x^a y^b / B(a, b)); y = 1 - x and the logarithms are given separately
    (accurately, even where x or y underflows)."""
    c = a + b
    u = x * (b / a) - y            # x c / a - 1
    la = a * (math.log1p(u) if -0.5 < u < 1.0 else lnx + math.log1p(b / a))
    v = y * (a / b) - x            # y c / b - 1
    lb = b * (math.log1p(v) if -0.5 < v < 1.0 else lny + math.log1p(a / b))
    return (la + lb + _stirlerr(c) - _stirlerr(a) - _stirlerr(b)
            + 0.5 * (math.log(a) + math.log(b / c)) - _LN_SQRT_2PI)


def _beta_fraction(a, b, x, y):
    """Continued fraction F with I_x(a, b) = prefix / F (DiDonato & Morris
    BFRAC, as Boost's ibeta_fraction2); converges fast for x below the mean.
    Products are ordered so that nothing overflows for a, b up to ~1e150."""
    s = a * y - b * x + 1.0
    f = a / (a + 1.0) * s
    if f == 0.0:
        f = _TINY
    C, D = f, 0.0
    cx = (a + b) * x
    for m in range(1, _MAX_ITER):
        am1 = a + 2 * m - 1.0
        an = ((a + m - 1.0) / am1) * ((cx + (m - 1.0) * x) / am1) * m * ((b - m) * x)
        bn = m + m * ((b - m) * x) / am1 + (a + m) / (am1 + 2.0) * (s + m * (1.0 + y))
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


def _beta_log(a, b, x, y, lnx, lny):
    """(ln I_x(a, b), ln I_y(b, a) = ln(1 - I_x(a, b)), ln prefix)."""
    if lnx == -math.inf:
        return -math.inf, 0.0, -math.inf
    if lny == -math.inf:
        return 0.0, -math.inf, -math.inf
    lnpre = _beta_log_prefix(a, b, x, y, lnx, lny)
    if (a + 1.0) * y >= (b + 1.0) * x:
        lni = lnpre - math.log(_beta_fraction(a, b, x, y))
        return lni, _log1mexp(lni), lnpre
    lnj = lnpre - math.log(_beta_fraction(b, a, y, x))
    return _log1mexp(lnj), lnj, lnpre


# ---------------------------------------------------------------- root finding

def _solve(func, q, target, increasing):
    """q > 0 with ln G(q) = target; func(q) -> (ln G, d lnG/d ln q, d2 lnG/d(ln q)^2).
    Halley in ln q inside a bracket, bisection (geometric) as the safeguard."""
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
            if abs(dw) <= 1e-10:                         # next error ~ dw^3
                return q * math.exp(dw)
            if abs(dw) <= 50.0 or abs(damp) < 0.1:       # long steps only where ~linear
                h = math.exp(0.5 * max(-1400.0, min(1400.0, dw)))
                qn = q * h * h
                if qn == math.inf:
                    qn = _HUGE
                elif qn == 0.0:
                    qn = 5e-324
                if not lo < qn < hi:
                    qn = None
        g_old = abs(g)
        if qn is None:                                   # bisect / expand
            g_old = math.inf
            if hi == math.inf:
                qn = min(q * 1e4, _HUGE) if q < _HUGE else math.inf
            elif lo == 0.0:
                qn = q * 1e-4 if q > 1e-320 else 0.0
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
    if p < 1e-300:
        # Phi(x) is (nearly) subnormal: Newton on ln Phi(x) = ln(erfcx(z)/2) - z^2,
        # z = -x/sqrt 2, whose derivative is 2/(sqrt(2 pi) erfcx(z)).
        lnp = math.log(p)
        for _ in range(4):
            z = -x * _SQRT1_2
            ex = _erfcx(z)
            dx = (math.log(0.5 * ex) - z * z - lnp) * ex * (0.5 * _SQRT_2PI)
            x -= dx
            if abs(dx) <= 1e-15 * abs(x):
                break
        return x
    for _ in range(3):
        if p > 0.25:
            e = 0.5 * math.erf(x * _SQRT1_2) - (p - 0.5)
        else:
            e = 0.5 * math.erfc(-x * _SQRT1_2) - p
        h = math.exp(0.25 * x * x)                       # e^(x^2/2) = h*h, no overflow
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
    """P(chi2_nu >= x) (scipy.special.chdtrc); NaN for NaN x."""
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

def _f_inverse(d1, d2, lower, upper, power, q=None):
    """q with F_{d1,d2}(q**power) = lower (upper = 1 - lower); power 2 is the
    t quantile (d1 = 1), solved for t itself.  ``q`` is a start, if known."""
    a, b = 0.5 * d1, 0.5 * d2
    use_lower = lower <= upper
    p = lower if use_lower else upper
    ratio = d1 / d2

    ln_ratio = math.log(d1) - math.log(d2)

    def xy(q):
        """x = d1 f/(d1 f + d2), y = 1 - x and their logarithms, f = q**power,
        without forming f where it would over- or underflow."""
        lnf = power * math.log(q)
        if power == 1 or 1e-150 < q < 1e150:
            f = q * q if power == 2 else q
            s = f * ratio
            if s <= 1.0:
                lns = math.log(s) if s > 1e-300 else lnf + ln_ratio
                l1 = math.log1p(s)
                return s / (1.0 + s), 1.0 / (1.0 + s), lns - l1, -l1
            rho = (d2 / d1) / f
        elif q <= 1e-150:                                # t only: s = t^2 / nu tiny
            r = q / math.sqrt(d2)
            s = r * r
            return s / (1.0 + s), 1.0 / (1.0 + s), lnf + ln_ratio - math.log1p(s), -math.log1p(s)
        else:                                            # t only: t^2 would overflow
            r = math.sqrt(d2) / q
            rho = r * r
        lnr = math.log(rho) if rho > 1e-300 else -lnf - ln_ratio
        l1 = math.log1p(rho)
        return 1.0 / (1.0 + rho), rho / (1.0 + rho), -l1, lnr - l1

    def func(q):
        x, y, lnx, lny = xy(q)
        lni, lnj, lnpre = _beta_log(a, b, x, y, lnx, lny)
        lng = lni if use_lower else lnj
        r = math.exp(lnpre - lng)
        if not use_lower:
            r = -r
        return lng, power * r, power * power * r * (a * y - b * x - r)

    if q is None:
        # initial guess: the incomplete beta inverse of NR3 (invbetai), as f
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
            if use_lower and lower < t / w:
                x = (a * w * lower) ** (1.0 / a)
                f = (b / a) * x / (1.0 - x) if x < 1.0 else 1.0
            else:
                y = (b * w * upper) ** (1.0 / b)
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
    upper = 1.0 - p
    if d1 > _LIMIT_F or d2 > _LIMIT_F:
        if d1 > _LIMIT_F and d2 > _LIMIT_F:             # log-normal, O(1/d) exact
            z = normal_quantile(p)
            return math.exp(z * math.sqrt(2.0 / d1 + 2.0 / d2))
        if d2 > _LIMIT_F:                               # chi2_d1 / d1
            return 2.0 * _gamma_inverse(0.5 * d1, p, upper) / d1
        return d2 / (2.0 * _gamma_inverse(0.5 * d2, upper, p))   # d2 / chi2_d2
    return _f_inverse(d1, d2, p, upper, 1)


def _t_start(nu, s):
    """Start for the t quantile with upper tail s <= 1/2: Cornish-Fisher in
    1/nu, capped by the power tail sqrt(nu) (s nu B(nu/2, 1/2))^(-1/nu),
    which is above the quantile."""
    z = -_normal_lower(s)
    z2 = z * z
    t = z + (z * (z2 + 1.0) / 4.0
             + (z * (3.0 + z2 * (16.0 + 5.0 * z2)) / 96.0
                + z * (-15.0 + z2 * (17.0 + z2 * (19.0 + 3.0 * z2))) / (384.0 * nu)) / nu) / nu
    lnb = math.lgamma(0.5 * nu) + 0.5723649429247001 - math.lgamma(0.5 * nu + 0.5)
    ln_tail = 0.5 * math.log(nu) - (math.log(s) + math.log(nu) + lnb) / nu
    if ln_tail < 700.0:
        t = min(t, math.exp(ln_tail)) if t > 0.0 else math.exp(ln_tail)
    return t if 0.0 < t < math.inf else 1.0


def t_quantile(nu, p):
    """t with P(T_nu <= t) = p (scipy.special.stdtrit); nu may be inf."""
    nu = _dof(nu, "nu", allow_inf=True)
    p = _probability(p)
    if p == 0.5:
        return 0.0
    if nu > _LIMIT_T:
        return normal_quantile(p)
    s = p if p < 0.5 else 1.0 - p                       # exact
    t = _f_inverse(1.0, nu, 1.0 - 2.0 * s, 2.0 * s, 2, _t_start(nu, s))
    return -t if p < 0.5 else t
