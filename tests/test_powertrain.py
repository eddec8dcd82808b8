"""Built-in powertrain models: names, units, power balance, plays, switches,
the reduced model as a limit of the full one, and the eigenfrequencies of the
default parameter sets (seed Tab. 5.6 / 5.7)."""

import numpy as np
import pytest

from qfit.analysis import eig_analysis
from qfit.errors import ModelError
from qfit.models.powertrain import (GEARBOX_LOSS, TRANSMISSION_LOSS, Powertrain,
                                    SmallPowertrain)

RPM = 60.0 / (2.0 * np.pi)
ZERO_LOSS_CONSTANTS = dict(d_mot=0.0, d_dmf1=0.0, l2_g=0.0, l1_g=0.0, l0_g=0.0,
                           l2_tr=0.0, l1_tr=0.0, l0_tr=0.0, beta=0.0)


def lossless_full():
    m = Powertrain()
    p = m.param_vector(p_d_mot=0.0, p_d_dmf=0.0, p_d_dmf1=0.0, p_d_dmf2=0.0,
                       p_eta_g=1.0, p_d_cs=0.0, p_d_ad=0.0, p_eta_tr=1.0,
                       p_d_ss=0.0, p_d_wh=0.0, p_mu_roll=0.0, p_A_car=0.0,
                       p_beta=0.0, p_l2_g=0.0, p_l1_g=0.0, p_l0_g=0.0,
                       p_l2_tr=0.0, p_l1_tr=0.0, p_l0_tr=0.0)
    return m, p


def lossless_small():
    m = SmallPowertrain(**ZERO_LOSS_CONSTANTS)
    p = m.param_vector(p_eta_g=1.0, p_eta_tr=1.0, p_d_dmf=0.0, p_d_dmf2=0.0,
                       p_d_ss=0.0, p_d_wh=0.0, p_mu_roll=0.0, p_A_car=0.0)
    return m, p


def named(model, p, const=None):
    """name (without prefix) -> value, from the parameter vector and constants."""
    d = dict(model.constants)
    d.update({n[2:]: v for n, v in zip(model.params, p)})
    return d


def dead(phi, a):
    return phi - np.clip(phi, -a, a)


def random_states(model, p, n, rng):
    """Random forward-driving states, torsions spanning plays and end stop."""
    c = named(model, p)
    w2 = rng.uniform(80.0, 450.0, n)
    w1 = w2 + rng.normal(0.0, 15.0, n)
    w_ad = w2 / c["i_g"] * (1.0 + rng.normal(0.0, 0.03, n))
    w_wh = (w_ad if "x_w_ad" in model.states else w2 / c["i_g"]) / c["i_tr"] \
        * (1.0 + rng.normal(0.0, 0.03, n))
    v = c["r_tyre"] * w_wh * (1.0 - rng.uniform(-0.08, 0.15, n))
    vals = dict(x_w_dmf1=w1, x_w_dmf2=w2, x_w_ad=w_ad, x_w_wh=w_wh, x_v_car=v,
                x_dphi_dmf=rng.uniform(-0.8, 0.8, n),        # beyond +-dphi_max
                x_dphi_ad=rng.uniform(-0.05, 0.05, n),
                x_dphi_wh=rng.uniform(-0.04, 0.04, n))
    x = np.array([vals[s] for s in model.states])
    u = rng.uniform(-150.0, 350.0, (1, n))
    return x, u


def power_terms(model, p, x, u):
    """(input power, rate of kinetic + elastic + potential energy, tyre slip
    power) from rhs, with the elastic torques computed here from the state."""
    n = x.shape[1]
    t = np.zeros(n)
    P = np.repeat(p[:, None], n, axis=1)
    sign = model.sign_of(t, x, P, u)
    f = model.eval_rhs(t, x, P, u, sign)
    c = named(model, p)
    s = dict(zip(model.states, x))
    d = dict(zip(model.states, f))
    phi = s["x_dphi_dmf"]
    t_dmf = (np.where(phi > 0, c["k_dmf_p"], c["k_dmf_m"]) * dead(phi, c["p_dmf"])
             + c["k_stop"] * dead(phi, c["dphi_max"]))
    t_ss = c["c_ss"] * dead(s["x_dphi_wh"], c["p_ss"])
    m = c["m_car"]
    rate = ((c["J_mot"] + c["J_dmf1"]) * s["x_w_dmf1"] * d["x_w_dmf1"]
            + c["J_dmf2"] * s["x_w_dmf2"] * d["x_w_dmf2"]
            + c["J_wh"] * s["x_w_wh"] * d["x_w_wh"]
            + m * s["x_v_car"] * d["x_v_car"]
            + t_dmf * d["x_dphi_dmf"] + t_ss * d["x_dphi_wh"]
            + m * c["g"] * np.sin(c["beta"]) * s["x_v_car"])
    if "x_w_ad" in s:
        rate = rate + (c["J_ad"] * s["x_w_ad"] * d["x_w_ad"]
                       + c["c_cs"] * s["x_dphi_ad"] * d["x_dphi_ad"])
    # tyre: F_acc from (2.12) with the model's own acceleration
    r, w, v = c["r_tyre"], s["x_w_wh"], s["x_v_car"]
    slip = (r * w - v) / (r * w)
    mu = c["mu_max"] * np.sin(c["c_pac"] * np.arctan(c["b_pac"] * slip))
    f_stat = m * c["g"] * (c["l_f"] / c["l_wb"] * np.cos(c["beta"])
                           + c["h_mc"] / c["l_wb"] * np.sin(c["beta"]))
    f_acc = (f_stat + m * d["x_v_car"] * c["h_mc"] / c["l_wb"]) * mu
    return u[0] * s["x_w_dmf1"], rate, f_acc * (r * w - v)


# -- names and units ----------------------------------------------------------
def test_small_powertrain_names_follow_listing_a2():
    m = SmallPowertrain()
    assert m.n_states == 6 and m.states[0] == "x_w_dmf2" and m.states[-1] == "x_dphi_dmf"
    assert m.n_params == 20 and m.params[0] == "p_i_g" and m.params[-1] == "p_J_dmf1"
    assert m.controls == ("u_M_mot",)
    assert m.outputs == ("z_M_cs", "z_M_ss", "z_a_car", "z_n_cs", "z_n_mot",
                         "z_n_ss", "z_v_car", "z_v_wh")
    assert m.units["x_w_dmf2"] == "rad/s" and m.units["x_dphi_dmf"] == "rad"
    assert m.units["p_J_dmf1"] == "kg m^2" and m.units["u_M_mot"] == "Nm"
    assert m.default_params["p_i_g"] == 1.6          # Listing A.2, fixed


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_every_name_has_a_unit_and_a_default(cls):
    m = cls()
    for name in m.states + m.params + m.controls + m.outputs:
        assert m.units.get(name), name
    assert set(m.default_params) == set(m.params)
    assert set(m.default_states) == set(m.states)
    assert {m.units[o] for o in m.outputs} == {"Nm", "m/s^2", "rpm", "km/h"}
    assert len(set(m.states)) == m.n_states and len(set(m.params)) == m.n_params


def test_full_model_defaults_use_the_seed_loss_tables():
    d = Powertrain.default_params
    assert (d["p_l2_g"], d["p_l1_g"], d["p_l0_g"]) == GEARBOX_LOSS[3]
    assert (d["p_l2_tr"], d["p_l1_tr"], d["p_l0_tr"]) == TRANSMISSION_LOSS
    assert Powertrain().n_states == 8


def test_unknown_constant_and_parameter_are_model_errors():
    with pytest.raises(ModelError, match="unknown constant.*nope"):
        SmallPowertrain(nope=1.0)
    with pytest.raises(ModelError, match="unknown parameter.*p_nope"):
        Powertrain().param_vector(p_nope=1.0)
    # constants are per instance
    assert SmallPowertrain(beta=0.1).constants["beta"] == 0.1
    assert SmallPowertrain().constants["beta"] == 0.0


# -- power balance --------------------------------------------------------------
@pytest.mark.parametrize("make", [lossless_full, lossless_small])
def test_lossless_power_balance(make):
    model, p = make()
    x, u = random_states(model, p, 200, np.random.default_rng(7))
    p_in, rate, p_slip = power_terms(model, p, x, u)
    scale = np.abs(p_in) + np.abs(rate) + np.abs(p_slip)
    # kinetic + spring energy changes by exactly input power minus tyre slip
    np.testing.assert_array_less(np.abs(p_in - p_slip - rate), 1e-10 * scale)
    assert np.all(p_slip >= 0)      # Pacejka with c_pac < 2 only dissipates
    assert np.ptp(rate) > 1e3       # the states are not trivial


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
@pytest.mark.parametrize("beta", [0.0, 0.05])
def test_dissipation_nonnegative_with_losses(cls, beta):
    model = cls(beta=beta) if cls is SmallPowertrain else cls()
    p = (model.param_vector(p_beta=beta) if cls is Powertrain
         else model.param_vector())
    x, u = random_states(model, p, 400, np.random.default_rng(11))
    p_in, rate, p_slip = power_terms(model, p, x, u)
    dissipation = p_in - rate
    assert np.all(dissipation >= p_slip - 1e-9 * np.abs(p_in))
    assert np.all(dissipation > 0)


def test_seed_form_of_efficiency_switch_would_create_energy():
    """The power test has teeth: the seed's branch assignment of (2.5b)
    (coast formula in traction) makes the gearbox a power source."""
    model, p = lossless_full()
    p = p.copy()
    p[model.params.index("p_eta_g")] = 0.9
    x, u = random_states(model, p, 200, np.random.default_rng(3))
    n = x.shape[1]
    P = np.repeat(p[:, None], n, axis=1)
    sign = model.sign_of(np.zeros(n), x, P, u)
    good = model.eval_rhs(np.zeros(n), x, P, u, sign)
    sign[model.switches.index("gb_dir")] *= -1
    bad = model.eval_rhs(np.zeros(n), x, P, u, sign)
    J2 = p[model.params.index("p_J_dmf2")]
    w2 = x[model.states.index("x_w_dmf2")]
    k = model.states.index("x_w_dmf2")
    # power lost in the gearbox = -J2 w2 (w2' - w2'_ideal); with eta < 1 it is
    # >= 0 for the right branch and < 0 for the swapped one somewhere
    p[model.params.index("p_eta_g")] = 1.0
    ideal = model.eval_rhs(np.zeros(n), x, np.repeat(p[:, None], n, axis=1), u,
                           model.sign_of(np.zeros(n), x, P, u))
    loss_good = -J2 * w2 * (good[k] - ideal[k])
    loss_bad = -J2 * w2 * (bad[k] - ideal[k])
    assert np.all(loss_good >= -1e-9) and np.any(loss_good > 1.0)
    assert np.all(loss_bad <= 1e-9) and np.any(loss_bad < -1.0)


# -- plays, end stop and direction switches ------------------------------------
def _point(model, **values):
    x = model.state_vector(**values)
    return x[:, None]


def _spring_torque_dmf(model, p, phi, sign_mod=None):
    """M_spring read back from the primary-side equation (2.18a) at
    omega_dmf1 = omega_dmf2 (no damping torque), for torsions phi."""
    n = len(phi)
    x = np.repeat(_point(model), n, axis=1)
    x[model.states.index("x_dphi_dmf")] = phi
    P = np.repeat(p[:, None], n, axis=1)
    u = np.full((1, n), 50.0)
    sign = model.sign_of(np.zeros(n), x, P, u)
    if sign_mod is not None:
        sign = sign_mod(sign)
    f = model.eval_rhs(np.zeros(n), x, P, u, sign)
    c = named(model, p)
    w1 = x[model.states.index("x_w_dmf1")]
    j1 = c["J_mot"] + c["J_dmf1"]
    return u[0] - (c["d_mot"] + c["d_dmf1"]) * w1 - j1 * f[model.states.index("x_w_dmf1")]


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_dmf_play_and_end_stop(cls):
    model = cls()
    p = model.param_vector()
    c = named(model, p)
    a, amax, kp, km, ks = c["p_dmf"], c["dphi_max"], c["k_dmf_p"], c["k_dmf_m"], c["k_stop"]
    phi = np.array([-0.9 * a, 0.0, 0.5 * a, 0.99 * a, a + 0.01, -a - 0.02,
                    amax + 0.01, -amax - 0.03])
    torque = _spring_torque_dmf(model, p, phi)
    expected = [0, 0, 0, 0, kp * 0.01, -km * 0.02,
                kp * (amax + 0.01 - a) + ks * 0.01, -km * (amax + 0.03 - a) - ks * 0.03]
    np.testing.assert_allclose(torque, expected, rtol=1e-9, atol=1e-9)
    # continuity: at each edge both modes of that switch give the same rhs
    for k, edge in [(0, a), (1, -a), (2, amax), (3, -amax)]:
        plus = _spring_torque_dmf(model, p, np.array([edge]),
                                  lambda s, k=k: np.where(np.arange(len(s))[:, None] == k, 1.0, s))
        minus = _spring_torque_dmf(model, p, np.array([edge]),
                                   lambda s, k=k: np.where(np.arange(len(s))[:, None] == k, -1.0, s))
        assert plus[0] == pytest.approx(minus[0], abs=1e-9)
    # switching functions change sign exactly at the edges
    x = np.repeat(_point(model), 8, axis=1)
    eps = 1e-9
    x[model.states.index("x_dphi_dmf")] = [a - eps, a + eps, -a - eps, -a + eps,
                                          amax - eps, amax + eps, -amax - eps, -amax + eps]
    sigma = model.eval_switch(np.zeros(8), x, np.repeat(p[:, None], 8, axis=1),
                              np.zeros((1, 8)))
    for k in range(4):
        assert np.sign(sigma[k, 2 * k]) != np.sign(sigma[k, 2 * k + 1])


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_side_shaft_play(cls):
    model = cls()
    p = model.param_vector()
    c = named(model, p)
    a = c["p_ss"]
    phi = np.array([-0.5 * a, 0.0, 0.9 * a, a + 0.004, -a - 0.002, a, -a])
    n = len(phi)
    # side shaft ends at the same speed: no damping torque, M_ss = k_ss(phi)
    x = np.repeat(_point(model), n, axis=1)
    x[model.states.index("x_dphi_wh")] = phi
    P = np.repeat(p[:, None], n, axis=1)
    u = np.full((1, n), 80.0)
    sign = model.sign_of(np.zeros(n), x, P, u)
    m_ss = model.eval_output(np.zeros(n), x, P, u, sign)[model.outputs.index("z_M_ss")]
    np.testing.assert_allclose(m_ss, c["c_ss"] * np.array([0, 0, 0, 0.004, -0.002, 0, 0]),
                               rtol=1e-9, atol=1e-9)
    # continuity at the edges (last two points sit exactly on them)
    for k, col in [(model.switches.index("ss_play_p"), 5),
                   (model.switches.index("ss_play_m"), 6)]:
        s_plus, s_minus = sign[:, col:col + 1].copy(), sign[:, col:col + 1].copy()
        s_plus[k], s_minus[k] = 1.0, -1.0
        args = (np.zeros(1), x[:, col:col + 1], P[:, :1], u[:, :1])
        np.testing.assert_allclose(model.eval_rhs(*args, s_plus), model.eval_rhs(*args, s_minus),
                                   rtol=1e-12, atol=1e-12)
        sig = model.eval_switch(*args)[k, 0]
        assert sig == pytest.approx(0.0, abs=1e-15)
    sigma = model.eval_switch(np.zeros(n), x, P, u)
    k_p, k_m = model.switches.index("ss_play_p"), model.switches.index("ss_play_m")
    np.testing.assert_array_equal(np.sign(sigma[k_p, :5]), [-1, -1, -1, 1, -1])
    np.testing.assert_array_equal(np.sign(sigma[k_m, :5]), [1, 1, 1, 1, -1])


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_direction_switches_are_the_transmitted_torques(cls):
    model = cls()
    p = model.param_vector()
    x, u = random_states(model, p, 50, np.random.default_rng(5))
    n = x.shape[1]
    P = np.repeat(p[:, None], n, axis=1)
    sign = model.sign_of(np.zeros(n), x, P, u)
    z = model.eval_output(np.zeros(n), x, P, u, sign)
    sigma = model.eval_switch(np.zeros(n), x, P, u)
    np.testing.assert_allclose(sigma[model.switches.index("gb_dir")],
                               z[model.outputs.index("z_M_cs")], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(sigma[model.switches.index("tr_dir")],
                               z[model.outputs.index("z_M_ss")], rtol=1e-12, atol=1e-9)
    # where the transmitted torque is zero both efficiency branches agree:
    # put the side shaft inside its play with matching end speeds (M_ss = 0)
    c = named(model, p)
    x = x[:, :1].copy()
    x[model.states.index("x_dphi_wh")] = 0.0
    w_tr = (x[model.states.index("x_w_ad")] / c["i_tr"] if "x_w_ad" in model.states
            else x[model.states.index("x_w_dmf2")] / (c["i_g"] * c["i_tr"]))
    x[model.states.index("x_w_wh")] = w_tr
    s = model.sign_of(np.zeros(1), x, P[:, :1], u[:, :1])
    k = model.switches.index("tr_dir")
    s2 = s.copy()
    s2[k] *= -1
    np.testing.assert_allclose(model.eval_rhs(np.zeros(1), x, P[:, :1], u[:, :1], s),
                               model.eval_rhs(np.zeros(1), x, P[:, :1], u[:, :1], s2),
                               rtol=1e-13, atol=1e-12)


# -- outputs, consistency, vectorisation --------------------------------------
@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_outputs_in_user_units(cls):
    model = cls()
    p = model.param_vector()
    x, u = random_states(model, p, 20, np.random.default_rng(2))
    n = x.shape[1]
    P = np.repeat(p[:, None], n, axis=1)
    sign = model.sign_of(np.zeros(n), x, P, u)
    z = dict(zip(model.outputs, model.eval_output(np.zeros(n), x, P, u, sign)))
    f = dict(zip(model.states, model.eval_rhs(np.zeros(n), x, P, u, sign)))
    s = dict(zip(model.states, x))
    c = named(model, p)
    np.testing.assert_allclose(z["z_n_mot"], s["x_w_dmf1"] * 60 / (2 * np.pi), rtol=1e-14)
    np.testing.assert_allclose(z["z_n_cs"], s["x_w_dmf2"] / c["i_g"] * RPM, rtol=1e-14)
    w_ad = s["x_w_ad"] if "x_w_ad" in s else s["x_w_dmf2"] / c["i_g"]
    np.testing.assert_allclose(z["z_n_ss"], w_ad / c["i_tr"] * RPM, rtol=1e-14)
    np.testing.assert_allclose(z["z_v_car"], s["x_v_car"] * 3.6, rtol=1e-14)
    np.testing.assert_allclose(z["z_v_wh"], c["r_tyre"] * s["x_w_wh"] * 3.6, rtol=1e-14)
    np.testing.assert_allclose(z["z_a_car"], f["x_v_car"], rtol=1e-14)
    # 3000 rpm is 314.16 rad/s; 100 km/h is 27.78 m/s
    x1 = _point(model, x_w_dmf1=3000 / RPM, x_v_car=100 / 3.6)
    z1 = model.eval_output(np.zeros(1), x1, p[:, None], [[0.0]],
                           model.sign_of(np.zeros(1), x1, p[:, None], [[0.0]]))
    assert z1[model.outputs.index("z_n_mot"), 0] == pytest.approx(3000.0, rel=1e-14)
    assert z1[model.outputs.index("z_v_car"), 0] == pytest.approx(100.0, rel=1e-14)


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_car_acceleration_solves_the_implicit_load_transfer(cls):
    """(2.15), not (2.18h): m a = (F_stat + m a h/l) mu(s) - F_res."""
    model = cls()
    p = model.param_vector()
    x, u = random_states(model, p, 30, np.random.default_rng(4))
    n = x.shape[1]
    P = np.repeat(p[:, None], n, axis=1)
    f = model.eval_rhs(np.zeros(n), x, P, u, model.sign_of(np.zeros(n), x, P, u))
    c = named(model, p)
    s = dict(zip(model.states, x))
    a = f[model.states.index("x_v_car")]
    r, w, v, m = c["r_tyre"], s["x_w_wh"], s["x_v_car"], c["m_car"]
    mu = c["mu_max"] * np.sin(c["c_pac"] * np.arctan(c["b_pac"] * (r * w - v) / (r * w)))
    f_stat = m * c["g"] * c["l_f"] / c["l_wb"]
    f_res = c["mu_roll"] * m * c["g"] + 0.5 * c["rho_air"] * c["A_car"] * c["c_w"] * v**2
    np.testing.assert_allclose(m * a, (f_stat + m * a * c["h_mc"] / c["l_wb"]) * mu - f_res,
                               rtol=1e-11, atol=1e-8)


def test_small_model_is_the_stiff_cardan_limit_of_the_full_one():
    full, small = Powertrain(), SmallPowertrain()
    pf = full.param_vector(p_d_ad=0.0)
    ps = small.param_vector()
    xs, u = random_states(small, ps, 40, np.random.default_rng(9))
    n = xs.shape[1]
    Ps = np.repeat(ps[:, None], n, axis=1)
    sign_s = small.sign_of(np.zeros(n), xs, Ps, u)
    fs = dict(zip(small.states, small.eval_rhs(np.zeros(n), xs, Ps, u, sign_s)))
    m_tr = small.eval_output(np.zeros(n), xs, Ps, u, sign_s)[small.outputs.index("z_M_cs")]
    # full state: axle drive turning with the gearbox, cardan torque = M_tr
    s = dict(zip(small.states, xs))
    c = named(full, pf)
    vals = dict(s, x_w_ad=s["x_w_dmf2"] / c["i_g"], x_dphi_ad=m_tr / c["c_cs"])
    xf = np.array([vals[k] for k in full.states])
    Pf = np.repeat(pf[:, None], n, axis=1)
    ff = dict(zip(full.states, full.eval_rhs(np.zeros(n), xf, Pf, u,
                                             full.sign_of(np.zeros(n), xf, Pf, u))))
    for name in small.states:
        np.testing.assert_allclose(ff[name], fs[name], rtol=1e-10, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(ff["x_w_ad"], 0.0, atol=1e-8)   # massless limit holds
    np.testing.assert_allclose(ff["x_dphi_ad"], 0.0, atol=1e-12)


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_batch_equals_columns(cls):
    model = cls()
    p = model.param_vector()
    x, u = random_states(model, p, 6, np.random.default_rng(8))
    P = np.repeat(p[:, None], 6, axis=1) * np.random.default_rng(1).uniform(0.9, 1.1, (len(p), 6))
    sign = model.sign_of(np.zeros(6), x, P, u)
    batch = model.eval_rhs(np.zeros(6), x, P, u, sign)
    for j in range(6):
        col = model.eval_rhs(np.zeros(1), x[:, j:j + 1], P[:, j:j + 1], u[:, j:j + 1],
                             sign[:, j:j + 1])
        np.testing.assert_array_equal(batch[:, j:j + 1], col)


@pytest.mark.parametrize("cls", [Powertrain, SmallPowertrain])
def test_quasi_steady_state(cls):
    model = cls()
    p = model.param_vector()
    x, sign = model.quasi_steady_state(15.0, 100.0, p)
    f = dict(zip(model.states, model.eval_rhs(np.zeros(1), x[:, None], p[:, None],
                                              [[100.0]], sign[:, None])[:, 0]))
    s = dict(zip(model.states, x))
    assert s["x_v_car"] == 15.0
    for name in model.states:
        if name.startswith("x_dphi"):
            assert abs(f[name]) < 1e-9, name           # torsions at rest
    c = named(model, p)
    i_tot = c["i_g"] * c["i_tr"]
    assert f["x_w_dmf1"] == pytest.approx(i_tot * f["x_w_wh"], rel=1e-7)
    slip = 1.0 - s["x_v_car"] / (c["r_tyre"] * s["x_w_wh"])
    assert 0.0 < slip < 0.05                              # constant drive slip
    assert f["x_w_wh"] * c["r_tyre"] * (1.0 - slip) == pytest.approx(f["x_v_car"], rel=1e-7)
    assert 0.0 < f["x_v_car"] < 3.0                     # accelerating moderately
    # traction: both plays engaged on the + side, both torques positive
    for k in ("dmf_play_p", "ss_play_p", "gb_dir", "tr_dir"):
        assert sign[model.switches.index(k)] == 1.0


# -- eigenvalues of the default parameter sets (seed Tab. 5.6 / 5.7) ----------
def _modes(model, v=15.0, torque=100.0):
    p = model.param_vector()
    x, sign = model.quasi_steady_state(v, torque, p)
    lin, summary = eig_analysis(model, 0.0, x, p, [torque], sign)
    return lin, summary


def test_default_eigenfrequencies_near_the_seed():
    full_lin, full = _modes(Powertrain())
    small_lin, small = _modes(SmallPowertrain())
    f_full = sorted(c.frequency_hz[0] for c in full.oscillations)
    f_small = sorted(c.frequency_hz[0] for c in small.oscillations)
    # full model: Tab. 5.6 has 3.3-4.5 Hz and 10.9-16.1 Hz; cardan overdamped
    assert len(f_full) == 2
    assert 2.0 < f_full[0] < 6.0 and 9.0 < f_full[1] < 25.0
    # reduced model: Tab. 5.7 has 4.5-5.2 Hz and 15.8-20.8 Hz
    assert len(f_small) == 2
    assert 2.0 < f_small[0] < 6.0 and 9.0 < f_small[1] < 25.0
    # removing J_ad and the cardan compliance raises both (Tab. 5.6 -> 5.7)
    assert f_small[0] > f_full[0] and f_small[1] > f_full[1]
    for c in full.oscillations + small.oscillations:
        assert 0.05 < c.damping[0] < 0.7
    # stiffness: the full model has real eigenvalues far below the reduced one's
    fastest = lambda lin: np.max(np.abs(lin.eigenvalues))
    assert fastest(full_lin) > fastest(small_lin)
    # the slow mode (rolling car against air drag): decay constant ~ 1e2 s
    slow = min(full.real, key=lambda c: abs(c.eigenvalue[0]))
    assert 30.0 < slow.decay_constant_s[0] < 300.0
