"""Consecutive first-order reactions A -> B -> C (the textbook two-step
kinetics fit): k1 and k2 and the initial amount of A are estimated from
sparse, noisy measurements of B and C."""

from qfit import Model


class Consecutive(Model):
    states = ("A", "B", "C")
    params = ("k1", "k2")
    controls = ()
    outputs = ("z_B", "z_C")
    units = {"A": "mol/l", "B": "mol/l", "C": "mol/l", "k1": "1/min", "k2": "1/min"}

    def rhs(self, t, x, p, u):
        a, b, _ = x
        k1, k2 = p
        return [-k1 * a, k1 * a - k2 * b, k2 * b]

    def output(self, t, x, p, u):
        return [x[1], x[2]]
