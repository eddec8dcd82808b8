"""A driven two-mass oscillator with a saturating (tanh) friction force.

Mass 1 (position x1, speed v1) hangs on a spring k1 to the ground and is
driven by the force b u(t); mass 2 (x2, v2) is coupled to it by a spring k2
and a damper c and slides on the ground with the friction force
F tanh(v2 / vs), which saturates at F (a tyre or friction characteristic).
Both masses are 1:

    x1'' = b u - k1 x1 + f_c,        f_c = k2 (x2 - x1) + c (v2 - v1)
    x2'' = -f_c - F tanh(v2 / vs)

Outputs: the position of mass 1, the speed of mass 2 and the spring force
k2 (x2 - x1) (which depends on a parameter directly).
"""

import numpy as np

from qfit import Model


class TwoMass(Model):
    states = ("x1", "v1", "x2", "v2")
    params = ("k1", "k2", "c", "b", "F", "vs")
    controls = ("u",)
    outputs = ("z_x1", "z_v2", "z_f")
    units = {"x1": "m", "v1": "m/s", "x2": "m", "v2": "m/s", "k1": "1/s^2", "k2": "1/s^2",
             "c": "1/s", "b": "m/s^2", "F": "m/s^2", "vs": "m/s"}

    def rhs(self, t, x, p, u):
        x1, v1, x2, v2 = x
        k1, k2, c, b, F, vs = p
        coupling = k2 * (x2 - x1) + c * (v2 - v1)
        return [v1, b * u[0] - k1 * x1 + coupling, v2, -coupling - F * np.tanh(v2 / vs)]

    def output(self, t, x, p, u):
        return [x[0], x[3], p[1] * (x[2] - x[0])]
