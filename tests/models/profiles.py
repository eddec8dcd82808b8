"""Models with known profiles (tests/test_profile.py)."""

from qfit import Model


class Line(Model):
    """c' = 0, observed z = a + b t: the outputs are linear in the unknowns,
    so every profile is exactly the linearised parabola."""

    states = ("c",)
    params = ("a", "b")
    controls = ()
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        return [0.0 * x[0]]

    def output(self, t, x, p, u):
        return [p[0] + p[1] * t + 0.0 * x[0]]


class ProductDecay(Model):
    """c' = -(a b) c, observed z = c: only the product a b is determined, so
    the profiles of a and of b are flat."""

    states = ("c",)
    params = ("a", "b")
    controls = ()
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        return [-(p[0] * p[1]) * x[0]]

    def output(self, t, x, p, u):
        return [x[0]]
