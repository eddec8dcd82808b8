"""A driven Duffing oscillator, x'' + c x' + k x + a x^3 = b u(t), with the
input u read from a data file (a multisine)."""

from qfit import Model


class DrivenDuffing(Model):
    states = ("x", "v")
    params = ("k", "c", "a", "b")
    controls = ("u",)
    outputs = ("z_x",)
    units = {"x": "m", "v": "m/s", "k": "1/s^2", "c": "1/s", "a": "1/(m^2 s^2)", "b": "m/s^2"}

    def rhs(self, t, x, p, u):
        pos, vel = x
        k, c, a, b = p
        return [vel, b * u[0] - c * vel - k * pos - a * pos * pos * pos]

    def output(self, t, x, p, u):
        return [x[0]]
