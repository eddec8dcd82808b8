"""Models with algebraic states (index-1 DAEs) for tests/test_dae.py."""

import numpy as np

from qfit import Model


class CubicDecay(Model):
    """x' = -k z / a with 0 = (z/a)^3 + z/a - x^3 - x.

    z^3 + z is strictly increasing, so the constraint's one root is z = a x
    and x = x0 exp(-k t), z = a x0 exp(-k t): the constraint is nonlinear
    (Newton needs several iterations) and depends on a parameter."""

    states = ("x",)
    algebraic = ("z",)
    params = ("k", "a")
    outputs = ("z_out", "x_out")

    def rhs(self, t, x, z, p, u):
        return [-p[0] * z[0] / p[1]]

    def constraint(self, t, x, z, p, u):
        w = z[0] / p[1]
        return [w ** 3 + w - x[0] ** 3 - x[0]]

    def output(self, t, x, z, p, u):
        return [z[0], x[0]]


class Pendulum(Model):
    """A damped pendulum of length |q| in index-1 form: positions q, velocities
    v, the rod force per unit mass and length lam from the constraint at the
    acceleration level, 0 = d^2/dt^2 |q|^2 / 2:

        q' = v,  v' = -lam q - c v - grav e_2,
        0 = lam |q|^2 - |v|^2 + c q.v + grav q_2.

    On the circle |q| = L it is theta'' = -(grav / L) sin(theta) - c theta'
    with q = L (sin theta, -cos theta).  Outputs: the horizontal position and
    the rod tension per unit mass, lam |q| (an algebraic state's output)."""

    states = ("q1", "q2", "v1", "v2")
    algebraic = ("lam",)
    params = ("c", "grav")
    outputs = ("x_pos", "tension")
    units = {"q1": "m", "q2": "m", "v1": "m/s", "v2": "m/s", "lam": "1/s^2", "c": "1/s",
             "grav": "m/s^2", "x_pos": "m", "tension": "m/s^2"}

    def rhs(self, t, x, z, p, u):
        q1, q2, v1, v2 = x
        lam = z[0]
        c, grav = p
        return [v1, v2, -lam * q1 - c * v1, -lam * q2 - c * v2 - grav]

    def constraint(self, t, x, z, p, u):
        q1, q2, v1, v2 = x
        c, grav = p
        return [z[0] * (q1 * q1 + q2 * q2) - (v1 * v1 + v2 * v2) + c * (q1 * v1 + q2 * v2)
                + grav * q2]

    def algebraic_guess(self, t, x, p, u):
        return [p[1] * np.ones_like(t)]

    def output(self, t, x, z, p, u):
        return [x[0], z[0] * np.sqrt(x[0] ** 2 + x[1] ** 2)]


class RootDecay(Model):
    """x' = -k x with 0 = s^2 - x: s = sqrt(x) from the guess 1; no real root
    for x < 0."""

    states = ("x",)
    algebraic = ("s",)
    params = ("k",)
    outputs = ("s_out",)

    def rhs(self, t, x, z, p, u):
        return [-p[0] * x[0]]

    def constraint(self, t, x, z, p, u):
        return [z[0] ** 2 - x[0]]

    def algebraic_guess(self, t, x, p, u):
        return [np.ones_like(t)]

    def output(self, t, x, z, p, u):
        return [z[0]]


class WrongRows(CubicDecay):
    """A constraint with one row too many."""

    def constraint(self, t, x, z, p, u):
        return [z[0] - x[0], z[0]]


class SwitchedCubic(CubicDecay):
    """CubicDecay whose rate doubles once z = a x falls below a level (the
    switch sees the algebraic state), where x also jumps to half its value:
    x = x0 e^{-k t} up to t_s = ln(a x0 / level) / k, then
    x = x0 e^{-k t_s} / 2 e^{-2 k (t - t_s)}, and z = a x throughout."""

    switches = ("low",)
    level = 0.5

    def rhs(self, t, x, z, p, u, sign):
        return [-p[0] * z[0] / p[1] * np.where(sign[0] > 0, 1.0, 2.0)]

    def output(self, t, x, z, p, u, sign):
        return super().output(t, x, z, p, u)

    def switch(self, t, x, z, p, u):
        return [z[0] - self.level]

    def jump(self, index, t, x, z, p, u, sign):
        return [0.5 * x[0]]
