"""Control inputs u(t) from sampled data.

:class:`SampledControl` is built from one ``(values, sample_time)`` pair per
control: sample ``i`` of a control belongs to ``t = i * sample_time``; or,
with :meth:`SampledControl.from_times`, from each control's own sample times.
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
    """Piecewise linear control inputs from samples."""

    def __init__(self, samples):
        """``samples``: one ``(values, sample_time)`` pair per control."""
        timed = []
        for index, (values, sample_time) in enumerate(samples):
            if not sample_time > 0:
                raise ValueError(f"control {index}: sample_time must be positive, got {sample_time}")
            timed.append((np.arange(np.size(values)) * float(sample_time), values))
        self._set(timed)

    @classmethod
    def from_times(cls, samples) -> "SampledControl":
        """One ``(times, values)`` pair per control, the times strictly increasing."""
        control = cls.__new__(cls)
        control._set(samples)
        return control

    def _set(self, samples) -> None:
        self._grids = []
        self._values = []
        for index, (times, values) in enumerate(samples):
            values = np.asarray(values, dtype=float)
            times = np.asarray(times, dtype=float)
            if values.ndim != 1 or values.size == 0:
                raise ValueError(f"control {index}: values must be a non-empty 1-D array")
            if times.shape != values.shape or np.any(np.diff(times) <= 0):
                raise ValueError(f"control {index}: times must increase strictly, one per value")
            self._grids.append(times)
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
