"""Built-in powertrain models of the seed (chapter 2 and section 5.5.3).

Two models of a rear-wheel-drive car in a fixed gear, driven by the measured
effective engine torque:

* :class:`Powertrain` -- the full 8-state model of eq. (2.18): engine, dual-mass
  flywheel (DMF) with play, direction-dependent spring and end stop, gearbox,
  elastic cardan shaft, axle drive, transmission (differential), side shaft
  with play, wheel, Pacejka tyre slip, rolling/air/downhill resistance.
* :class:`SmallPowertrain` -- the reduced 6-state model of (5.54)-(5.56)
  without cardan shaft and axle drive, named as in the seed's Listing A.2.

Both are written in SI units inside (rad, rad/s, Nm, kg, m, s); the outputs are
in the units of the seed's Tab. 2.3 (rpm, km/h, Nm, m/s^2).  Note that the
seed's Tab. 2.4 quotes angles in degrees (Nm/deg, Nm s/deg); here every angle
is in rad.

Non-differentiabilities are implicit switches, not smoothed (seed 2.2): the
integrator owns the mode vector ``sign`` and the models only read it.

==========  ===============================  ==========================
switch      switching function sigma         mode +1 / -1 means
==========  ===============================  ==========================
dmf_play_p  dphi_dmf - p_dmf                 spring k+ engaged / not
dmf_play_m  dphi_dmf + p_dmf                 not / spring k- engaged
dmf_stop_p  dphi_dmf - dphi_max              end stop hit / not
dmf_stop_m  dphi_dmf + dphi_max              not / end stop hit
ss_play_p   dphi_wh - p_ss                   side shaft engaged / not
ss_play_m   dphi_wh + p_ss                   not / side shaft engaged
gb_dir      M_cs (full), M_tr (reduced)      traction / coast (eta_g)
tr_dir      M_ss                             traction / coast (eta_tr)
==========  ===============================  ==========================

With this encoding a play of half-width a is
``k (phi - a)`` if sign_p > 0, ``k (phi + a)`` if sign_m < 0, else 0 --
continuous at both edges.  The end stop adds a stiff spring ``k_stop`` beyond
``+-dphi_max`` (the piecewise-linear version of the second term of (2.17)).
Every switch is continuous in the state: at a play or stop edge the spring
torque is zero on both sides, and at a direction change the transmitted torque
is zero, so both efficiency branches agree.  No switch needs a state jump.

The synthetic defaults describe a mid-size rear-wheel-drive sedan (about
1.6 t, 0.31 m tyres) in 3rd gear (i_g = 1.6 as in Listing A.2, gearbox loss
polynomial of Tab. 2.1 "3rd", transmission loss of Tab. 2.2).  The seed does
not publish its estimates (non-disclosure); these values are plausible
textbook magnitudes chosen so that the eigenvalue analysis reproduces the
oscillation modes of the seed's Tab. 5.6 / 5.7 (see the class docstrings).

Validity: forward driving, omega > 0 and v_car > 0 (the slip (2.14) is
singular at omega_wh = 0; drag losses, rolling resistance and the loss
polynomials are written for forward rotation, as in the seed).
"""

from __future__ import annotations

import numpy as np

from qfit.models.base import Model

__all__ = ["Powertrain", "SmallPowertrain", "GEARBOX_LOSS", "TRANSMISSION_LOSS",
           "RPM_PER_RAD_S", "KMH_PER_M_S"]

#: rad/s -> 1/min
RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)
#: m/s -> km/h
KMH_PER_M_S = 3.6

#: Tab. 2.1: gearbox loss polynomial (lambda_2 [Nm/rpm^2], lambda_1 [Nm/rpm],
#: lambda_0 [Nm]) per gear, for (2.16) with the speed in rpm.
GEARBOX_LOSS = {
    1: (1.88e-8, 4.54e-6, 2.3859e-1),
    2: (2.06e-8, -2.3284e-6, 3.0905e-1),
    3: (2.2916e-8, -4.5643e-6, 3.7377e-1),
    4: (2.95e-8, 2.96e-6, 4.1826e-1),
}
#: Tab. 2.2: transmission (axle drive) loss polynomial coefficients.
TRANSMISSION_LOSS = (6.1535e-8, -1.4246e-7, 9.0689e-1)

_SWITCHES = ("dmf_play_p", "dmf_play_m", "dmf_stop_p", "dmf_stop_m",
             "ss_play_p", "ss_play_m", "gb_dir", "tr_dir")
_OUTPUTS = ("z_M_cs", "z_M_ss", "z_a_car", "z_n_cs", "z_n_mot", "z_n_ss",
            "z_v_car", "z_v_wh")
_OUTPUT_UNITS = {"z_M_cs": "Nm", "z_M_ss": "Nm", "z_a_car": "m/s^2",
                 "z_n_cs": "rpm", "z_n_mot": "rpm", "z_n_ss": "rpm",
                 "z_v_car": "km/h", "z_v_wh": "km/h"}

# Synthetic physical values shared by both models (SI, angles in rad).
_PHYS = {
    "d_mot": 0.01,      # Nm s/rad  engine friction (2.1b)
    "J_mot": 0.15,      # kg m^2    engine
    "d_dmf": 5.0,       # Nm s/rad  DMF spring damping (2.4b)
    "d_dmf1": 0.0,      # Nm s/rad  DMF primary friction (the seed's estimate hit 0)
    "d_dmf2": 0.01,     # Nm s/rad  DMF secondary friction
    "J_dmf1": 0.10,     # kg m^2    DMF primary (Listing A.2 initial value)
    "J_dmf2": 0.065,    # kg m^2    DMF secondary + clutch + gearbox input
    "k_dmf_p": 500.0,   # Nm/rad    DMF spring, traction side (k+)
    "k_dmf_m": 340.0,   # Nm/rad    DMF spring, coast side (k-)
    "p_dmf": 0.005,     # rad       DMF play (half-width)
    "dphi_max": 0.60,   # rad       DMF end stop
    "k_stop": 2.0e4,    # Nm/rad    end-stop stiffness (k_2 of (2.17))
    "eta_g": 0.97,      # -         gearbox efficiency
    "i_g": 1.6,         # -         gearbox ratio (Listing A.2)
    "c_cs": 8.0e3,      # Nm/rad    cardan shaft stiffness
    "d_cs": 45.0,       # Nm s/rad  cardan shaft damping
    "d_ad": 0.01,       # Nm s/rad  axle drive friction
    "J_ad": 0.08,       # kg m^2    cardan shaft + axle drive pinion
    "eta_tr": 0.97,     # -         transmission (axle drive) efficiency
    "i_tr": 3.07,       # -         axle ratio
    "c_ss": 7.5e3,      # Nm/rad    side shafts (both, single-track)
    "d_ss": 8.0,        # Nm s/rad  side shaft damping
    "p_ss": 0.003,      # rad       side shaft play (half-width)
    "d_wh": 0.5,        # Nm s/rad  wheel bearing friction
    "J_wh": 2.0,        # kg m^2    both rear wheels
    "mu_roll": 0.012,   # -         rolling resistance coefficient
    "r_tyre": 0.31,     # m         rear tyre radius
    "mu_max": 1.0,      # -         Pacejka peak traction
    "b_pac": 10.0,      # -         Pacejka b
    "c_pac": 1.6,       # -         Pacejka c
    "A_car": 2.2,       # m^2       frontal area
    "c_w": 0.28,        # -         drag coefficient
    "h_mc": 0.55,       # m         centre of mass height
    "l_wb": 2.76,       # m         wheelbase
    "l_f": 1.30,        # m         front axle to centre of mass
    "m_car": 1600.0,    # kg        car mass during the measurement
    "beta": 0.0,        # rad       road slope
    "rho_air": 1.2,     # kg/m^3    air density
    "g": 9.81,          # m/s^2
    "l2_g": GEARBOX_LOSS[3][0], "l1_g": GEARBOX_LOSS[3][1], "l0_g": GEARBOX_LOSS[3][2],
    "l2_tr": TRANSMISSION_LOSS[0], "l1_tr": TRANSMISSION_LOSS[1],
    "l0_tr": TRANSMISSION_LOSS[2],
}

_PHYS_UNITS = {
    "d_mot": "Nm s/rad", "J_mot": "kg m^2", "d_dmf": "Nm s/rad",
    "d_dmf1": "Nm s/rad", "d_dmf2": "Nm s/rad", "J_dmf1": "kg m^2",
    "J_dmf2": "kg m^2", "k_dmf_p": "Nm/rad", "k_dmf_m": "Nm/rad", "p_dmf": "rad",
    "dphi_max": "rad", "k_stop": "Nm/rad", "eta_g": "-", "i_g": "-",
    "c_cs": "Nm/rad", "d_cs": "Nm s/rad", "d_ad": "Nm s/rad", "J_ad": "kg m^2",
    "eta_tr": "-", "i_tr": "-", "c_ss": "Nm/rad", "d_ss": "Nm s/rad",
    "p_ss": "rad", "d_wh": "Nm s/rad", "J_wh": "kg m^2", "mu_roll": "-",
    "r_tyre": "m", "mu_max": "-", "b_pac": "-", "c_pac": "-", "A_car": "m^2",
    "c_w": "-", "h_mc": "m", "l_wb": "m", "l_f": "m", "m_car": "kg",
    "beta": "rad", "rho_air": "kg/m^3", "g": "m/s^2",
    "l2_g": "Nm/rpm^2", "l1_g": "Nm/rpm", "l0_g": "Nm",
    "l2_tr": "Nm/rpm^2", "l1_tr": "Nm/rpm", "l0_tr": "Nm",
}


# -- shared building blocks (all vectorised over the batch) -------------------
# The mode arrives as boolean masks: ``engaged_p = sign_p > 0`` and
# ``engaged_m = sign_m < 0`` (computed once per call for all switches).
# Parameters are rows of p (arrays) or fixed constants (floats); a constant
# factor of exactly 1 (or term of exactly 0) is skipped, which is exact.
def _play_spring(phi, play, engaged_p, engaged_m, k_p, k_m):
    """Spring with play, mode from the masks: k_p (phi - play) when engaged on
    the + side (takes precedence), k_m (phi + play) on the - side, 0 inside
    the play.  Bitwise the same as the nested selection of the products."""
    if k_p is k_m:
        return k_p * np.where(engaged_p, phi - play, np.where(engaged_m, phi + play, 0.0))
    k = np.where(engaged_p, k_p, np.where(engaged_m, k_m, 0.0))
    return k * np.where(engaged_p, phi - play, phi + play)


def _dead_zone(phi, play):
    """phi reduced by the play: the same piecewise-linear function as
    :func:`_play_spring` with unit stiffness, but evaluated from the state.
    Only used inside switching functions (which have no mode argument); it is
    continuous, so both modes agree on it at every edge."""
    return phi - np.clip(phi, -play, play)


def _loss(omega, l2, l1, l0):
    """Loss torque polynomial (2.16) in Nm, speed in rpm."""
    n = RPM_PER_RAD_S * omega
    return (l2 * n + l1) * n + l0


def _reflect(torque, traction, i, eta, loss):
    """Torque at the input of a ratio-i stage with efficiency eta that delivers
    ``torque`` at its output (consistent form of (2.5b)/(2.8b), see the model
    docstrings): traction (mask ``traction``) needs torque/(i eta), coast
    returns eta torque / i; the drag loss always brakes the (forward) input."""
    return np.where(traction, torque / (i * eta), eta * torque / i) + loss


def _is_const(value, c):
    return isinstance(value, float) and value == c


def _car(omega_wh, v, r, m, mu_max, b, c, mu_roll, A, c_w, rho, h, l_wb, l_f,
         beta, g, with_force=True):
    """Tyre and car (2.11)-(2.15).  Returns (v_dot, F_acc, slip); F_acc is
    None without ``with_force`` (outputs need only v_dot)."""
    rw = r * omega_wh
    s = (rw - v) / rw                                             # (2.14)
    mu = np.sin(c * np.arctan(b * s))                             # (2.13)
    if not _is_const(mu_max, 1.0):
        mu = mu_max * mu
    cb, sb = np.cos(beta), np.sin(beta)
    mg = m * g
    if isinstance(h, float) and isinstance(l_wb, float) and isinstance(l_f, float) \
            and isinstance(beta, float):
        f_stat = mg * float(l_f / l_wb * cb + h / l_wb * sb)      # (2.12b)
    else:
        f_stat = mg * (l_f / l_wb * cb + h / l_wb * sb)
    roll = mu_roll * m * g                                        # (2.11b)
    if not _is_const(beta, 0.0):
        roll = roll * cb
    f_res = roll + 0.5 * rho * A * c_w * v * np.abs(v)            # (2.11c)
    if not _is_const(beta, 0.0):
        f_res = f_res + mg * sb                                   # (2.11d)
    v_dot = (f_stat * mu - f_res) / (m * (1.0 - h / l_wb * mu))   # (2.15)
    f_acc = None
    if with_force:
        f_acc = (f_stat + m * v_dot * h / l_wb) * mu              # (2.12a,c)
    return v_dot, f_acc, s


_SHORT_NAMES = {}


def _short_names(cls):
    """Parameter names without the 'p_' prefix, cached per class."""
    names = _SHORT_NAMES.get(cls)
    if names is None or len(names) != len(cls.params):
        names = _SHORT_NAMES[cls] = tuple(n[2:] for n in cls.params)
    return names


class _PowertrainBase(Model):
    """Shared machinery: parameter lookup, quasi-steady operating points."""

    switches = _SWITCHES
    outputs = _OUTPUTS
    #: name -> value; overridden per class
    default_params: dict[str, float] = {}
    default_states: dict[str, float] = {}
    #: fixed physical constants that are not parameters of the model
    constants: dict[str, float] = {}

    def __init__(self, **constants):
        unknown = sorted(set(constants) - set(type(self).constants))
        if unknown:
            from qfit.errors import ModelError

            raise ModelError(
                f"model {self.name}: unknown constant(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(type(self).constants)) or 'none'}")
        self.constants = {**type(self).constants,
                          **{k: float(v) for k, v in constants.items()}}

    def _vars(self, p):
        """name (without 'p_') -> row of p, plus the fixed constants (a copy
        of the constants updated with the rows; the short names are made
        once per class)."""
        out = self.constants.copy()
        out.update(zip(_short_names(type(self)), p))
        return out

    @staticmethod
    def _masks(sign):
        """(sign > 0, sign < 0) for all switches at once: rows are the
        engaged masks of the + and - edges and the traction masks."""
        sign = np.asarray(sign)
        return sign > 0, sign < 0

    # -- helpers for users and tests (not used by the integrator) ----------
    def param_vector(self, **overrides) -> np.ndarray:
        """Default parameters as an (n_params,) vector, with overrides given by
        parameter name (``p_m_car=1500``)."""
        bad = sorted(set(overrides) - set(self.params))
        if bad:
            from qfit.errors import ModelError

            raise ModelError(f"model {self.name}: unknown parameter(s) "
                             f"{', '.join(bad)}")
        d = {**self.default_params, **overrides}
        return np.array([d[n] for n in self.params], dtype=float)

    def state_vector(self, **overrides) -> np.ndarray:
        """Default initial state as an (n_states,) vector, with overrides."""
        d = {**self.default_states, **overrides}
        return np.array([d[n] for n in self.states], dtype=float)

    def sign_of(self, t, x, p, u) -> np.ndarray:
        """Mode signs read off the switching functions at a state (+1 where
        sigma >= 0); for choosing the mode of an initial or linearisation
        point.  Along a trajectory the integrator owns the mode."""
        return np.where(self.eval_switch(np.atleast_1d(t), x, p, u) >= 0, 1.0, -1.0)

    # per class: (index of omega_wh, index of v_car, [(speed index, factor
    # relative to omega_wh)], [torsion indices], initial guess) given the
    # variables and the engine torque
    def _kinematics(self, v, M_input):  # pragma: no cover - abstract
        raise NotImplementedError

    def quasi_steady_state(self, v_car: float, M_input: float, p=None):
        """State (n_states,) and mode (n_switches,) of steady acceleration at
        car speed ``v_car`` [m/s] under constant engine torque ``M_input``
        [Nm]: all speeds kinematically coupled (torsion rates zero), all
        accelerations in proportion, slip constant -- the operating point
        around which the driveline oscillates.  Solved with scipy's fsolve."""
        from scipy.optimize import fsolve

        p = self.param_vector() if p is None else np.asarray(p, float)
        v = {k: float(np.asarray(val).ravel()[0]) for k, val in self._vars(p[:, None]).items()}
        i_wh, i_v, speeds, torsions, guess = self._kinematics(v, M_input)
        t = np.zeros(1)
        u = np.array([[M_input]])

        def state(z):
            x = np.zeros(self.n_states)
            x[i_v] = v_car
            x[i_wh] = v_car / (v["r_tyre"] * (1.0 - z[0]))
            for k, factor in speeds:
                x[k] = factor * x[i_wh]
            x[torsions] = z[1:]
            return x[:, None]

        def residual(z, sg):
            x = state(z)
            f = self.eval_rhs(t, x, p[:, None], u, sg)[:, 0]
            res = [f[k] - factor * f[i_wh] for k, factor in speeds]
            res.append(f[i_wh] * v["r_tyre"] * (1.0 - z[0]) - f[i_v])
            return res

        # Solve with the mode held fixed (smooth equations), then re-read the
        # mode from the solution until it is consistent.
        z = np.asarray(guess, dtype=float)
        sg = self.sign_of(t, state(z), p[:, None], u)
        for _ in range(8):
            z, info, ier, msg = fsolve(residual, z, args=(sg,), full_output=True,
                                       xtol=1e-12)
            new = self.sign_of(t, state(z), p[:, None], u)
            if np.array_equal(new, sg):
                break
            sg = new
        # fsolve's own flag is too strict near machine precision: judge the
        # residual (accelerations, rad/s^2 and m/s^2) instead.
        if not np.array_equal(new, sg) or np.max(np.abs(residual(z, sg))) > 1e-6:
            from qfit.errors import ModelError

            raise ModelError(f"model {self.name}: no quasi-steady state at "
                             f"v_car={v_car} m/s, M_input={M_input} Nm ({msg})")
        return state(z)[:, 0], sg[:, 0]

    def _guess(self, v, M_input, with_cs):
        """Initial guess for the quasi-steady solver: rigid driveline."""
        i_tot = v["i_g"] * v["i_tr"]
        f_z = v["m_car"] * v["g"] * v["l_f"] / v["l_wb"]
        f_acc = M_input * i_tot / v["r_tyre"]
        slip = f_acc / (f_z * v["mu_max"] * v["b_pac"] * v["c_pac"])
        k = v["k_dmf_p"] if M_input >= 0 else v["k_dmf_m"]
        g = [slip, np.sign(M_input) * v["p_dmf"] + M_input / k]
        if with_cs:
            g.append(M_input * v["i_g"] / v["c_cs"])
        g.append(np.sign(M_input) * v["p_ss"] + M_input * i_tot / v["c_ss"])
        return np.array(g)

    def _dmf(self, v, phi, dphi_dot, pos, neg):
        """M_spring (2.4b) with play (2.4c) and end stop."""
        elastic = _play_spring(phi, v["p_dmf"], pos[0], neg[1],
                               v["k_dmf_p"], v["k_dmf_m"])
        k_stop = v["k_stop"]
        stop = _play_spring(phi, v["dphi_max"], pos[2], neg[3], k_stop, k_stop)
        return v["d_dmf"] * dphi_dot + elastic + stop

    def _car_of(self, v, w_wh, v_car, with_force):
        """Tyre and car (2.11)-(2.15) with this model's parameters."""
        return _car(w_wh, v_car, v["r_tyre"], v["m_car"], v["mu_max"],
                    v["b_pac"], v["c_pac"], v["mu_roll"], v["A_car"],
                    v["c_w"], v["rho_air"], v["h_mc"], v["l_wb"],
                    v["l_f"], v["beta"], v["g"], with_force)

    def _switch_dmf_ss(self, v, phi_dmf, phi_wh):
        return [phi_dmf - v["p_dmf"], phi_dmf + v["p_dmf"],
                phi_dmf - v["dphi_max"], phi_dmf + v["dphi_max"],
                phi_wh - v["p_ss"], phi_wh + v["p_ss"]]


def _units(states, params, prefix_units):
    u = {"u_M_mot": "Nm", **_OUTPUT_UNITS}
    u.update(states)
    for name in params:
        u[name] = prefix_units[name[2:]]
    return u


class Powertrain(_PowertrainBase):
    r"""The full powertrain model of the seed, eq. (2.18), 8 states.

    States (SI)::

        x_w_dmf1    omega_dmf1  rad/s  DMF primary (= engine) speed
        x_w_dmf2    omega_dmf2  rad/s  DMF secondary (= gearbox input) speed
        x_dphi_dmf  dphi_dmf    rad    DMF spring torsion
        x_w_ad      omega_ad    rad/s  axle drive (differential input) speed
        x_dphi_ad   dphi_ad     rad    cardan shaft torsion
        x_w_wh      omega_wh    rad/s  rear wheel speed
        x_dphi_wh   dphi_wh     rad    side shaft torsion
        x_v_car     v_car       m/s    car speed

    Control ``u_M_mot`` is the effective engine torque (M_input of (2.1a)).
    Parameters: every symbol of Tab. 2.4 as ``p_<symbol>`` (k+/k- are
    ``p_k_dmf_p``/``p_k_dmf_m``, i_gb/eta_gb are ``p_i_g``/``p_eta_g`` as in
    Listing A.2), plus ``p_k_stop`` (end-stop stiffness, the k_2 of (2.17),
    missing from Tab. 2.4) and the loss polynomial coefficients of (2.16)
    ``p_l2_g, p_l1_g, p_l0_g`` (gearbox, Tab. 2.1, default 3rd gear) and
    ``p_l2_tr, p_l1_tr, p_l0_tr`` (transmission, Tab. 2.2).

    Equations::

        J1 = J_mot + J_dmf1
        M_spring = d_dmf (w_dmf1 - w_dmf2) + k_dmf(dphi_dmf) + stop(dphi_dmf)
        w_gb = w_dmf2 / i_g,        M_cs = c_cs dphi_ad + d_cs (w_gb - w_ad)
        M_gb = M_cs/(i_g eta_g) + L_g(w_dmf2)     if M_cs >= 0   (traction)
               eta_g M_cs / i_g + L_g(w_dmf2)     otherwise      (coast)
        w_tr = w_ad / i_tr,         M_ss = k_ss(dphi_wh) + d_ss (w_tr - w_wh)
        M_tr = M_ss/(i_tr eta_tr) + L_tr(w_ad)    if M_ss >= 0
               eta_tr M_ss / i_tr + L_tr(w_ad)    otherwise
        s = (r w_wh - v)/(r w_wh),  mu = mu_max sin(c_pac atan(b_pac s))
        F_stat = m g (l_f/l_wb cos b + h_mc/l_wb sin b)
        F_res  = mu_roll m g cos b + rho A c_w v|v|/2 + m g sin b
        a_car  = (F_stat mu - F_res) / (m (1 - h_mc/l_wb mu))
        F_acc  = (F_stat + m a_car h_mc/l_wb) mu

        w_dmf1'   = (M_mot - (d_mot + d_dmf1) w_dmf1 - M_spring) / J1  (2.18a)
        w_dmf2'   = (M_spring - d_dmf2 w_dmf2 - M_gb) / J_dmf2          (2.18b)
        dphi_dmf' = w_dmf1 - w_dmf2                                    (2.18c)
        w_ad'     = (M_cs - d_ad w_ad - M_tr) / J_ad                   (2.18d)
        dphi_ad'  = w_gb - w_ad                                        (2.18e)
        w_wh'     = (M_ss - d_wh w_wh - r F_acc) / J_wh                (2.18f)
        dphi_wh'  = w_tr - w_wh                                        (2.18g)
        v_car'    = a_car                                              (2.18h)

    with k_dmf, k_ss the plays of (2.4c)/(2.9b) and ``stop`` the end stop,
    all selected by the mode signs (see the module docstring).

    Outputs (Tab. 2.3): n_mot = w_dmf1, n_cs = w_gb, n_ss = w_tr in rpm,
    v_wh = r w_wh and v_car in km/h, M_cs, M_ss in Nm, a_car in m/s^2.

    Where the seed disagrees with itself, this model uses the consistent form:

    * (2.18h) divides by m (1 - h_mc/l_wb * s) with the slip s; solving
      (2.11a)/(2.12) for v_car' gives m (1 - h_mc/l_wb * mu(s)) as in (2.15).
      (2.15) is used.
    * (2.5b)/(2.8b) assign 1/(i eta) to the *negative* torsion and subtract
      the loss for positive torsion.  With the seed's own sign conventions
      (M_spring > 0 for dphi_dmf > 0 accelerates the secondary side, i.e.
      traction) that lets the gearbox create energy in traction.  Power
      balance requires input torque M/(i eta) in traction and eta M / i in
      coast, and a drag loss that always brakes the input: used here, which
      makes the model passive (tested).
    * The direction switches on the transmitted torque (M_cs, M_ss) instead
      of the torsion sign: the torque is zero at the switch, so the right-hand
      side stays continuous across it (with the torsion sign it would jump by
      (1/eta - eta) M/i).
    * (2.10c) reads omega_tr - omega_rad; omega_rad is omega_wh.
    * The end stop Delta phi_max of Tab. 2.4 needs a stiffness the table does
      not list; (2.17) calls it k_2: here ``p_k_stop``.
    * Tab. 5.1's initial values (omega_dmf1 = 220.5 vs omega_dmf2 = 127.9
      rad/s) are not kinematically consistent with a DMF; not used.

    Default values are synthetic (the seed's are not published); they were
    tuned so that the eigenvalue analysis (:mod:`qfit.analysis.eig`) gives
    the modes of Tab. 5.6.  At the quasi-steady point v_car = 15 m/s,
    M_input = 100 Nm (:meth:`quasi_steady_state`, 3rd gear)::

        oscillations  14.79 Hz  D = 0.378   (seed (1): 10.86-16.12 Hz, D 0.385)
                       4.10 Hz  D = 0.172   (seed (2): 3.311-4.532 Hz, D 0.119)
        real          -620.8, -254.2 (overdamped cardan shaft, seed (3),(4))
                      -383.3 (tyre slip), -0.0132 (t = 75.9 s, seed (5))

    Over v_car = 8..25 m/s, M_input = -20..160 Nm: 12.4-14.9 Hz (D 0.37-0.45)
    and 3.63-4.13 Hz (D 0.12-0.29); decay constant of the slow mode 56-100 s.
    A simulation (scipy LSODA, fixed mode) of a 100 -> 130 Nm torque step
    oscillates at 4.10 Hz in M_ss, as the eigenvalues say.
    """

    states = ("x_w_dmf1", "x_w_dmf2", "x_dphi_dmf", "x_w_ad", "x_dphi_ad",
              "x_w_wh", "x_dphi_wh", "x_v_car")
    params = tuple("p_" + k for k in (
        "d_mot", "J_mot", "d_dmf", "d_dmf1", "d_dmf2", "J_dmf1", "J_dmf2",
        "k_dmf_p", "k_dmf_m", "p_dmf", "dphi_max", "k_stop", "eta_g", "i_g",
        "c_cs", "d_cs", "d_ad", "J_ad", "eta_tr", "i_tr", "c_ss", "d_ss", "p_ss",
        "d_wh", "J_wh", "mu_roll", "r_tyre", "mu_max", "b_pac", "c_pac",
        "A_car", "c_w", "h_mc", "l_wb", "l_f", "m_car", "beta", "rho_air", "g",
        "l2_g", "l1_g", "l0_g", "l2_tr", "l1_tr", "l0_tr"))
    controls = ("u_M_mot",)
    units = _units({"x_w_dmf1": "rad/s", "x_w_dmf2": "rad/s", "x_dphi_dmf": "rad",
                    "x_w_ad": "rad/s", "x_dphi_ad": "rad", "x_w_wh": "rad/s",
                    "x_dphi_wh": "rad", "x_v_car": "m/s"}, params, _PHYS_UNITS)
    default_params = {"p_" + k: _PHYS[k] for k in (n[2:] for n in params)}
    #: set below: 50 km/h in 3rd gear, driveline relaxed (torsions zero as
    #: in Tab. 5.1)
    default_states = {}
    constants = {}

    def _torques(self, v, x, pos, neg):
        """(w_gb, w_tr, M_cs, M_ss, w_tr - w_wh) shared by rhs and output."""
        w1, w2, phi_dmf, w_ad, phi_ad, w_wh, phi_wh, v_car = x
        w_gb = w2 / v["i_g"]
        m_cs = v["c_cs"] * phi_ad + v["d_cs"] * (w_gb - w_ad)
        w_tr = w_ad / v["i_tr"]
        dw_ss = w_tr - w_wh
        c_ss = v["c_ss"]
        m_ss = (_play_spring(phi_wh, v["p_ss"], pos[4], neg[5], c_ss, c_ss)
                + v["d_ss"] * dw_ss)
        return w_gb, w_tr, m_cs, m_ss, dw_ss

    def rhs(self, t, x, p, u, sign):
        v = self._vars(p)
        pos, neg = self._masks(sign)
        w1, w2, phi_dmf, w_ad, phi_ad, w_wh, phi_wh, v_car = x
        w_gb, w_tr, m_cs, m_ss, dw_ss = self._torques(v, x, pos, neg)
        dphi_dot = w1 - w2
        m_spring = self._dmf(v, phi_dmf, dphi_dot, pos, neg)
        m_gb = _reflect(m_cs, pos[6], v["i_g"], v["eta_g"],
                        _loss(w2, v["l2_g"], v["l1_g"], v["l0_g"]))
        m_tr = _reflect(m_ss, pos[7], v["i_tr"], v["eta_tr"],
                        _loss(w_ad, v["l2_tr"], v["l1_tr"], v["l0_tr"]))
        a_car, f_acc, _ = self._car_of(v, w_wh, v_car, True)
        j1 = v["J_mot"] + v["J_dmf1"]
        return [
            (u[0] - (v["d_mot"] + v["d_dmf1"]) * w1 - m_spring) / j1,
            (m_spring - v["d_dmf2"] * w2 - m_gb) / v["J_dmf2"],
            dphi_dot,
            (m_cs - v["d_ad"] * w_ad - m_tr) / v["J_ad"],
            w_gb - w_ad,
            (m_ss - v["d_wh"] * w_wh - v["r_tyre"] * f_acc) / v["J_wh"],
            dw_ss,
            a_car,
        ]

    def output(self, t, x, p, u, sign):
        v = self._vars(p)
        pos, neg = self._masks(sign)
        w1, w2, phi_dmf, w_ad, phi_ad, w_wh, phi_wh, v_car = x
        w_gb, w_tr, m_cs, m_ss, _ = self._torques(v, x, pos, neg)
        a_car, _, _ = self._car_of(v, w_wh, v_car, False)
        return [m_cs, m_ss, a_car, RPM_PER_RAD_S * w_gb, RPM_PER_RAD_S * w1,
                RPM_PER_RAD_S * w_tr, KMH_PER_M_S * v_car,
                KMH_PER_M_S * v["r_tyre"] * w_wh]

    def switch(self, t, x, p, u):
        v = self._vars(p)
        w1, w2, phi_dmf, w_ad, phi_ad, w_wh, phi_wh, v_car = x
        m_cs = v["c_cs"] * phi_ad + v["d_cs"] * (w2 / v["i_g"] - w_ad)
        m_ss = (v["c_ss"] * _dead_zone(phi_wh, v["p_ss"])
                + v["d_ss"] * (w_ad / v["i_tr"] - w_wh))
        return self._switch_dmf_ss(v, phi_dmf, phi_wh) + [m_cs, m_ss]

    def _kinematics(self, v, M_input):
        i_tr, i_g = v["i_tr"], v["i_g"]
        speeds = [(0, i_g * i_tr), (1, i_g * i_tr), (3, i_tr)]
        return 5, 7, speeds, [2, 4, 6], self._guess(v, M_input, with_cs=True)


class SmallPowertrain(_PowertrainBase):
    r"""The reduced powertrain model of seed 5.5.3, (5.54)-(5.56), 6 states.

    The cardan shaft (c_cs, d_cs) and the axle drive inertia J_ad are removed:
    this is the full :class:`Powertrain` in the limit c_cs -> oo, J_ad -> 0,
    d_ad -> 0, so omega_ad = omega_gb and the gearbox output torque is the
    transmission input torque, M_cs := M_tr.  Names follow Listing A.2.

    States::

        x_w_dmf2    omega_dmf2  rad/s  DMF secondary (= gearbox input) speed
        x_w_wh      omega_wh    rad/s  rear wheel speed
        x_dphi_wh   dphi_wh     rad    side shaft torsion
        x_v_car     v_car       m/s    car speed
        x_w_dmf1    omega_dmf1  rad/s  DMF primary (= engine) speed
        x_dphi_dmf  dphi_dmf    rad    DMF spring torsion

    Parameters (20; the unknowns of Tab. 5.4 without cardan shaft and axle
    drive, plus the known driveline constants; Listing A.2 fixes the first
    and the last name)::

        p_i_g, p_i_tr, p_eta_g, p_eta_tr, p_k_dmf_p, p_k_dmf_m, p_p_dmf,
        p_d_dmf, p_d_dmf2, p_J_dmf2, p_c_ss, p_d_ss, p_p_ss, p_d_wh, p_J_wh,
        p_mu_roll, p_r_tyre, p_A_car, p_m_car, p_J_dmf1

    The other quantities of Tab. 2.4 are fixed ``constants`` (class attribute,
    overridable per instance: ``SmallPowertrain(beta=0.02)``): d_mot, d_dmf1
    (the seed's estimate hit 0), J_mot, dphi_max, k_stop, mu_max, b_pac, c_pac,
    c_w, h_mc, l_wb, l_f, beta, rho_air, g, and the loss polynomials l*_g,
    l*_tr.

    Equations (same notation as :class:`Powertrain`)::

        w_gb = w_dmf2 / i_g,       w_tr = w_gb / i_tr                  (5.56)
        M_ss = k_ss(dphi_wh) + d_ss (w_tr - w_wh)
        M_tr = M_ss/(i_tr eta_tr) + L_tr(w_gb)   if M_ss >= 0          (5.55)
               eta_tr M_ss / i_tr + L_tr(w_gb)   otherwise
        M_gb = M_tr/(i_g eta_g) + L_g(w_dmf2)    if M_tr >= 0          (5.54)
               eta_g M_tr / i_g + L_g(w_dmf2)    otherwise
        w_dmf2'   = (M_spring - d_dmf2 w_dmf2 - M_gb) / J_dmf2
        w_wh'     = (M_ss - d_wh w_wh - r F_acc) / J_wh
        dphi_wh'  = w_tr - w_wh
        v_car'    = a_car                                  (2.15)
        w_dmf1'   = (M_mot - (d_mot + d_dmf1) w_dmf1 - M_spring) / (J_mot + J_dmf1)
        dphi_dmf' = w_dmf1 - w_dmf2

    Outputs as in :class:`Powertrain`, with M_cs = M_tr and n_cs = w_gb.

    Resolved against the seed, besides the points listed for
    :class:`Powertrain`: (5.54) drops the gearbox loss L_g and switches the
    gearbox efficiency on the side-shaft torsion.  Since the reduced model is
    the stiff-cardan-shaft limit of the full one, the gearbox keeps its loss
    and switches on the torque it transmits (M_tr); the transmission switches
    on M_ss.  (Switching both on one sign would let the gearbox run "in
    coast" while it feeds the transmission's drag loss, creating energy.)

    Default values: the same synthetic car as :class:`Powertrain` (the seed
    did not re-estimate for the reduced model either).  Removing J_ad and the
    cardan compliance raises both oscillation frequencies as in Tab. 5.6 ->
    5.7 and removes the stiff cardan eigenvalues.  At v_car = 15 m/s,
    M_input = 100 Nm::

        oscillations  17.13 Hz  D = 0.430   (seed (1): 15.81-20.78 Hz, D 0.54-0.66)
                       4.32 Hz  D = 0.173   (seed (2): 4.466-5.196 Hz, D 0.14-0.39)
        real          -384.0 (tyre slip), -0.0127 (t = 78.8 s, seed (5))

    Over v_car = 8..25 m/s, M_input = -20..160 Nm: 14.2-17.3 Hz (D 0.43-0.50)
    and 3.78-4.36 Hz (D 0.12-0.29).  The low mode stays somewhat below the
    seed's 4.5-5.2 Hz: with plausible inertias J_ad cannot carry enough of
    the engine-side inertia to raise it further.
    """

    states = ("x_w_dmf2", "x_w_wh", "x_dphi_wh", "x_v_car", "x_w_dmf1",
              "x_dphi_dmf")
    params = tuple("p_" + k for k in (
        "i_g", "i_tr", "eta_g", "eta_tr", "k_dmf_p", "k_dmf_m", "p_dmf",
        "d_dmf", "d_dmf2", "J_dmf2", "c_ss", "d_ss", "p_ss", "d_wh", "J_wh",
        "mu_roll", "r_tyre", "A_car", "m_car", "J_dmf1"))
    controls = ("u_M_mot",)
    units = _units({"x_w_dmf2": "rad/s", "x_w_wh": "rad/s", "x_dphi_wh": "rad",
                    "x_v_car": "m/s", "x_w_dmf1": "rad/s", "x_dphi_dmf": "rad"},
                   params, _PHYS_UNITS)
    default_params = {"p_" + k: _PHYS[k] for k in (n[2:] for n in params)}
    default_states = {}
    constants = {k: _PHYS[k] for k in (
        "d_mot", "d_dmf1", "J_mot", "dphi_max", "k_stop", "mu_max", "b_pac",
        "c_pac", "c_w", "h_mc", "l_wb", "l_f", "beta", "rho_air", "g",
        "l2_g", "l1_g", "l0_g", "l2_tr", "l1_tr", "l0_tr")}

    def _torques(self, v, x, pos, neg):
        """(w_gb, w_tr, M_ss, M_tr, w_tr - w_wh) shared by rhs and output."""
        w2, w_wh, phi_wh, v_car, w1, phi_dmf = x
        w_gb = w2 / v["i_g"]
        w_tr = w_gb / v["i_tr"]
        dw_ss = w_tr - w_wh
        c_ss = v["c_ss"]
        m_ss = (_play_spring(phi_wh, v["p_ss"], pos[4], neg[5], c_ss, c_ss)
                + v["d_ss"] * dw_ss)
        m_tr = _reflect(m_ss, pos[7], v["i_tr"], v["eta_tr"],
                        _loss(w_gb, v["l2_tr"], v["l1_tr"], v["l0_tr"]))
        return w_gb, w_tr, m_ss, m_tr, dw_ss

    def rhs(self, t, x, p, u, sign):
        v = self._vars(p)
        pos, neg = self._masks(sign)
        w2, w_wh, phi_wh, v_car, w1, phi_dmf = x
        w_gb, w_tr, m_ss, m_tr, dw_ss = self._torques(v, x, pos, neg)
        dphi_dot = w1 - w2
        m_spring = self._dmf(v, phi_dmf, dphi_dot, pos, neg)
        m_gb = _reflect(m_tr, pos[6], v["i_g"], v["eta_g"],
                        _loss(w2, v["l2_g"], v["l1_g"], v["l0_g"]))
        a_car, f_acc, _ = self._car_of(v, w_wh, v_car, True)
        j1 = v["J_mot"] + v["J_dmf1"]
        return [
            (m_spring - v["d_dmf2"] * w2 - m_gb) / v["J_dmf2"],
            (m_ss - v["d_wh"] * w_wh - v["r_tyre"] * f_acc) / v["J_wh"],
            dw_ss,
            a_car,
            (u[0] - (v["d_mot"] + v["d_dmf1"]) * w1 - m_spring) / j1,
            dphi_dot,
        ]

    def output(self, t, x, p, u, sign):
        v = self._vars(p)
        pos, neg = self._masks(sign)
        w2, w_wh, phi_wh, v_car, w1, phi_dmf = x
        w_gb, w_tr, m_ss, m_tr, _ = self._torques(v, x, pos, neg)
        a_car, _, _ = self._car_of(v, w_wh, v_car, False)
        return [m_tr, m_ss, a_car, RPM_PER_RAD_S * w_gb, RPM_PER_RAD_S * w1,
                RPM_PER_RAD_S * w_tr, KMH_PER_M_S * v_car,
                KMH_PER_M_S * v["r_tyre"] * w_wh]

    def switch(self, t, x, p, u):
        v = self._vars(p)
        w2, w_wh, phi_wh, v_car, w1, phi_dmf = x
        w_gb = w2 / v["i_g"]
        m_ss = (v["c_ss"] * _dead_zone(phi_wh, v["p_ss"])
                + v["d_ss"] * (w_gb / v["i_tr"] - w_wh))
        m_tr = (np.where(m_ss >= 0, m_ss / (v["i_tr"] * v["eta_tr"]),
                         v["eta_tr"] * m_ss / v["i_tr"])
                + _loss(w_gb, v["l2_tr"], v["l1_tr"], v["l0_tr"]))
        return self._switch_dmf_ss(v, phi_dmf, phi_wh) + [m_tr, m_ss]

    def _kinematics(self, v, M_input):
        i_tot = v["i_g"] * v["i_tr"]
        speeds = [(0, i_tot), (4, i_tot)]
        return 1, 3, speeds, [2, 5], self._guess(v, M_input, with_cs=False)


def _default_states(model, v_kmh=50.0):
    """Relaxed driveline (torsions zero, as in Tab. 5.1) rolling at v_kmh."""
    v = {k: float(np.asarray(val).ravel()[0]) for k, val in model._vars(model.param_vector()[:, None]).items()}
    v_car = v_kmh / KMH_PER_M_S
    w_wh = v_car / v["r_tyre"]
    w_tr = w_wh
    w_ad = w_tr * v["i_tr"]
    w2 = w_ad * v["i_g"]
    values = {"x_w_dmf1": w2, "x_w_dmf2": w2, "x_dphi_dmf": 0.0, "x_w_ad": w_ad,
              "x_dphi_ad": 0.0, "x_w_wh": w_wh, "x_dphi_wh": 0.0, "x_v_car": v_car}
    return {n: values[n] for n in model.states}


Powertrain.default_states = _default_states(Powertrain())
SmallPowertrain.default_states = _default_states(SmallPowertrain())
