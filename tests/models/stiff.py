"""Stiff test models of the implicit integrator (tests/test_rodas.py,
tests/test_auto_integrator.py)."""

from __future__ import annotations

import numpy as np

from qfit import Model


class Robertson(Model):
    """Robertson's chemical kinetics (Hairer & Wanner II, IV.1 (1.4)):
    y1' = -k1 y1 + k3 y2 y3, y2' = k1 y1 - k3 y2 y3 - k2 y2^2, y3' = k2 y2^2."""

    states = ("y1", "y2", "y3")
    params = ("k1", "k2", "k3")
    outputs = ("z_y2",)

    def rhs(self, t, x, p, u):
        (y1, y2, y3), (k1, k2, k3) = x, p
        a, b, c = k1 * y1, k3 * y2 * y3, k2 * y2 * y2
        return [-a + b, a - b - c, c]

    def output(self, t, x, p, u):
        return [x[1]]


class RobertsonWithJacobian(Robertson):
    """Robertson with its analytic Jacobian."""

    def jacobian(self, t, x, p, u):
        (y1, y2, y3), (k1, k2, k3) = x, p
        z = np.zeros_like(y1)
        return [[-k1 + z, k3 * y3, k3 * y2],
                [k1 + z, -k3 * y3 - 2 * k2 * y2, -k3 * y2],
                [z, 2 * k2 * y2, z]]


class StiffLinear(Model):
    """x1' = -lam (x1 - sin t) + cos t, x2' = -x2 + x1, x3' = -mu (x3 - x1):
    x1 = sin t + (x1(0)) e^(-lam t); two fast rates lam, mu and a slow one."""

    states = ("x1", "x2", "x3")
    params = ("lam", "mu")
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        (x1, x2, x3), (lam, mu) = x, p
        return [-lam * (x1 - np.sin(t)) + np.cos(t), -x2 + x1, -mu * (x3 - x1)]

    def output(self, t, x, p, u):
        return [x[1] + x[2]]


class Oscillator(Model):
    """x' = v, v' = -w^2 x - c v + cos(t): a smooth non-stiff problem."""

    states = ("x", "v")
    params = ("w", "c")
    outputs = ("z",)

    def rhs(self, t, x, p, u):
        return [x[1], -p[0] ** 2 * x[0] - p[1] * x[1] + np.cos(t)]

    def output(self, t, x, p, u):
        return [x[0]]


class LinearDAE(Model):
    """x' = -x + z, 0 = z + a x (z algebraic): x = x0 e^(-(1 + a) t)."""

    states = ("x", "z")
    params = ("a",)
    outputs = ("z_x",)
    mass_diagonal = (1.0, 0.0)

    def rhs(self, t, x, p, u):
        return [-x[0] + x[1], x[1] + p[0] * x[0]]

    def output(self, t, x, p, u):
        return [x[0]]


class SingularDAE(Model):
    """x' = -x, 0 = z1 + z2 - x twice over: dg/dz is singular (not of index 1)."""

    states = ("x", "z1", "z2")
    params = ("a",)
    outputs = ("z_x",)
    mass_diagonal = (1.0, 0.0, 0.0)

    def rhs(self, t, x, p, u):
        g = x[1] + x[2] - x[0]
        return [-p[0] * x[0], g, 2 * g]

    def output(self, t, x, p, u):
        return [x[0]]


class WrongJacobian(StiffLinear):
    """jacobian() of shape (3, 3) instead of (3, 3, N)."""

    def jacobian(self, t, x, p, u):
        return np.eye(3)


class NaNJacobian(StiffLinear):
    """jacobian() with NaN in d x2'/d x1."""

    def jacobian(self, t, x, p, u):
        lam, mu = p
        z = np.zeros_like(lam)
        return [[-lam, z, z], [z + np.nan, z - 1, z], [mu, z, -mu]]


class StiffPlay(Model):
    """A dead-zone oscillator (two switches) driven through a stiff spring
    state: x'' = -c v - k dz(x) + a (w - x), w' = -lam (w - sin 3t - x)."""

    states = ("x", "v", "w")
    params = ("k", "c", "d", "lam", "a")
    outputs = ("position",)
    switches = ("upper_contact", "lower_contact")

    @staticmethod
    def dead_zone(pos, d, sign):
        """The spring's deflection beyond the play, by the modes."""
        return np.where(sign[0] > 0, pos - d, 0.0) + np.where(sign[1] < 0, pos + d, 0.0)

    def rhs(self, t, x, p, u, sign):
        pos, vel, w = x
        k, c, d, lam, a = p
        dz = self.dead_zone(pos, d, sign)
        return [vel, -c * vel - k * dz + a * (w - pos), -lam * (w - np.sin(3 * t) - pos)]

    def output(self, t, x, p, u, sign):
        return [x[0]]

    def switch(self, t, x, p, u):
        return [x[0] - p[2], x[0] + p[2]]


class ContactStiff(StiffPlay):
    """StiffPlay whose spring is stiff only in contact: w relaxes to x at
    rate lam in contact, at rate 1 in the dead zone (no forcing), so
    ``auto`` changes method back and forth."""

    def rhs(self, t, x, p, u, sign):
        pos, vel, w = x
        k, c, d, lam, a = p
        contact = (sign[0] > 0) | (sign[1] < 0)
        rate = np.where(contact, lam, 1.0)
        return [vel, -c * vel - k * self.dead_zone(pos, d, sign) + a * (w - pos),
                -rate * (w - pos)]
