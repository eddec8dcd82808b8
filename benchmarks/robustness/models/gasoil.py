"""Catalytic cracking of gas oil (COPS problem "gasoil", Tjoa and Biegler):
gas oil y1 cracks to gasoline y2 (rate k1) and to other products (k3),
gasoline cracks further (k2); both concentrations are measured.

    y1' = -(k1 + k3) y1^2
    y2' =  k1 y1^2 - k2 y2
"""

from qfit import Model


class Gasoil(Model):
    states = ("y1", "y2")
    params = ("k1", "k2", "k3")
    controls = ()
    outputs = ("z_y1", "z_y2")

    def rhs(self, t, x, p, u):
        y1, y2 = x
        k1, k2, k3 = p
        return [-(k1 + k3) * y1 ** 2, k1 * y1 ** 2 - k2 * y2]

    def output(self, t, x, p, u):
        return [x[0], x[1]]
