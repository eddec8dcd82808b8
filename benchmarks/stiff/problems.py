"""The stiff test problems of benchmarks/bench_stiff.py, as qfit Models.

Every tool (qfit and the peers of :mod:`peers`) integrates the very same
``Model.eval_rhs``, so the comparison is of integrators, not of rhs code.
Each model counts the columns it evaluates (:class:`Counted`): one column is
one evaluation of f for one trajectory, whether a step stage or a column of
a finite-difference Jacobian.  None of the models has an analytic Jacobian:
every tool builds its own by differences, and those evaluations count.

Problems
--------
robertson
    Robertson's chemical kinetics (Robertson 1966; Hairer & Wanner,
    Solving ODEs II, sec. IV.1, eq. (1.4))::

        y1' = -k1 y1 + k3 y2 y3
        y2' =  k1 y1 - k3 y2 y3 - k2 y2^2
        y3' =  k2 y2^2

    k1 = 0.04, k2 = 3e7, k3 = 1e4, y(0) = (1, 0, 0), t in [0, 40]; the
    eigenvalues reach -1e4 while the solution moves on a time scale of
    seconds.  The three rate constants are the parameters.

driveline
    A stiff two-mass driveline: an engine inertia J1 driven by the torque
    u(t) = M0 + M1 sin(2 pi f t), a stiff, strongly damped shaft (c, d) to
    the wheel-side inertia J2 with a speed-dependent load::

        w1'  = (u - d1 w1 - c phi - d (w1 - w2)) / J1
        w2'  = (c phi + d (w1 - w2) - b w2 - a w2^2) / J2
        phi' = w1 - w2

    With c = 2e5 Nm/rad and d = 2000 Nm s/rad the shaft gives real
    eigenvalues near -c/d = -100 and -d (1/J1 + 1/J2) = -9000, while the
    drive moves at 2 Hz: stiff as the Powertrain's cardan shaft is.

pendulum
    A pendulum of length L in Cartesian coordinates, the index-1 form of
    the classic index-3 DAE: with the Lagrange multiplier lam (force per mass
    and length) the algebraic equation is the twice differentiated
    constraint x^2 + y^2 = L^2::

        x' = vx,  y' = vy,  vx' = -lam x,  vy' = -lam y - g
        0  = vx^2 + vy^2 - g y - lam (x^2 + y^2)

    :class:`Pendulum` is the ODE with lam eliminated (what the ODE peers
    integrate); its ``constraint`` gives the algebraic equation for the DAE
    solvers (SUNDIALS IDA, and qfit's mass-matrix form where available).
    Not stiff: it checks the DAE path, not the stiff one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qfit.models.base import Model


class Counted(Model):
    """A model that counts the columns its rhs evaluates (:attr:`columns`)."""

    columns = 0

    def eval_rhs(self, t, x, p, u, sign=None):
        self.columns += np.shape(x)[1]
        return super().eval_rhs(t, x, p, u, sign)

    def reset(self):
        self.columns = 0


class Robertson(Counted):
    """Robertson's kinetics, rate constants k1, k2, k3 as parameters."""

    states = ("y1", "y2", "y3")
    params = ("k1", "k2", "k3")
    outputs = ("z_y1", "z_y2", "z_y3")

    def rhs(self, t, x, p, u):
        (y1, y2, y3), (k1, k2, k3) = x, p
        fast = k3 * y2 * y3
        slow = k2 * y2 * y2
        return [-k1 * y1 + fast, k1 * y1 - fast - slow, slow]

    def output(self, t, x, p, u):
        return [x[0], x[1], x[2]]


class StiffDriveline(Counted):
    """Two-mass driveline with a stiff, strongly damped shaft (module doc)."""

    states = ("w1", "w2", "phi")
    params = ("J1", "J2", "c", "d", "d1", "b", "a", "M0", "M1", "f")
    outputs = ("z_w1", "z_w2", "z_M")

    def rhs(self, t, x, p, u):
        (w1, w2, phi), (J1, J2, c, d, d1, b, a, M0, M1, f) = x, p
        drive = M0 + M1 * np.sin(2.0 * np.pi * f * t)
        shaft = c * phi + d * (w1 - w2)
        return [(drive - d1 * w1 - shaft) / J1, (shaft - b * w2 - a * w2 * w2) / J2, w1 - w2]

    def output(self, t, x, p, u):
        (w1, w2, phi), (J1, J2, c, d) = x, p[:4]
        return [w1, w2, c * phi + d * (w1 - w2)]


class Pendulum(Counted):
    """The index-1 pendulum with the multiplier eliminated (module doc)."""

    states = ("x", "y", "vx", "vy")
    params = ("L", "g")
    outputs = ("z_x", "z_y")

    @staticmethod
    def multiplier(x, y, vx, vy, g):
        """lam solved from the algebraic equation (it is linear in lam)."""
        return (vx * vx + vy * vy - g * y) / (x * x + y * y)

    def rhs(self, t, x, p, u):
        (px, py, vx, vy), g = x, p[1]
        return self.rhs_with_multiplier(x, [self.multiplier(px, py, vx, vy, g)], p)

    @staticmethod
    def rhs_with_multiplier(x, z, p):
        """f(x, lam): the differential part of the DAE."""
        (px, py, vx, vy), (lam,), g = x, z, p[1]
        return np.array([vx, vy, -lam * px, -lam * py - g])

    def constraint(self, t, x, z, p, u):
        (px, py, vx, vy), (lam,), g = x, z, p[1]
        return [vx * vx + vy * vy - g * py - lam * (px * px + py * py)]

    def output(self, t, x, p, u):
        return [x[0], x[1]]


class PendulumDAE(Model):
    """The same pendulum with the multiplier as an algebraic state: what
    qfit's mass-matrix form integrates (module doc).  Counts the columns of
    rhs (each comes with one of the constraint, as IDA's residual does)."""

    states = Pendulum.states
    algebraic = ("lam",)
    params = Pendulum.params
    outputs = Pendulum.outputs
    columns = 0

    def rhs(self, t, x, z, p, u):
        self.columns += np.shape(x)[1]
        return Pendulum.rhs_with_multiplier(x, z, p)

    def constraint(self, t, x, z, p, u):
        return Pendulum.constraint(self, t, x, z, p, u)

    def output(self, t, x, z, p, u):
        return [x[0], x[1]]

    def reset(self):
        self.columns = 0


@dataclass
class StiffProblem:
    """One test problem: the model, its nominal start and parameters, the
    times where the error is measured, the tolerance sweep, and the absolute
    tolerance as a multiple of the relative one (the components' scales)."""

    name: str
    model: Model
    x0: np.ndarray
    p: np.ndarray
    t_out: np.ndarray
    atol_factor: float = 1.0
    tolerances: np.ndarray = field(default_factory=lambda: 10.0 ** -np.arange(3.0, 10.0))
    #: relative perturbation of the parameters across a batch of trajectories
    spread: float = 0.05
    #: the same problem as a model with algebraic states (index-1 DAE), or None
    dae_model: Model | None = None

    @property
    def t1(self) -> float:
        return float(self.t_out[-1])

    def batch(self, n: int, seed: int = 0):
        """(x0 (nx, n), p (np, n)): n trajectories, the first nominal, the
        others with parameters scattered by ``spread`` (log-uniform)."""
        rng = np.random.default_rng(seed)
        factors = np.exp(rng.uniform(-self.spread, self.spread, size=(self.p.size, n)))
        factors[:, 0] = 1.0
        return np.repeat(self.x0[:, None], n, axis=1), self.p[:, None] * factors


def robertson() -> StiffProblem:
    return StiffProblem("robertson", Robertson(), np.array([1.0, 0.0, 0.0]),
                        np.array([0.04, 3e7, 1e4]), np.array([0.4, 4.0, 40.0]),
                        atol_factor=1e-4)


def driveline() -> StiffProblem:
    # rolling at 150 rad/s, where the mean drive torque M0 carries the
    # load b w + a w^2; the shaft starts twisted by that torque
    w = 150.0
    load = 0.3 * w + 0.002 * w * w
    p = np.array([0.25, 2.0, 2e5, 2000.0, 0.01, 0.3, 0.002, load, 60.0, 2.0])
    return StiffProblem("driveline", StiffDriveline(), np.array([w, w, load / 2e5]), p,
                        np.linspace(0.25, 2.0, 8), atol_factor=1e-2)


def pendulum() -> StiffProblem:
    return StiffProblem("pendulum", Pendulum(), np.array([1.0, 0.0, 0.0, 0.0]),
                        np.array([1.0, 9.81]), np.linspace(0.5, 5.0, 10), spread=0.02,
                        dae_model=PendulumDAE())


PROBLEMS = {"robertson": robertson, "driveline": driveline, "pendulum": pendulum}
