"""Control inputs u(t) from sampled data.

:class:`SampledControl` is built from one ``(values, sample_time)`` pair per
control: sample ``i`` of a control belongs to ``t = i * sample_time``.
Between samples the control is interpolated linearly; before the first and
after the last sample it is held constant at that sample (no extrapolation).
Each control may have its own sample time and length.

Called on times t of shape (N,) it returns u of shape (n_controls, N), the
layout models receive.  The interpolant has kinks at the samples, which the
integrator does not step across: it ends steps at :attr:`breakpoints`.
"""

from __future__ import annotations

import numpy as np


class SampledControl:
    """Piecewise linear control inputs from equidistant samples."""

    def __init__(self, samples):
        self._grids = []
        self._values = []
        for index, (values, sample_time) in enumerate(samples):
            values = np.asarray(values, dtype=float)
            if values.ndim != 1 or values.size == 0:
                raise ValueError(f"control {index}: values must be a non-empty 1-D array")
            if not sample_time > 0:
                raise ValueError(f"control {index}: sample_time must be positive, got {sample_time}")
            self._grids.append(np.arange(values.size) * float(sample_time))
            self._values.append(values)

    @property
    def breakpoints(self) -> np.ndarray:
        """Sorted sample times of all controls, where u has kinks; the
        integrator ends steps there so the error control sees smooth pieces."""
        return np.unique(np.concatenate(self._grids)) if self._grids else np.zeros(0)

    @property
    def n_controls(self) -> int:
        return len(self._values)

    def __call__(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty((len(self._values), t.shape[0]))
        for i, (grid, values) in enumerate(zip(self._grids, self._values)):
            # np.interp holds the end values constant outside the grid
            out[i] = np.interp(t, grid, values)
        return out
