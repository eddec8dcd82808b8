"""The integrator's shortcuts give what the general code gives: the stage
inputs of a step formed at once, the state-by-state direction size for large
direction arrays, and the single search for dense-output pieces."""

from __future__ import annotations

import numpy as np
import pytest

from qfit.integrate import SampledControl, integrate
from qfit.integrate import rkf45
from qfit.integrate.rkf45 import ALPHA, BatchRHS, direction_eps, stage_inputs
from qfit.models.base import Model
from qfit.models.examples import BouncingBall


class DrivenOscillator(Model):
    """x'' = -k x - c x' + u(t), a control with many kinks."""
    states = ("x", "v")
    params = ("k", "c")
    controls = ("u",)
    outputs = ("x",)

    def rhs(self, t, x, p, u):
        return [x[1], -p[0] * x[0] - p[1] * x[1] + u[0]]

    def output(self, t, x, p, u):
        return [x[0]]


def sampled_input(n=301, dt=0.01, seed=3):
    return SampledControl([(np.random.default_rng(seed).normal(size=n), dt)])


def test_stage_inputs_are_the_per_stage_times_and_controls():
    control = sampled_input()
    rhs = BatchRHS(DrivenOscillator(), control, np.ones((2, 7)), None)
    rng = np.random.default_rng(0)
    t = rng.uniform(0.0, 2.5, 7)
    h = rng.uniform(1e-4, 0.01, 7)
    ts, us = stage_inputs(rhs, t, h)
    for i in range(1, 6):
        ti = t + ALPHA[i] * h
        assert np.array_equal(ts[i - 1], ti)
        assert np.array_equal(us[:, i - 1], control(ti))


@pytest.mark.parametrize("shape", [(4, 10, 18000), (6, 26, 3000), (1, 3, 70000)])
def test_direction_size_state_by_state_equals_the_reduction(shape, monkeypatch):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(shape[0], shape[2]))
    D = rng.normal(size=shape) * 10.0 ** rng.integers(-8, 8, size=shape)
    D[0, 1, 2] = np.nan
    D[-1, 0, 5] = 0.0
    D = np.moveaxis(np.ascontiguousarray(np.moveaxis(D, 2, 0)), 0, 2)  # strided, as dense output's
    p_term = rng.uniform(0, 1, size=(shape[1], shape[2]))
    p_term[:, :3] = 0.0
    assert D.size > rkf45._ROW_BY_ROW_ABOVE
    by_state = direction_eps(x, D, p_term)
    monkeypatch.setattr(rkf45, "_ROW_BY_ROW_ABOVE", np.iinfo(np.int64).max)
    reduced = direction_eps(x, D, p_term)
    assert np.array_equal(by_state, reduced, equal_nan=True)
    assert by_state[1, 2] == rkf45.FD_STEP          # a NaN size counts as none, in both


def reference_pieces(sol, t, traj):
    """The last piece of traj starting at or before t (its first if none), by a loop."""
    out = []
    for ti, k in zip(t, traj):
        first, count = sol._first[k], sol._count[k]
        starts = sol._tstart[first:first + count]
        out.append(first + max(int(np.searchsorted(starts, ti, side="right")) - 1, 0))
    return np.array(out)


def query_times(sol, t0, t1, traj, rng):
    """Random times, the piece start times themselves, the ends and a
    time just before the start."""
    t = [rng.uniform(t0[traj], t1[traj])]
    t.append(sol._tstart)
    # the ends, and just before the start (within dense output's tolerance)
    t.append(np.concatenate([t0, t1, t0 - 1e-13]))
    k = [traj, sol._traj, np.concatenate([np.arange(t0.size)] * 3)]
    return np.concatenate(t), np.concatenate(k)


def test_shooting_intervals_locate_pieces_by_one_search():
    # intervals like a shooting grid: start times increase across trajectories
    nodes = np.linspace(0.0, 3.0, 7)
    m = nodes.size - 1
    rng = np.random.default_rng(2)
    sol = integrate(DrivenOscillator(), nodes[:-1], nodes[1:], rng.normal(size=(2, m)),
                    np.tile([[40.0], [0.5]], (1, m)), control=sampled_input())
    assert sol._sorted
    t, k = query_times(sol, nodes[:-1], nodes[1:], rng.integers(0, m, 2000), rng)
    np.testing.assert_array_equal(sol._locate(t, k), reference_pieces(sol, t, k))


def test_overlapping_trajectories_fall_back_to_the_bisection():
    # two bouncing balls on the same time span: not sorted overall, and the
    # pieces at a bounce share their start time (the post-switch one counts)
    rng = np.random.default_rng(4)
    t0, t1 = np.zeros(2), np.array([3.0, 2.5])
    sol = integrate(BouncingBall(), t0, t1, np.array([[1.0, 2.0], [0.0, 1.0]]),
                    np.array([[9.81, 9.81], [0.8, 0.7]]))
    assert len(sol.events) > 2 and not sol._sorted
    t, k = query_times(sol, t0, t1, rng.integers(0, 2, 500), rng)
    np.testing.assert_array_equal(sol._locate(t, k), reference_pieces(sol, t, k))


def test_one_search_gives_the_bisection_values_at_a_switch():
    # one trajectory (sorted): the bounce times have two pieces starting there
    sol = integrate(BouncingBall(), [0.0], [3.0], np.array([[1.0], [0.0]]),
                    np.array([[9.81], [0.8]]))
    assert sol._sorted and len(sol.events) > 2
    t = np.concatenate([sol._tstart, np.linspace(0.0, 3.0, 301)])
    k = np.zeros(t.size, dtype=np.int64)
    searched = sol.states(t, k)
    sol._sorted = False
    np.testing.assert_array_equal(sol.states(t, k), searched)
    np.testing.assert_array_equal(sol._locate(t, k), reference_pieces(sol, t, k))
