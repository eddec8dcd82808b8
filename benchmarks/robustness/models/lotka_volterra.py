"""Lotka-Volterra predator-prey model; prey x and predators y are both
counted, and their initial numbers are unknowns of the fit.

    x' = alpha x - beta x y
    y' = delta x y - gamma y
"""

from qfit import Model


class LotkaVolterra(Model):
    states = ("prey", "predator")
    params = ("alpha", "beta", "delta", "gamma")
    controls = ()
    outputs = ("z_prey", "z_predator")

    def rhs(self, t, x, p, u):
        prey, predator = x
        alpha, beta, delta, gamma = p
        return [alpha * prey - beta * prey * predator,
                delta * prey * predator - gamma * predator]

    def output(self, t, x, p, u):
        return [x[0], x[1]]
