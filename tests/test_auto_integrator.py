"""integrate(method="auto"): every trajectory starts with RKF4(5) and
continues with RODAS5P once the stiffness test (Hairer & Wanner IV.2)
confirms it, per trajectory within one batch."""

from __future__ import annotations


import numpy as np
from scipy.integrate import solve_ivp

from fitkit import model_class
from qfit.integrate import integrate
from qfit.integrate.failure import CONFIRM
from qfit.models.examples import DeadZoneOscillator


def stiff_model(name: str):
    """A model class of tests/models/stiff.py."""
    return model_class("stiff", name)


def test_non_stiff_problems_stay_explicit_with_the_results_of_rkf45():
    """Oscillator and dead zone (switches), with sensitivities: bit for bit."""
    for model, x0, p, t1 in (
            (stiff_model("Oscillator")(), np.array([[1.0, 0.5, -0.2], [0.0, 0.3, 1.0]]),
             np.array([[2.0, 1.0, 3.0], [0.1, 0.2, 0.0]]), 20.0),
            (DeadZoneOscillator(), np.array([[0.0, 0.1, -0.3], [1.0, 0.5, 0.0]]),
             np.array([[4.0] * 3, [0.1] * 3, [0.2] * 3]), 10.0)):
        N = x0.shape[1]
        ref = integrate(model, np.zeros(N), np.full(N, t1), x0, p, sensitivities=True)
        sol = integrate(model, np.zeros(N), np.full(N, t1), x0, p, sensitivities=True,
                        method="auto")
        assert sol.steps_by_method == {"rkf45": ref.n_steps, "rodas": 0}
        assert sol.method_per_trajectory == ["rkf45"] * N
        np.testing.assert_array_equal(sol.x_end, ref.x_end)
        np.testing.assert_array_equal(sol.Gp_end, ref.Gp_end)
        assert sol.events == ref.events


def test_stiff_trajectories_turn_implicit_the_others_stay_explicit():
    """One batch: lam, mu = 1, 2 (non-stiff) beside 1e5, 1e4 (stiff)."""
    model = stiff_model("StiffLinear")()
    p = np.array([[1.0, 1e5, 2.0, 3e4], [2.0, 1e4, 1.0, 5e3]])
    x0 = np.array([[1.0, 1.0, -0.5, 0.2], [0.0, 0.1, 0.2, 0.3], [0.5, 0.0, 0.0, 0.1]])
    t1 = 20.0
    sol = integrate(model, np.zeros(4), np.full(4, t1), x0, p, rtol=1e-6, atol=1e-8,
                    method="auto")
    assert sol.method_per_trajectory == ["rkf45", "rodas", "rkf45", "rodas"]
    steps = sol.steps_per_trajectory
    rodas = sol.rodas_steps_per_trajectory
    assert rodas[0] == rodas[2] == 0
    for k in (1, 3):
        # CONFIRM explicit steps at least (the transient), then implicit ones
        assert CONFIRM <= steps[k] - rodas[k] and rodas[k] > 0
    assert sol.steps_by_method["rodas"] == rodas.sum()
    # the analytic x1 at t1
    x1 = np.sin(t1) + x0[0] * np.exp(-p[0] * t1)
    np.testing.assert_allclose(sol.x_end[0], x1, atol=1e-5)
    # RKF4(5) alone would need t1 |lambda| / 3.7 steps at least (its stability bound)
    for k in (1, 3):
        assert steps[k] < 0.01 * t1 * p[0, k] / 3.7


def test_robertson_with_auto_against_radau():
    model = stiff_model("Robertson")()
    p = np.array([[0.04], [3e7], [1e4]])
    t1 = 1e3
    sol = integrate(model, [0.0], [t1], np.array([[1.0], [0.0], [0.0]]), p, rtol=1e-7,
                    atol=1e-12, method="auto")
    ref = solve_ivp(lambda t, y: model.rhs(t, y, p[:, 0], None), (0, t1), [1.0, 0.0, 0.0],
                    method="Radau", rtol=1e-12, atol=1e-16).y[:, -1]
    np.testing.assert_allclose(sol.x_end[:, 0], ref, rtol=2e-6)
    by = sol.steps_by_method
    # the explicit transient, then implicit steps to t1: RKF4(5) alone
    # would need t1 |lambda| / 3.7 > 1e6 steps
    assert by["rodas"] > 0 and sol.n_steps < 1000


def test_sensitivities_through_the_change_of_method():
    """Robertson: G_x, G_p against central differences of whole integrations."""
    model = stiff_model("Robertson")()
    x0, p, t1 = np.array([[0.99], [0.005], [0.005]]), np.array([[0.04], [3e7], [1e4]]), 0.2
    sol = integrate(model, [0.0], [t1], x0, p, rtol=1e-8, atol=1e-10, method="auto",
                    sensitivities=True)
    assert sol.method_per_trajectory == ["rodas"]
    assert sol.steps_by_method["rkf45"] > 0 and sol.steps_by_method["rodas"] > 0

    def end(xx, pp):
        return integrate(model, [0.0], [t1], xx, pp, rtol=1e-9, atol=1e-11,
                         method="rodas").x_end[:, 0]
    eps = 1e-4
    gx = np.column_stack([(end(x0 + eps * e[:, None], p) - end(x0 - eps * e[:, None], p))
                          / (2 * eps) for e in np.eye(3)])
    gp = np.column_stack([(end(x0, p * (1 + eps * e[:, None]))
                           - end(x0, p * (1 - eps * e[:, None]))) / (2 * eps * p[i, 0])
                          for i, e in enumerate(np.eye(3))])
    assert np.linalg.norm(sol.Gx_end[:, :, 0] - gx) <= 1e-4 * np.linalg.norm(gx)
    scale = p[:, 0][None, :]
    assert np.linalg.norm((sol.Gp_end[:, :, 0] - gp) * scale) <= 1e-4 * np.linalg.norm(gp * scale)


def test_dense_output_across_the_change_of_method():
    """x1 = sin t + x1(0) e^(-lam t) between the steps of both methods."""
    model = stiff_model("StiffLinear")()
    lam = 1e4
    sol = integrate(model, [0.0], [1.0], np.array([[1.0], [0.0], [0.0]]),
                    np.array([[lam], [10.0]]), rtol=1e-8, atol=1e-10, method="auto")
    assert sol.steps_by_method["rkf45"] > 0 and sol.steps_by_method["rodas"] > 0
    tq = np.concatenate([np.linspace(0, 2e-3, 50), np.linspace(2e-3, 1.0, 50)])
    x = sol.states(tq, np.zeros(tq.size, int))
    np.testing.assert_allclose(x[0], np.sin(tq) + np.exp(-lam * tq), atol=2e-7)


def test_the_switch_counts_tests_in_a_row_and_holds_back_after_a_return():
    """StiffnessSwitch alone: 2 columns, trajectories 0 and 1."""
    from qfit.integrate.failure import (AUTO_BACKOFF, AUTO_CONFIRM, AUTO_CONFIRM_BACK,
                                        AUTO_PLATEAU, AUTO_PLATEAU_TRIAL, AUTO_USEFUL,
                                        AUTO_USEFUL_TESTS, STIFF_BOUND, SWITCH_BACK,
                                        StiffnessSwitch)
    switch = StiffnessSwitch(2, 3)
    cols, length, tested = np.arange(2), np.ones(2), np.ones(2, bool)
    explicit = np.zeros(2, bool)
    stiff = np.array([1.5 * STIFF_BOUND, np.nan])      # NaN: never stiff
    calm = np.full(2, 0.5 * AUTO_PLATEAU)
    for i in range(AUTO_CONFIRM - 1):
        d = switch.update(cols, length, stiff, tested, explicit, i)
        assert d.to_implicit.size == 0 and d.to_explicit.size == 0
    # a calm test in between restarts the count
    switch.update(cols, length, calm, tested, explicit, 9)
    for i in range(AUTO_CONFIRM):
        d = switch.update(cols, length, stiff, tested, explicit, 10 + i)
    assert d.to_implicit.tolist() == [0] and d.to_explicit.size == 0
    assert d.plateau.tolist() == [False] and d.trial_factor.tolist() == [SWITCH_BACK]
    assert d.ratio.tolist() == [STIFF_BOUND]
    # implicit with steps near the explicit bound: back to RKF4(5) after
    # AUTO_CONFIRM_BACK tests in a row (more than it takes to turn implicit),
    # then held back
    assert AUTO_CONFIRM_BACK > AUTO_CONFIRM
    implicit = np.array([True, False])
    near = np.array([0.5 * SWITCH_BACK * STIFF_BOUND, np.nan])
    for i in range(AUTO_CONFIRM_BACK):
        d = switch.update(cols, length, near, tested, implicit, 20 + i)
        assert d.to_explicit.tolist() == ([0] if i == AUTO_CONFIRM_BACK - 1 else [])
    it = 20 + AUTO_CONFIRM_BACK - 1
    for i in range(AUTO_CONFIRM):
        d = switch.update(cols, length, stiff, tested, explicit, it + 1 + i)
        assert d.to_implicit.size == 0
    assert switch.blocked_until[0] == it + AUTO_BACKOFF
    # a second return after near steps only: held back twice as long
    it += 100
    for i in range(AUTO_CONFIRM_BACK):
        switch.update(cols, length, near, tested, implicit, it + i)
    assert switch.blocked_until[0] == it + AUTO_CONFIRM_BACK - 1 + 2 * AUTO_BACKOFF
    # an implicit phase that paid (steps RKF4(5) could not take) starts over
    it += 100
    paid = np.array([2 * AUTO_USEFUL * STIFF_BOUND, np.nan])
    for i in range(AUTO_USEFUL_TESTS):
        switch.update(cols, length, paid, tested, implicit, it + i)
    it += AUTO_USEFUL_TESTS
    for i in range(AUTO_CONFIRM_BACK):
        switch.update(cols, length, near, tested, implicit, it + i)
    assert switch.blocked_until[0] == it + AUTO_CONFIRM_BACK - 1 + AUTO_BACKOFF
    # steps on a plateau below the bound: a candidate with a long trial
    it += 100
    flat = np.array([0.3 * STIFF_BOUND, 0.3 * STIFF_BOUND])
    for i in range(AUTO_CONFIRM):
        d = switch.update(cols, length, flat, tested, explicit, it + i)
    assert d.to_implicit.tolist() == [0, 1] and d.plateau.tolist() == [True, True]
    assert d.trial_factor.tolist() == [AUTO_PLATEAU_TRIAL] * 2
    # a failed plateau trial holds back plateau candidates only, twice as long each time
    it += AUTO_CONFIRM
    switch.trial_failed(np.array([0, 1]), np.array([True, True]), it)
    assert switch.plateau_blocked_until.tolist() == [it + AUTO_BACKOFF] * 2
    switch.trial_failed(np.array([1]), np.array([True]), it)
    assert switch.plateau_blocked_until[1] == it + 2 * AUTO_BACKOFF
    bound = switch.blocked_until.copy()
    for i in range(AUTO_CONFIRM):
        d = switch.update(cols, length, np.array([1.5 * STIFF_BOUND] * 2), tested, explicit,
                          it + 1 + i)
    assert d.to_implicit.tolist() == [0, 1] and not d.plateau.any()
    assert (switch.blocked_until == bound).all()
    # implicit steps are measured against the explicit h rho they came from
    switch.turned_implicit(np.array([0, 1]), np.array([0.2, STIFF_BOUND]))
    both = np.ones(2, bool)
    for i in range(AUTO_CONFIRM_BACK):
        d = switch.update(cols, length, np.array([0.5, 0.5]), tested, both, it + 10 + i)
    assert d.to_explicit.tolist() == [1]          # 0.5 > 2 x 0.2, < 2 x the bound
    # the power iteration finds the dominant |lambda| of a linear rhs
    model = stiff_model("StiffLinear")()
    from qfit.integrate.rkf45 import BatchRHS
    p = np.array([[300.0], [2e3]])
    rhs = BatchRHS(model, None, p, None)
    x, t, sign = np.array([[0.1], [0.2], [0.3]]), np.zeros(1), np.zeros((0, 1))
    f = model.eval_rhs(t, x, p, np.zeros((0, 1)))
    power = StiffnessSwitch(1, 3)
    rates = [power.power_step(rhs, np.array([0]), t, x, f, sign)[0] for _ in range(12)]
    assert abs(rates[-1] / 2e3 - 1) < 0.02


def test_the_hold_back_is_kept_per_trajectory_in_a_shrunk_working_set():
    """StiffnessSwitch with working-set columns that are not the trajectory
    ids (trajectories 0, 1, 3 retired, the rest permuted): the tests that
    paid count for their trajectory, only tested columns count, a return
    after a phase that paid waits AUTO_BACKOFF, one without it doubles, and
    a phase one paid test short does not start over."""
    from qfit.integrate.failure import (AUTO_BACKOFF, AUTO_CONFIRM_BACK, AUTO_USEFUL,
                                        AUTO_USEFUL_TESTS, STIFF_BOUND, SWITCH_BACK,
                                        StiffnessSwitch)
    switch = StiffnessSwitch(6, 2)
    cols = np.array([5, 2, 4])
    length, tested, implicit = np.ones(3), np.ones(3, bool), np.ones(3, bool)
    switch.returns[:] = 3
    paid = np.array([2 * AUTO_USEFUL * STIFF_BOUND, np.nan, 2 * AUTO_USEFUL * STIFF_BOUND])
    near = np.full(3, 0.5 * SWITCH_BACK * STIFF_BOUND)

    def phase(it, paid_tests):
        """paid_tests tests that paid, then near ones until all return;
        the waits of the trajectories from the last test."""
        for i in range(paid_tests):
            switch.update(cols, length, paid, tested, implicit, it + i)
        it += paid_tests
        for i in range(AUTO_CONFIRM_BACK):
            back = switch.update(cols, length, near, tested, implicit, it + i).to_explicit
        assert sorted(back.tolist()) == [0, 1, 2]
        assert (switch.long_tests == 0).all()
        return switch.blocked_until - (it + AUTO_CONFIRM_BACK - 1)

    wait = phase(100, AUTO_USEFUL_TESTS)
    assert wait[[5, 4]].tolist() == [AUTO_BACKOFF] * 2
    assert wait[2] == 8 * AUTO_BACKOFF                  # no test paid: doubled
    assert phase(300, 0)[5] == 2 * AUTO_BACKOFF
    assert phase(500, AUTO_USEFUL_TESTS - 1)[5] == 4 * AUTO_BACKOFF
    # a column that was not tested does not count, however long its step
    other = StiffnessSwitch(3, 2)
    other.update(np.arange(3), np.ones(3), np.full(3, 1e9), np.array([True, False, True]),
                 np.ones(3, bool), 4)
    assert other.long_tests.tolist() == [1, 0, 1]


def test_a_trajectory_stiff_in_phases_turns_implicit_in_every_phase():
    """ContactStiff with lam = 1e5: stiff in contact, not in the dead zone,
    a dozen phases in 6 s.  With the hold-back doubled after every return,
    RKF4(5) was held at its stability bound for longer in each contact:
    6320 explicit steps against 530 of rodas alone (and MAX_STEPS over 20 s
    of 60 such trajectories)."""
    model = stiff_model("ContactStiff")()
    p = np.array([[40.0], [0.05], [0.3], [1e5], [2.0]])
    x0 = np.array([[1.0], [0.0], [0.0]])
    sol = integrate(model, np.zeros(1), np.full(1, 6.0), x0, p, method="auto",
                    rtol=1e-7, atol=1e-9)
    ref = integrate(model, np.zeros(1), np.full(1, 6.0), x0, p, method="rodas",
                    rtol=1e-7, atol=1e-9)
    steps = sol.steps_by_method
    assert steps["rodas"] > 0
    assert steps["rkf45"] + steps["rodas"] < 2 * ref.steps_by_method["rodas"]
    np.testing.assert_allclose(sol.x_end, ref.x_end, rtol=1e-5, atol=1e-6)


def test_a_stiff_problem_at_a_tight_tolerance_turns_implicit_below_the_bound():
    """StiffLinear (lam = mu = 1e3) at rtol 1e-8: RKF4(5)'s steps are held
    by the error of the stiff components at h rho ~ 1, a third of the
    stability bound, which the test at the bound never saw (37214 explicit
    steps, none implicit, against 834 of rodas alone).  On that plateau a
    trial step 8 times as long decides."""
    model = stiff_model("StiffLinear")()
    x0, p = np.array([[1.0], [0.0], [0.5]]), np.array([[1e3], [1e3]])
    run = {method: integrate(model, np.zeros(1), np.full(1, 40.0), x0, p, rtol=1e-8,
                             atol=1e-10, method=method) for method in ("auto", "rodas")}
    steps = run["auto"].steps_by_method
    assert steps["rodas"] > 0
    assert steps["rkf45"] + steps["rodas"] < 1.3 * run["rodas"].steps_by_method["rodas"]
    np.testing.assert_allclose(run["auto"].x_end, run["rodas"].x_end, rtol=1e-6, atol=1e-8)


def test_a_stiff_model_with_densely_sampled_controls_stays_implicit_through_the_transients():
    """c' = -k (c - u), k = 1e4, u sampled every 0.1 s (random values), rtol
    1e-8: every sample time starts a boundary layer that RODAS5P crosses
    with short steps.  Sent back to RKF4(5) after AUTO_CONFIRM such tests,
    the trajectory took 4895 explicit and 1617 implicit steps over 10 s,
    where rodas alone takes 1820; with AUTO_CONFIRM_BACK it stays implicit."""
    from qfit.integrate.controls import SampledControl
    from test_rodas import DrivenStiff

    values = np.random.default_rng(0).uniform(-1.0, 1.0, 101)
    control = SampledControl([(values, 0.1)])
    args = (DrivenStiff(), np.zeros(1), np.full(1, 10.0), np.zeros((1, 1)), np.array([[1e4]]))
    run = {method: integrate(*args, control=control, rtol=1e-8, atol=1e-10, method=method)
           for method in ("auto", "rodas")}
    steps = run["auto"].steps_by_method
    assert steps["rkf45"] + steps["rodas"] < 1.3 * run["rodas"].steps_by_method["rodas"]
    np.testing.assert_allclose(run["auto"].x_end, run["rodas"].x_end, atol=1e-7)


def test_trials_skip_kinks_on_a_plateau_and_name_their_trajectories(monkeypatch):
    """Seven driven lags (k from 5 to 1e4) with a control sampled every
    0.1 s and ends from 0.5 s to 5 s, so that the working set shrinks: every
    trial step made is one the rules allow (a plateau trial only where 8
    last steps fit before the next sample time and t1; some do not), and
    the trajectories that pass a trial are those with implicit steps."""
    from qfit.integrate import failure, rodas, solve
    from qfit.integrate.controls import SampledControl
    from test_rodas import DrivenStiff

    seen = {"made": 0, "allowed": 0, "no_room": 0, "turned": set(), "in_trial": False}
    trial_steps, rodas_step = solve._Loop.trial_steps, rodas.rodas_step
    turned_implicit = failure.StiffnessSwitch.turned_implicit

    def trial(loop, step, decisions):
        idx = decisions.to_implicit
        reach = step.t[idx] + decisions.trial_factor * step.length[idx]
        room = (reach <= loop.next_kink(step.t[idx])) & (reach <= loop.ws.t1[idx])
        seen["allowed"] += int((room | ~decisions.plateau).sum())
        seen["no_room"] += int((decisions.plateau & ~room).sum())
        seen["in_trial"] = True
        try:
            trial_steps(loop, step, decisions)
        finally:
            seen["in_trial"] = False

    def counted_step(rhs, start, h, mass, *args, **kwargs):
        if seen["in_trial"]:
            seen["made"] += np.size(h)
        return rodas_step(rhs, start, h, mass, *args, **kwargs)

    def turned(switch, traj, ratio):
        seen["turned"] |= set(int(j) for j in traj)
        return turned_implicit(switch, traj, ratio)

    monkeypatch.setattr(solve._Loop, "trial_steps", trial)
    monkeypatch.setattr(rodas, "rodas_step", counted_step)
    monkeypatch.setattr(failure.StiffnessSwitch, "turned_implicit", turned)
    values = np.random.default_rng(0).uniform(-1.0, 1.0, 51)
    k = np.array([[1e4, 5.0, 1e3, 1e4, 300.0, 100.0, 30.0]])
    t1 = np.array([5.0, 1.0, 3.0, 0.5, 4.0, 5.0, 5.0])
    sol = integrate(DrivenStiff(), np.zeros(7), t1, np.zeros((1, 7)), k,
                    control=SampledControl([(values, 0.1)]), rtol=1e-8, atol=1e-10,
                    method="auto")
    assert seen["no_room"] > 0 and seen["made"] == seen["allowed"] > 0
    implicit = {j for j, m in enumerate(sol.method_per_trajectory) if m == "rodas"}
    assert seen["turned"] == implicit and len(implicit) >= 2


def test_crossing_steps_are_redone_by_the_method_that_made_them(monkeypatch):
    """A stiff contact behind a play: trajectories change method back and
    forth, and a step with a crossing is recomputed to the switch time by
    the stepper that made it (its stored slopes are that stepper's), also
    when the stiffness test of the same iteration changes the column."""
    from qfit.integrate import crossing, solve

    made = {}
    step_of = solve._Loop.step

    def step(self):
        made.update(zip(self.ws.cols.tolist(), self.ws.implicit.tolist()))
        return step_of(self)

    redo_of = crossing._redo_steps
    redone = {True: 0, False: 0}
    wrong = []

    def redo(rhs, start, r, t, h):
        for k in r:
            implicit = bool(start.implicit[k])
            redone[implicit] += 1
            if made[int(start.cols[k])] != implicit:
                wrong.append(int(start.cols[k]))
        return redo_of(rhs, start, r, t, h)

    monkeypatch.setattr(solve._Loop, "step", step)
    monkeypatch.setattr(crossing, "_redo_steps", redo)
    n = 60
    rng = np.random.default_rng(0)
    p = np.vstack([np.full(n, 40.0), np.full(n, 0.05), np.full(n, 0.3),
                   10 ** rng.uniform(2.5, 4, n), np.full(n, 2.0)])
    x0 = np.vstack([rng.uniform(0.5, 1.5, n), np.zeros(n), np.zeros(n)])
    sol = integrate(stiff_model("ContactStiff")(), np.zeros(n), np.full(n, 20.0), x0, p,
                    method="auto", rtol=1e-7, atol=1e-9)
    assert redone[True] > 0 and redone[False] > 0
    assert sol.steps_by_method["rodas"] > 0
    assert wrong == []
