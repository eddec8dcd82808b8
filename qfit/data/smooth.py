r"""Gaussian smoothing of a sampled series with missing samples.

The project option ``smooth = y`` (thesis, Tables A.5/A.6: "smoothen the
trajectory by applying a Gaussian filter") applies a discrete Gaussian filter
in *sample* units (data files carry no times, and the kernel must not change
when only ``sampletime`` changes).

Kernel
------
.. math::

    g_k = \exp\!\left(-\frac{k^2}{2\sigma^2}\right) \Big/
          \sum_{|j| \le r} \exp\!\left(-\frac{j^2}{2\sigma^2}\right),
    \qquad |k| \le r = \lfloor 4\sigma + 1/2 \rfloor

with :data:`SIGMA` = 2 samples and :data:`TRUNCATE` = 4 (so r = 8, a
17-tap kernel; the truncated tail weight is below 1e-4).

Why sigma = 2 samples: the filter's gain at frequency f (cycles per sample) is
:math:`\exp(-2\pi^2\sigma^2 f^2)`; with sigma = 2 it passes signals with a
period longer than about 15 samples (-3 dB at f = 0.066), suppresses the
sample-to-sample noise band (gain < 1e-8 at the Nyquist frequency) and reduces
white-noise standard deviation by a factor of 2.7 (:math:`\sqrt{2\sqrt\pi\sigma}`),
while shifting nothing in time (the kernel is symmetric) and blurring a step
over only a few samples.  Measured series are densely sampled relative to the
dynamics being fitted, so this removes noise without biasing the fit.

Missing samples (normalized convolution)
----------------------------------------
With weights :math:`w_i = 1` for a finite :math:`y_i` and :math:`w_i = 0` for
a missing one (NaN, treated as 0 in the numerator),

.. math::

    \tilde y_i = \frac{\sum_k g_k\, w_{i-k}\, y_{i-k}}{\sum_k g_k\, w_{i-k}}
    \quad\text{if } w_i = 1, \qquad \tilde y_i = \text{NaN if } w_i = 0 .

Samples outside the series count as missing (:math:`w = 0`), so the kernel is
renormalised at both ends instead of padding with invented values.  A constant
series therefore stays constant everywhere, a NaN never spreads to its
neighbours, and a sample with no finite neighbour within the kernel keeps its
own value.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SIGMA", "TRUNCATE", "gaussian_kernel", "gaussian_smooth"]

SIGMA = 2.0
"""Default kernel standard deviation, in samples."""

TRUNCATE = 4.0
"""The kernel is cut off at ``TRUNCATE * sigma`` samples."""


def gaussian_kernel(sigma: float = SIGMA, truncate: float = TRUNCATE) -> np.ndarray:
    """The normalised kernel g_{-r..r} (the formula in the module docstring)."""
    radius = int(truncate * sigma + 0.5)
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    return g / g.sum()


def gaussian_smooth(values, sigma: float = SIGMA,
                    truncate: float = TRUNCATE) -> np.ndarray:
    """Smooth ``values`` by normalized Gaussian convolution (see module doc).

    Returns a new float64 array; NaN samples stay NaN and do not spread.
    """
    y = np.asarray(values, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError("gaussian_smooth expects a 1-D array")
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma!r}")
    if y.size == 0:
        return y.copy()
    from scipy.ndimage import gaussian_filter1d  # lazy: scipy is slow to import

    missing = np.isnan(y)
    weights = (~missing).astype(np.float64)
    filled = np.where(missing, 0.0, y)
    num = gaussian_filter1d(filled, sigma, mode="constant", cval=0.0,
                            truncate=truncate)
    den = gaussian_filter1d(weights, sigma, mode="constant", cval=0.0,
                            truncate=truncate)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[missing] = np.nan
    return out
