"""Models with several local optima, for tests/test_multistart.py: loaded as
'models/multistart.py:NAME'."""

import numpy as np

from qfit import Model


class Sine(Model):
    """A phase that turns at angular frequency w, observed as z = a sin(phase).

    Fitted over many periods from one shooting interval, the objective in w
    has a local minimum near every frequency whose sine keeps in step with
    the data for part of the horizon; only the true w is the global one."""

    states = ("phase",)
    params = ("w", "a")
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        return [p[0] + 0.0 * x[0]]

    def output(self, t, x, p, u):
        return [p[1] * np.sin(x[0])]


class FragileSine(Sine):
    """As :class:`Sine`, but not defined for w > 3.5 (NaN): starts there fail."""

    def rhs(self, t, x, p, u):
        return [np.where(p[0] > 3.5, np.nan, p[0] + 0.0 * x[0])]
