"""Thermal isomerization of alpha-pinene (COPS problem "pinene", Box et al.
1973): five first-order reactions among five species, all measured.

    y1' = -(p1 + p2) y1
    y2' =  p1 y1
    y3' =  p2 y1 - (p3 + p4) y3 + p5 y5
    y4' =  p3 y3
    y5' =  p4 y3 - p5 y5

At the true rates the Jacobian's non-zero eigenvalues times the 36 000 min
horizon are -0.089, -3.2 and -12: a stiffness ratio of about 135, which an
explicit method still integrates with steps set by accuracy.
"""

from qfit import Model


class Pinene(Model):
    states = ("y1", "y2", "y3", "y4", "y5")
    params = ("p1", "p2", "p3", "p4", "p5")
    controls = ()
    outputs = ("z_y1", "z_y2", "z_y3", "z_y4", "z_y5")

    def rhs(self, t, x, p, u):
        y1, y2, y3, y4, y5 = x
        p1, p2, p3, p4, p5 = p
        return [-(p1 + p2) * y1, p1 * y1, p2 * y1 - (p3 + p4) * y3 + p5 * y5, p3 * y3,
                p4 * y3 - p5 * y5]

    def output(self, t, x, p, u):
        return list(x)
