"""Truth-model plant: the design model plus the effects a real EHA has and the design model leaves out.

The design model (:mod:`eha.plant.model`) is what the detectors were built
from.  A detector validated on it checks the model against itself.  This
module adds, on top of the same circuit, the effects a commissioning engineer
meets on a real rig, each with a literature range (``docs/model.md`` section
"Truth model"), and samples the plate data and these effects from a seed
(:func:`sample_truth`):

* pump cross-port leakage and case drain, laminar (rising with pressure) and
  inversely proportional to the oil viscosity;
* effective bulk modulus falling at low pressure with entrained air
  (isentropic/isothermal air fraction, ``beta_eff(p)``);
* Coulomb + Stribeck seal friction beside the viscous one;
* a second-order speed-controlled motor/drive with a torque (current) limit
  against the pump torque ``V_d (p_a - p_b) / 2 pi``;
* directional-valve spool dynamics (first-order travel) and overlap (no flow
  until the spool has travelled ``overlap`` of its stroke);
* the internal (fault) leak path with a laminar-to-turbulent transition,
  ``dp = R_lam Q + R_turb Q |Q|``;
* transducer bandwidth (first order), offset and gain error, noise scaled;
* slow viscosity drift with the oil warming up over a run;
* the turbulence of the leak jet as a random exchange of volume between the
  chambers (flow fluctuation of relative intensity ``turb_intensity`` with
  correlation time ``turb_tc``), i.e. pressure fluctuation that grows with
  the leak flow.

Every kernel is a pure function over flat arrays: the design parameter array
(slots ``P_*`` of :mod:`eha.plant.params`, with the sampled plate values) and
the truth array (slots ``Q_*`` below).  :class:`TruthPlant` is the stateful
wrapper with the interface of :class:`eha.plant.EHAPlant`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

from eha.plant.model import _SIN_MAX, rest_state, ssqrt
from eha.plant.params import (
    LPM,
    P_AA,
    P_AB,
    P_BETA,
    P_C_STOP,
    P_CV_SG,
    P_DP_CHECK,
    P_DP_SMOOTH,
    P_F,
    P_G_CHECK,
    P_G_RELIEF,
    P_GRAV_FORCE,
    P_INV_M_EQ,
    P_K_STOP,
    P_KL,
    P_KM,
    P_L1,
    P_P_RELIEF,
    P_PC,
    P_VD,
    P_VOA,
    P_VOB,
    P_XMAX,
    P_XMIN,
    PlantParams,
)
from eha.plant.sensors import SensorConfig

P_ATM = 101325.0
TWO_PI = 2.0 * math.pi

# Slots of the truth parameter array.
Q_K_IL = 0  # pump cross-port laminar leak at the reference viscosity, m^3/(s Pa)
Q_K_EL = 1  # case drain per chamber, laminar, m^3/(s Pa)
Q_AIR = 2  # entrained air volume fraction at atmospheric pressure
Q_POLY = 3  # polytropic exponent of the air
Q_FC = 4  # Coulomb friction, N
Q_FS = 5  # static (breakaway) friction, N
Q_VS = 6  # Stribeck velocity, m/s
Q_VT = 7  # velocity scale of the smoothed sign, m/s
Q_WN = 8  # motor/drive natural frequency, rad/s
Q_ZETA = 9  # motor/drive damping ratio
Q_J2PI = 10  # 2 pi J: torque per rev/s^2, N m s^2/rev
Q_TMAX = 11  # drive torque limit, N m
Q_OVERLAP = 12  # valve spool overlap, fraction of travel
Q_LEAK_C = 13  # sqrt(dp_transition / 2), Pa^0.5
Q_VISC = 14  # current viscosity / reference viscosity (updated per sample)
Q_TURB_I = 15  # relative intensity of the leak flow fluctuation
Q_TURB_TC = 16  # correlation time of the leak flow fluctuation, s
Q_OFF_A = 17  # transducer offset a, Pa
Q_OFF_B = 18
Q_GAIN_A = 19  # transducer gain error a (relative)
Q_GAIN_B = 20
Q_TAU_S = 21  # transducer time constant, s
Q_DT_TEMP = 22  # oil temperature rise over the run, K
Q_TAU_TEMP = 23  # time constant of the warm-up, s
Q_VISC_LAMBDA = 24  # viscosity-temperature coefficient, 1/K
Q_VALVE_TAU = 25  # spool travel time constant, s
N_Q = 26

# Extra state of the truth loop (beside x_p, v_p, p_a, p_b, omega).
S_ALPHA = 0  # drive reference acceleration, rev/s^2
S_SPOOL_Y = 1
S_SPOOL_Z = 2
S_PF_A = 3  # transducer outputs (filtered pressure), Pa
S_PF_B = 4
N_TS = 5


class TruthParams(BaseModel):
    """Parameters of a truth plant: the plate data actually built and the extra effects.

    Defaults are a mid-range rig; :func:`sample_truth` draws a rig from a seed.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    plant: PlantParams = Field(default_factory=PlantParams, description="the rig's true plate data and load")
    pump_leak_lpm_7mpa: float = Field(0.25, ge=0, description="pump cross-port leak at 7 MPa, L/min (laminar)")
    case_drain_lpm_7mpa: float = Field(0.08, ge=0, description="case drain per chamber at 7 MPa, L/min")
    air_fraction: float = Field(0.002, ge=0, le=0.05, description="entrained air volume fraction at 1 atm")
    polytropic: float = Field(1.2, ge=1.0, le=1.4, description="polytropic exponent of the air")
    coulomb_n: float = Field(150.0, ge=0, description="Coulomb friction, N")
    static_ratio: float = Field(1.3, ge=1.0, description="breakaway / Coulomb friction")
    stribeck_v: float = Field(5e-3, gt=0, description="Stribeck velocity, m/s")
    sign_v: float = Field(1e-3, gt=0, description="velocity scale of the smoothed friction sign, m/s")
    motor_zeta: float = Field(0.9, gt=0, description="drive damping ratio (2 zeta / w_n = tau_m)")
    motor_inertia: float = Field(1e-3, gt=0, description="motor + pump inertia, kg m^2")
    torque_limit: float = Field(9.0, gt=0, description="drive torque (current) limit, N m")
    valve_overlap: float = Field(0.1, ge=0, lt=1, description="spool overlap, fraction of travel")
    leak_transition_pa: float = Field(2e5, gt=0, description="leak-path pressure where laminar = turbulent drop")
    turb_intensity: float = Field(0.05, ge=0, description="relative rms of the leak flow fluctuation")
    turb_tc: float = Field(1e-5, gt=0, description="correlation time of the leak flow fluctuation, s")
    offset_a: float = Field(0.0, description="transducer offset a, Pa")
    offset_b: float = Field(0.0, description="transducer offset b, Pa")
    gain_a: float = Field(0.0, description="transducer gain error a (relative)")
    gain_b: float = Field(0.0, description="transducer gain error b (relative)")
    transducer_tau: float = Field(3e-4, ge=0, description="transducer time constant, s")
    noise_scale: float = Field(1.0, ge=0, description="factor on the white and pink pressure noise")
    temp_rise_k: float = Field(10.0, ge=0, description="oil temperature rise over the run, K")
    temp_tau_s: float = Field(1800.0, gt=0, description="warm-up time constant, s")
    visc_lambda: float = Field(0.032, ge=0, description="viscosity-temperature coefficient, 1/K")
    seed: int | None = Field(None, description="seed this rig was drawn from (None: defaults)")

    def to_array(self) -> np.ndarray:
        """Flat truth array (slots ``Q_*``)."""
        q = np.zeros(N_Q)
        p = self.plant
        q[Q_K_IL] = self.pump_leak_lpm_7mpa * LPM / 7e6
        q[Q_K_EL] = self.case_drain_lpm_7mpa * LPM / 7e6
        q[Q_AIR] = self.air_fraction
        q[Q_POLY] = self.polytropic
        q[Q_FC] = self.coulomb_n
        q[Q_FS] = self.coulomb_n * self.static_ratio
        q[Q_VS] = self.stribeck_v
        q[Q_VT] = self.sign_v
        q[Q_ZETA] = self.motor_zeta
        q[Q_WN] = 2.0 * self.motor_zeta / p.tau_m
        q[Q_J2PI] = TWO_PI * self.motor_inertia
        q[Q_TMAX] = self.torque_limit
        q[Q_OVERLAP] = self.valve_overlap
        q[Q_LEAK_C] = math.sqrt(self.leak_transition_pa / 2.0)
        q[Q_VISC] = 1.0
        q[Q_TURB_I] = self.turb_intensity
        q[Q_TURB_TC] = self.turb_tc
        q[Q_OFF_A], q[Q_OFF_B] = self.offset_a, self.offset_b
        q[Q_GAIN_A], q[Q_GAIN_B] = self.gain_a, self.gain_b
        q[Q_TAU_S] = self.transducer_tau
        q[Q_DT_TEMP] = self.temp_rise_k
        q[Q_TAU_TEMP] = self.temp_tau_s
        q[Q_VISC_LAMBDA] = self.visc_lambda
        q[Q_VALVE_TAU] = p.valve_tau
        return q

    def sensors(self, base: SensorConfig | None = None) -> SensorConfig:
        """The sensor chain with the noise scaled by ``noise_scale``."""
        b = base if base is not None else SensorConfig()
        return b.model_copy(update={"white_std": b.white_std * self.noise_scale,
                                    "pink_std": b.pink_std * self.noise_scale})

    def leak_coeff(self, q_lpm: float, dp_pa: float) -> float:
        """Turbulent coefficient K of the leak path that passes ``q_lpm`` at ``dp_pa`` (reference viscosity).

        With ``R_turb = 1/K^2`` and ``R_lam = c/K``, ``c = sqrt(dp_t/2)``, the
        law ``dp = R_lam Q + R_turb Q^2`` gives ``K = Q (c + sqrt(c^2 + 4 dp)) / (2 dp)``.
        """
        q = q_lpm * LPM
        c = math.sqrt(self.leak_transition_pa / 2.0)
        return q * (c + math.sqrt(c * c + 4.0 * dp_pa)) / (2.0 * dp_pa)


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def sample_truth(seed: int, load: float | None = None, base: PlantParams | None = None) -> TruthParams:
    """Draw a truth rig from ``seed``: plate data +-5 % and every effect within its literature range.

    ``load`` fixes the load mass (kg); otherwise it is drawn from 0-400 kg.
    The draw is made either way, so ``sample_truth(S, load=L)`` is rig ``S``
    with load ``L`` (every other parameter as ``sample_truth(S)``).
    The ranges are those of ``docs/model.md`` (section "Truth model").
    """
    rng = np.random.default_rng([0x7275_7468, int(seed)])
    b = base if base is not None else PlantParams()

    def pm5(v):
        return v * _u(rng, 0.95, 1.05)

    m = _u(rng, 0.0, 400.0)
    if load is not None:
        m = float(load)
    plant = b.model_copy(update=dict(
        K_m=pm5(b.K_m), V_d=pm5(b.V_d), tau_m=pm5(b.tau_m), A_a=pm5(b.A_a),
        alpha_ab=min(0.95, pm5(b.alpha_ab)), V_oa=pm5(b.V_oa), V_ob=pm5(b.V_ob),
        beta_e=pm5(b.beta_e), m_load=m, valve_tau=_u(rng, 0.02, 0.05),
    ))
    plant = PlantParams(**plant.model_dump())
    return TruthParams(
        plant=plant,
        pump_leak_lpm_7mpa=_u(rng, 0.1, 0.5),
        case_drain_lpm_7mpa=_u(rng, 0.02, 0.2),
        air_fraction=_u(rng, 0.0, 0.005),
        polytropic=_u(rng, 1.0, 1.4),
        coulomb_n=_u(rng, 50.0, 300.0),
        static_ratio=_u(rng, 1.1, 1.5),
        stribeck_v=_u(rng, 2e-3, 10e-3),
        motor_zeta=_u(rng, 0.7, 1.2),
        motor_inertia=_u(rng, 5e-4, 2e-3),
        torque_limit=_u(rng, 6.0, 12.0),
        valve_overlap=_u(rng, 0.05, 0.2),
        leak_transition_pa=_u(rng, 5e4, 5e5),
        turb_intensity=_u(rng, 0.02, 0.10),
        turb_tc=_u(rng, 5e-6, 5e-5),
        offset_a=_u(rng, -3e4, 3e4), offset_b=_u(rng, -3e4, 3e4),
        gain_a=_u(rng, -0.005, 0.005), gain_b=_u(rng, -0.005, 0.005),
        transducer_tau=_u(rng, 1e-4, 5e-4),
        noise_scale=_u(rng, 0.5, 2.0),
        temp_rise_k=_u(rng, 0.0, 20.0),
        temp_tau_s=_u(rng, 900.0, 3600.0),
        visc_lambda=_u(rng, 0.025, 0.04),
        seed=int(seed),
    )


# --- kernels -------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def beta_eff(p, beta_l, air, n):
    """Effective bulk modulus with entrained air at gauge pressure ``p``, Pa.

    ``beta = beta_l / (1 + beta_l X(p) / (n p_abs))`` with the air fraction
    ``X(p) = X0 (p_atm / p_abs)^(1/n)`` (air compressed polytropically; the
    liquid's own compliance ``1/beta_l``).  ``p_abs`` is bounded below by
    0.2 atm (the air would come out of solution there anyway).
    """
    if air <= 0.0:
        return beta_l
    pa = max(p + P_ATM, 0.2 * P_ATM)
    x = air * (P_ATM / pa) ** (1.0 / n)
    return beta_l / (1.0 + beta_l * x / (n * pa))


@njit(cache=True, error_model="numpy")
def leak_flow(dp, k, c, visc):
    """Leak-path flow of ``dp = R_lam Q + R_turb Q |Q|``, ``R_turb = 1/k^2``, ``R_lam = visc c / k``.

    Laminar (``Q = dp k / (visc c)``) for ``|dp|`` well below ``2 c^2``,
    turbulent (``Q = k sqrt(|dp|)``) well above it.
    """
    if k <= 0.0:
        return 0.0
    rl = visc * c / k
    rt = 1.0 / (k * k)
    a = abs(dp)
    q = 2.0 * a / (rl + math.sqrt(rl * rl + 4.0 * rt * a))  # rationalised root: exact at dp -> 0
    return q if dp >= 0.0 else -q


@njit(cache=True, error_model="numpy")
def friction(v, f_visc, fc, fs, vs, vt):
    """Seal friction: viscous + (Coulomb + Stribeck) with a smoothed sign, N (resists ``v``)."""
    return f_visc * v + (fc + (fs - fc) * math.exp(-(v / vs) ** 2)) * math.tanh(v / vt)


@njit(cache=True, error_model="numpy")
def drive_accel(alpha_ref, dp_pump, vd, j2pi, tmax):
    """Motor acceleration (rev/s^2) the torque limit allows, and whether the limit acts.

    The drive asks for ``T = j2pi alpha_ref + T_pump`` with the pump torque
    ``T_pump = V_d (p_a - p_b) / 2 pi`` (V_d per rev); beyond ``|T| <= tmax`` the
    torque is clipped and the motor accelerates with what is left.
    """
    t_pump = vd * dp_pump / (2.0 * math.pi)
    t = j2pi * alpha_ref + t_pump
    if t > tmax:
        return (tmax - t_pump) / j2pi, True
    if t < -tmax:
        return (-tmax - t_pump) / j2pi, True
    return alpha_ref, False


@njit(cache=True, error_model="numpy")
def spool_opening(spool, overlap):
    """Flow opening of a spool at travel ``spool`` (0..1) with ``overlap``: 0 until it is passed."""
    o = (spool - overlap) / (1.0 - overlap)
    return min(1.0, max(0.0, o))


@njit(cache=True, error_model="numpy")
def truth_rhs(x_p, v_p, p_a, p_b, om, al, u_volts, open_y, open_z, p, q):
    """Derivative of ``[x_p, v_p, p_a, p_b, omega, alpha]`` of the truth plant (6-tuple)."""
    pc = p[P_PC]
    dps = p[P_DP_SMOOTH]
    visc = q[Q_VISC]
    dp = p_a - p_b
    q_pump = om * p[P_VD]
    q_leak = leak_flow(dp, p[P_KL], q[Q_LEAK_C], visc)
    q_il = q[Q_K_IL] / visc * dp
    q_ea = q[Q_K_EL] / visc * p_a
    q_eb = q[Q_K_EL] / visc * p_b
    q_ca = open_z * p[P_CV_SG] * ssqrt(pc - p_a, dps) if open_z > 0.0 else 0.0
    q_cb = open_y * p[P_CV_SG] * ssqrt(pc - p_b, dps) if open_y > 0.0 else 0.0
    q_cka = p[P_G_CHECK] * max(0.0, pc - p_a - p[P_DP_CHECK])
    q_ckb = p[P_G_CHECK] * max(0.0, pc - p_b - p[P_DP_CHECK])
    q_ra = p[P_G_RELIEF] * max(0.0, p_a - p[P_P_RELIEF])
    q_rb = p[P_G_RELIEF] * max(0.0, p_b - p[P_P_RELIEF])
    a_a = p[P_AA]
    a_b = p[P_AB]
    v_a = p[P_VOA] + a_a * x_p
    v_b = p[P_VOB] - a_b * x_p
    q_cross = q_leak + q_il
    dp_a = beta_eff(p_a, p[P_BETA], q[Q_AIR], q[Q_POLY]) / v_a * (
        q_pump - q_cross - q_ea + q_ca + q_cka - q_ra - a_a * v_p)
    dp_b = beta_eff(p_b, p[P_BETA], q[Q_AIR], q[Q_POLY]) / v_b * (
        -q_pump + q_cross - q_eb + q_cb + q_ckb - q_rb + a_b * v_p)

    s = x_p / p[P_L1]
    if s > _SIN_MAX:
        s = _SIN_MAX
    elif s < -_SIN_MAX:
        s = -_SIN_MAX
    f_grav = p[P_GRAV_FORCE] * s / math.sqrt(1.0 - s * s)
    f_stop = 0.0
    if x_p > p[P_XMAX]:
        f_stop = min(0.0, -p[P_K_STOP] * (x_p - p[P_XMAX]) - p[P_C_STOP] * v_p)
    elif x_p < p[P_XMIN]:
        f_stop = max(0.0, -p[P_K_STOP] * (x_p - p[P_XMIN]) - p[P_C_STOP] * v_p)
    f_fr = friction(v_p, p[P_F] * visc, q[Q_FC], q[Q_FS], q[Q_VS], q[Q_VT])
    dv = (a_a * p_a - a_b * p_b - f_fr - f_grav + f_stop) * p[P_INV_M_EQ]

    # Drive: second-order reference model on the speed, torque-limited motor.
    wn = q[Q_WN]
    dal = wn * wn * (p[P_KM] * u_volts - om) - 2.0 * q[Q_ZETA] * wn * al
    dom, limited = drive_accel(al, dp, p[P_VD], q[Q_J2PI], q[Q_TMAX])
    if limited:  # the reference follows the motor (anti-windup)
        dal = wn * (dom - al)
    return v_p, dv, dp_a, dp_b, dom, dal


@njit(cache=True, error_model="numpy")
def truth_advance(x_p, v_p, p_a, p_b, om, al, u_volts, open_y, open_z, p, q, dt, n_sub):
    """RK4 over ``dt`` in ``n_sub`` sub-steps with the inputs held; returns the 6-tuple state."""
    h = dt / n_sub
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(n_sub):
        k1 = truth_rhs(x_p, v_p, p_a, p_b, om, al, u_volts, open_y, open_z, p, q)
        k2 = truth_rhs(x_p + h2 * k1[0], v_p + h2 * k1[1], p_a + h2 * k1[2], p_b + h2 * k1[3],
                       om + h2 * k1[4], al + h2 * k1[5], u_volts, open_y, open_z, p, q)
        k3 = truth_rhs(x_p + h2 * k2[0], v_p + h2 * k2[1], p_a + h2 * k2[2], p_b + h2 * k2[3],
                       om + h2 * k2[4], al + h2 * k2[5], u_volts, open_y, open_z, p, q)
        k4 = truth_rhs(x_p + h * k3[0], v_p + h * k3[1], p_a + h * k3[2], p_b + h * k3[3],
                       om + h * k3[4], al + h * k3[5], u_volts, open_y, open_z, p, q)
        x_p += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        v_p += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        p_a += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        p_b += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        om += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
        al += h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5])
    return x_p, v_p, p_a, p_b, om, al


@njit(cache=True, error_model="numpy")
def viscosity_ratio(t, q):
    """``mu(t) / mu(0)`` of oil warming by ``dT (1 - exp(-t/tau))``: ``exp(-lambda dT(t))``."""
    return math.exp(-q[Q_VISC_LAMBDA] * q[Q_DT_TEMP] * (1.0 - math.exp(-t / q[Q_TAU_TEMP])))


@njit(cache=True, error_model="numpy")
def truth_sample_step(t, dt, st, ts, u_volts, sol_y, sol_z, p, q, n_sub, normal):
    """One loop sample of the truth plant from time ``t``: spools, plant, leak turbulence.

    ``st`` is ``[x_p, v_p, p_a, p_b, omega]`` and ``ts`` the extra state
    (slots ``S_*``), both updated in place; ``normal`` is one standard normal
    for the leak-flow fluctuation of this sample.
    """
    q[Q_VISC] = viscosity_ratio(t, q)
    tau = q[Q_VALVE_TAU]
    g = 1.0 if tau <= 0.0 else -math.expm1(-dt / tau)
    ts[S_SPOOL_Y] += g * ((1.0 if sol_y else 0.0) - ts[S_SPOOL_Y])
    ts[S_SPOOL_Z] += g * ((1.0 if sol_z else 0.0) - ts[S_SPOOL_Z])
    o_y = spool_opening(ts[S_SPOOL_Y], q[Q_OVERLAP])
    o_z = spool_opening(ts[S_SPOOL_Z], q[Q_OVERLAP])
    r = truth_advance(st[0], st[1], st[2], st[3], st[4], ts[S_ALPHA], u_volts, o_y, o_z, p, q, dt, n_sub)
    st[0], st[1], st[2], st[3], st[4] = r[0], r[1], r[2], r[3], r[4]
    ts[S_ALPHA] = r[5]
    # Leak-jet turbulence: a flow fluctuation q' (rms turb_intensity |Q_leak|, correlation
    # time tc) exchanges the volume dV = q' dt between the chambers; for dt >> tc its
    # integral is a Wiener increment of variance 2 tc sigma^2 dt.
    if q[Q_TURB_I] > 0.0 and p[P_KL] > 0.0:
        ql = leak_flow(st[2] - st[3], p[P_KL], q[Q_LEAK_C], q[Q_VISC])
        dv = q[Q_TURB_I] * abs(ql) * math.sqrt(2.0 * q[Q_TURB_TC] * dt) * normal
        v_a = p[P_VOA] + p[P_AA] * st[0]
        v_b = p[P_VOB] - p[P_AB] * st[0]
        st[2] -= beta_eff(st[2], p[P_BETA], q[Q_AIR], q[Q_POLY]) / v_a * dv
        st[3] += beta_eff(st[3], p[P_BETA], q[Q_AIR], q[Q_POLY]) / v_b * dv


@njit(cache=True, error_model="numpy")
def transducer_step(ts, p_a, p_b, q, dt):
    """Transducer outputs at the sample: first-order bandwidth, then gain and offset error (Pa)."""
    tau = q[Q_TAU_S]
    g = 1.0 if tau <= 0.0 else -math.expm1(-dt / tau)
    ts[S_PF_A] += g * (p_a - ts[S_PF_A])
    ts[S_PF_B] += g * (p_b - ts[S_PF_B])
    return ((1.0 + q[Q_GAIN_A]) * ts[S_PF_A] + q[Q_OFF_A],
            (1.0 + q[Q_GAIN_B]) * ts[S_PF_B] + q[Q_OFF_B])


def truth_substep(truth: TruthParams, max_substep: float = 5e-4) -> float:
    """RK4 sub-step for the truth plant: the design limit and the friction sign's slope."""
    from eha.plant.model import stable_substep

    p = truth.plant
    h = stable_substep(p, max_substep)
    fric_rate = truth.coulomb_n * truth.static_ratio / truth.sign_v / p.reflected_mass
    return min(h, 2.0 / max(fric_rate, 1e-9))


def truth_initial(truth: TruthParams) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(state[5], extra[N_TS])``: the design rest state, spools centred, transducers settled."""
    x = rest_state(truth.plant)
    ts = np.zeros(N_TS)
    ts[S_PF_A], ts[S_PF_B] = x[2], x[3]
    return x, ts


class TruthPlant:
    """Stateful truth plant with the interface of :class:`eha.plant.EHAPlant` (faults at run time).

    ``measured_pressures()`` gives what the transducers output at the current
    state (bandwidth, offset, gain), to which the sensor chain adds noise.

    Examples
    --------
    >>> plant = TruthPlant(TruthParams(plant=PlantParams(m_load=163.0)))
    >>> for k in range(3000):
    ...     _ = plant.step(k * 1e-3, 1e-3, 3.0, True, False)
    >>> 0.9 < plant.velocity / (3.0 * 5.8 * 8e-6 / 3167e-6) < 1.0
    True
    """

    def __init__(self, truth: TruthParams, max_substep: float = 5e-4, seed: int = 0) -> None:
        self.truth = truth
        self.max_substep = float(max_substep)
        self._rng = np.random.default_rng([0x6C65_616B, int(seed)])
        self.reset()

    def reset(self) -> np.ndarray:
        self.params = self.truth.plant
        self._p = self.params.to_array()
        self._q = self.truth.to_array()
        self._h = truth_substep(self.truth, self.max_substep)
        self.x, self.ts = truth_initial(self.truth)
        self.t = 0.0
        return self.x.copy()

    def step(self, t: float, dt: float, u_volts: float, sol_y: bool, sol_z: bool) -> np.ndarray:
        n_sub = max(1, math.ceil(dt / self._h - 1e-9))
        truth_sample_step(float(t), float(dt), self.x, self.ts, float(u_volts), bool(sol_y), bool(sol_z),
                          self._p, self._q, n_sub, float(self._rng.standard_normal()))
        transducer_step(self.ts, self.x[2], self.x[3], self._q, float(dt))
        self.t = t + dt
        return self.x.copy()

    def measured_pressures(self) -> tuple[float, float]:
        """Transducer outputs (Pa) before noise and ADC."""
        q = self._q
        return ((1.0 + q[Q_GAIN_A]) * self.ts[S_PF_A] + q[Q_OFF_A],
                (1.0 + q[Q_GAIN_B]) * self.ts[S_PF_B] + q[Q_OFF_B])

    def _update(self, **changes) -> None:
        self.params = PlantParams(**self.params.model_copy(update=changes).model_dump())
        self._p = self.params.to_array()
        self._h = min(self._h, truth_substep(self.truth.model_copy(update={"plant": self.params}),
                                             self.max_substep))

    def set_leakage_coeff(self, k: float) -> None:
        """Set the leak path's turbulent coefficient ``K`` (see :meth:`TruthParams.leak_coeff`)."""
        self._update(K_l=float(k))

    def set_leakage_lpm(self, q_lpm: float, dp_pa: float) -> None:
        """Set the leak path so that it passes ``q_lpm`` L/min at ``dp_pa`` (reference viscosity)."""
        self._update(K_l=self.truth.leak_coeff(q_lpm, dp_pa))

    def set_bulk_modulus(self, beta: float) -> None:
        """Set the liquid bulk modulus (the high-pressure asymptote of ``beta_eff``), Pa."""
        self._update(beta_e=float(beta))

    def set_load_mass(self, kg: float) -> None:
        self._update(m_load=float(kg))

    def flows(self) -> dict[str, float]:
        """The fault leak flow (a -> b, m^3/s) at the current state (key ``leakage``)."""
        return {"leakage": float(leak_flow(self.x[2] - self.x[3], self._p[P_KL], self._q[Q_LEAK_C],
                                           self._q[Q_VISC]))}

    @property
    def position(self) -> float:
        return float(self.x[0])

    @property
    def velocity(self) -> float:
        return float(self.x[1])

    @property
    def p_a(self) -> float:
        return float(self.x[2])

    @property
    def p_b(self) -> float:
        return float(self.x[3])

    @property
    def omega_m(self) -> float:
        return float(self.x[4])
