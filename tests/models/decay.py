"""A user model loaded as 'models/decay.py:Decay' (tests the file:Class route)."""


from qfit import Model


class Decay(Model):
    """c' = -k c, observed z = c."""

    states = ("c",)
    params = ("k",)
    controls = ()
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        (c,), (k,) = x, p
        return [-k * c]

    def output(self, t, x, p, u):
        return [x[0]]


class DrivenDecay(Model):
    """c' = -k c + b u, observed z = c (a model with a control input)."""

    states = ("c",)
    params = ("k", "b")
    controls = ("u",)
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        return [-p[0] * x[0] + p[1] * u[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class Broken(Model):
    states = ("c",)
    params = ("k",)
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        raise RuntimeError("deliberately broken model")

    def output(self, t, x, p, u):
        return [x[0]]


class ForcedDecay(Model):
    """c' = -k c + b u + a cos(t), observed z = c + w: a model that reads its
    clock (joint fits must give it each experiment's own time)."""

    states = ("c",)
    params = ("k", "b", "a")
    controls = ("u",)
    outputs = ("z_c",)

    def rhs(self, t, x, p, u):
        import numpy as np

        return [-p[0] * x[0] + p[1] * u[0] + p[2] * np.cos(t)]

    def output(self, t, x, p, u):
        return [x[0]]
