"""Nonlinear EHA plant: servomotor, pump, chambers, valves, linkage, end stops.

State ``x = [x_p, v_p, p_a, p_b, omega_m]`` (m, m/s, Pa, Pa, rev/s) and input
``u = [u_volts, open_y, open_z]`` (V, 0..1, 0..1): the opening fractions of the
two directional-valve paths.  :class:`EHAPlant` turns the solenoid booleans
into openings with the valve's first-order switching lag (:func:`valve_opening`).
The equations are those of the thesis (chapter 2, eqs 1-14) with the
corrections of the ERRATA; the physical form chosen for each element is
documented in ``docs/model.md``:

* servomotor: first-order lag ``tau_m d(omega)/dt = K_m u - omega`` (eq 7,
  ``tau_m = 1/3 s``);
* bidirectional pump: ``Q_p = omega V_d`` from side b to side a (eq 6), plus an
  optional laminar cross-port pump leakage;
* chambers with compressibility (eqs 8/9): ``dp/dt = beta_e/V (Q_in - dV/dt)``
  with ``V_a = V_oa + A_a x_p`` and ``V_b = V_ob - A_b x_p``;
* directional valve V1: solenoid y connects side b, solenoid z side a (each
  path opening with the switching lag ``valve_tau``), to the charge line held
  at ``p_charge`` (the cracking pressure ``p0`` of the charge relief valve)
  through the flow-control orifice of eqs 12/13, written as one
  bidirectional orifice ``C_v/sqrt(sg) * ssqrt(p_charge - p_side)`` (make-up
  flow in quadrants 1/2, discharge to tank in quadrants 3/4);
* internal leakage ``K_l ssqrt(p_a - p_b)`` from a to b (eq 14, smoothed);
* make-up check valves from the charge line and main relief valves into it;
* piston + reflected arm inertia and pendulum gravity load (eqs 3, 10),
  viscous friction, penalty hard end stops.

``ssqrt(dp) = dp / (dp^2 + dp_s^2)^(1/4)`` is sign(dp)*sqrt(|dp|) for
``|dp| >> dp_s`` and linear (laminar) near zero, as the ERRATA requires.

All kernels are ``numba.njit(cache=True)`` functions over a flat float64
parameter array (slots ``P_*`` of :mod:`eha.plant.params`); :class:`EHAPlant`
is the Python wrapper.

References
----------
.. [1] Thesis, chapter 2, eqs (1)-(14), Table 2.2, Appendix A.
.. [2] python-control, ``NonlinearIOSystem`` ``updfcn(t, x, u, params)``
   convention.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from eha.plant.params import (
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
    P_K_PUMP_LEAK,
    P_K_STOP,
    P_KL,
    P_KM,
    P_L1,
    P_INV_M_EQ,
    P_P_RELIEF,
    P_PC,
    P_INV_TAU_M,
    P_VD,
    P_VOA,
    P_VOB,
    P_XMAX,
    P_XMIN,
    PlantParams,
    leakage_coeff_from_lpm,
)

X_POS = 0
X_VEL = 1
X_PA = 2
X_PB = 3
X_OMEGA = 4
N_STATES = 5

U_VOLTS = 0
U_OPEN_Y = 1  # opening of the b-side path (solenoid y)
U_OPEN_Z = 2  # opening of the a-side path (solenoid z)
N_INPUTS = 3

# Slots of the array returned by :func:`plant_flows` (all m^3/s).
F_PUMP = 0  # pump delivery b -> a
F_LEAK = 1  # internal (fault) leakage a -> b
F_PUMP_LEAK = 2  # laminar pump cross-port leakage a -> b
F_COMP_A = 3  # directional/flow-control valve, charge line -> a
F_COMP_B = 4  # directional/flow-control valve, charge line -> b
F_CHECK_A = 5  # make-up check valve, charge line -> a
F_CHECK_B = 6  # make-up check valve, charge line -> b
F_RELIEF_A = 7  # relief valve, a -> charge line
F_RELIEF_B = 8  # relief valve, b -> charge line
N_FLOWS = 9

# sin(theta) is clamped below 1 so that a deep end-stop penetration cannot
# make the pendulum load singular (x_p = l1 sin(theta)).
_SIN_MAX = 0.995


@njit(cache=True, error_model="numpy")
def ssqrt(dp, dp_s):
    """Signed square root ``dp / (dp^2 + dp_s^2)^(1/4)`` smoothed near zero.

    Equals ``sign(dp) sqrt(|dp|)`` to within 1 % for ``|dp| > 7 dp_s`` and has
    the finite slope ``1/sqrt(dp_s)`` at zero (ERRATA, eq 14).
    """
    return dp / math.sqrt(math.sqrt(dp * dp + dp_s * dp_s))


@njit(cache=True, error_model="numpy")
def _flows(x_p, p_a, p_b, omega, open_y, open_z, p):
    """The nine flows of the circuit (slots ``F_*``), m^3/s."""
    pc = p[P_PC]
    dps = p[P_DP_SMOOTH]
    q_pump = omega * p[P_VD]
    q_leak = 0.0
    if p[P_KL] > 0.0:
        q_leak = p[P_KL] * ssqrt(p_a - p_b, dps)
    q_pleak = p[P_K_PUMP_LEAK] * (p_a - p_b)
    # open_y / open_z: opening fractions (0..1) of the b-side and a-side paths.
    q_ca = 0.0
    if open_z > 0.0:
        q_ca = open_z * p[P_CV_SG] * ssqrt(pc - p_a, dps)
    q_cb = 0.0
    if open_y > 0.0:
        q_cb = open_y * p[P_CV_SG] * ssqrt(pc - p_b, dps)
    q_cka = p[P_G_CHECK] * max(0.0, pc - p_a - p[P_DP_CHECK])
    q_ckb = p[P_G_CHECK] * max(0.0, pc - p_b - p[P_DP_CHECK])
    q_ra = p[P_G_RELIEF] * max(0.0, p_a - p[P_P_RELIEF])
    q_rb = p[P_G_RELIEF] * max(0.0, p_b - p[P_P_RELIEF])
    return q_pump, q_leak, q_pleak, q_ca, q_cb, q_cka, q_ckb, q_ra, q_rb


@njit(cache=True, error_model="numpy")
def _rhs(x_p, v_p, p_a, p_b, omega, u_volts, open_y, open_z, p):
    """Time derivative of the state as a 5-tuple (allocation free)."""
    q_pump, q_leak, q_pleak, q_ca, q_cb, q_cka, q_ckb, q_ra, q_rb = _flows(
        x_p, p_a, p_b, omega, open_y, open_z, p
    )
    a_a = p[P_AA]
    a_b = p[P_AB]
    beta = p[P_BETA]
    v_a = p[P_VOA] + a_a * x_p
    v_b = p[P_VOB] - a_b * x_p
    q_cross = q_leak + q_pleak
    dp_a = beta / v_a * (q_pump - q_cross + q_ca + q_cka - q_ra - a_a * v_p)
    dp_b = beta / v_b * (-q_pump + q_cross + q_cb + q_ckb - q_rb + a_b * v_p)

    # Pendulum load of eq 3: F = m g (l2/l1) tan(theta), x_p = l1 sin(theta).
    s = x_p / p[P_L1]
    if s > _SIN_MAX:
        s = _SIN_MAX
    elif s < -_SIN_MAX:
        s = -_SIN_MAX
    f_grav = p[P_GRAV_FORCE] * s / math.sqrt(1.0 - s * s)

    # Penalty end stops: spring-damper that can only push the piston back.
    f_stop = 0.0
    if x_p > p[P_XMAX]:
        f_stop = min(0.0, -p[P_K_STOP] * (x_p - p[P_XMAX]) - p[P_C_STOP] * v_p)
    elif x_p < p[P_XMIN]:
        f_stop = max(0.0, -p[P_K_STOP] * (x_p - p[P_XMIN]) - p[P_C_STOP] * v_p)

    force = a_a * p_a - a_b * p_b - p[P_F] * v_p - f_grav + f_stop
    dv = force * p[P_INV_M_EQ]
    domega = (p[P_KM] * u_volts - omega) * p[P_INV_TAU_M]
    return v_p, dv, dp_a, dp_b, domega


@njit(cache=True, error_model="numpy")
def updfcn(t, x, u, params):
    """State derivative in the python-control convention ``updfcn(t, x, u, params)``.

    Parameters
    ----------
    t : float
        Time, s (the plant is time invariant; kept for the convention).
    x : ndarray, shape (5,)
        State ``[x_p, v_p, p_a, p_b, omega_m]``.
    u : ndarray, shape (3,)
        Input ``[u_volts, open_y, open_z]`` (valve path openings 0..1).
    params : ndarray
        Flat parameter array from :meth:`PlantParams.to_array`.

    Returns
    -------
    ndarray, shape (5,)
        ``dx/dt``.
    """
    d = _rhs(x[0], x[1], x[2], x[3], x[4], u[0], u[1], u[2], params)
    out = np.empty(N_STATES)
    for i in range(N_STATES):
        out[i] = d[i]
    return out


@njit(cache=True, error_model="numpy")
def plant_flows(x, u, params):
    """Instantaneous circuit flows (slots ``F_*``), m^3/s, for conservation checks."""
    f = _flows(x[0], x[2], x[3], x[4], u[1], u[2], params)
    out = np.empty(len(f))
    for i in range(len(f)):
        out[i] = f[i]
    return out


@njit(cache=True, error_model="numpy")
def rk4_advance(x_p, v_p, p_a, p_b, omega, u_volts, open_y, open_z, p, dt, n_sub):
    """Advance the state by ``dt`` with ``n_sub`` classical RK4 sub-steps.

    The input is held constant over ``dt`` (zero-order hold, as the DAC and
    solenoid drivers do).  Returns the new state as a 5-tuple.
    """
    h = dt / n_sub
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(n_sub):
        k1 = _rhs(x_p, v_p, p_a, p_b, omega, u_volts, open_y, open_z, p)
        k2 = _rhs(
            x_p + h2 * k1[0], v_p + h2 * k1[1], p_a + h2 * k1[2], p_b + h2 * k1[3],
            omega + h2 * k1[4], u_volts, open_y, open_z, p,
        )
        k3 = _rhs(
            x_p + h2 * k2[0], v_p + h2 * k2[1], p_a + h2 * k2[2], p_b + h2 * k2[3],
            omega + h2 * k2[4], u_volts, open_y, open_z, p,
        )
        k4 = _rhs(
            x_p + h * k3[0], v_p + h * k3[1], p_a + h * k3[2], p_b + h * k3[3],
            omega + h * k3[4], u_volts, open_y, open_z, p,
        )
        x_p += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        v_p += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        p_a += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        p_b += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        omega += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
    return x_p, v_p, p_a, p_b, omega


@njit(cache=True, error_model="numpy")
def step_state(x, u, params, dt, n_sub):
    """Advance state array ``x`` in place by ``dt`` under input ``u`` (see :func:`rk4_advance`)."""
    r = rk4_advance(x[0], x[1], x[2], x[3], x[4], u[0], u[1], u[2], params, dt, n_sub)
    for i in range(N_STATES):
        x[i] = r[i]


DEFAULT_MAX_SUBSTEP = 5e-4
"""Largest RK4 sub-step for accuracy, s.  Against a 1/16 ms reference the
chamber pressures differ by at most ~7 kPa at 0.5 ms even while a relief valve
is open (docs/model.md, "Integrator")."""

RK4_STABILITY_MARGIN = 2.0
"""Largest ``h |lambda|`` allowed for the stiffest mode (the RK4 stability
limit on the negative real axis is 2.785)."""


def stiffest_rate(params: PlantParams) -> float:
    """Upper estimate of the fastest eigenvalue magnitude of the plant, 1/s.

    The stiffest mode is a chamber pressure discharging through the largest
    valve conductance (relief or check gradient, or the slope of the smoothed
    orifices at zero) into its smallest volume (end of stroke):
    ``beta_e G_max / V_min``.  The mechanical modes (hydraulic spring, end-stop
    contact on the reflected mass) are included for completeness.  At the
    default parameters this gives 2766 1/s; the largest eigenvalue of the
    numerical Jacobian over the operating envelope (end stops, relief open,
    either valve state) is 2767 1/s.
    """
    v_min = min(params.V_oa + params.A_a * params.x_min, params.V_ob - params.A_b * params.x_max)
    root = math.sqrt(params.dp_smooth)
    g_max = max(
        params.G_relief,
        params.G_check,
        params.C_v / math.sqrt(params.sg) / root,
    ) + params.K_l / root + params.K_pump_leak
    pressure_pole = params.beta_e * g_max / v_min
    m = params.reflected_mass
    k_h = params.beta_e * (params.A_a**2 + params.A_b**2) / v_min
    mech = math.sqrt((k_h + params.k_stop) / m) + params.c_stop / m
    return max(pressure_pole, mech)


def stable_substep(params: PlantParams, max_substep: float = DEFAULT_MAX_SUBSTEP) -> float:
    """Sub-step that keeps RK4 stable for ``params`` and accurate: min of both limits, s."""
    return min(max_substep, RK4_STABILITY_MARGIN / stiffest_rate(params))


def n_substeps(dt: float, max_substep: float = DEFAULT_MAX_SUBSTEP) -> int:
    """Number of equal RK4 sub-steps so that each is at most ``max_substep``."""
    if dt <= 0.0:
        raise ValueError("dt must be > 0")
    return max(1, math.ceil(dt / max_substep - 1e-9))


def gravity_force(params: PlantParams, x_p: float) -> float:
    """Pendulum load on the piston at position ``x_p``, N (eq 3, positive resists extension)."""
    s = min(max(x_p / params.l1, -_SIN_MAX), _SIN_MAX)
    return params.gravity_moment / params.l1 * s / math.sqrt(1.0 - s * s)


def valve_gain(dt: float, tau: float) -> float:
    """Per-sample gain ``1 - exp(-dt/tau)`` of the valve opening lag (1 for ``tau = 0``)."""
    return 1.0 if tau <= 0.0 else -math.expm1(-dt / tau)


@njit(cache=True, error_model="numpy")
def valve_opening(opening, command, gain):
    """Advance one valve path's opening toward its solenoid command (0 or 1).

    Exact zero-order-hold discretisation of ``tau d(o)/dt = command - o``
    over one sample, applied at the start of the sample; the opening is then
    held over the sample's RK4 sub-steps.
    """
    return opening + gain * (command - opening)


def rest_state(params: PlantParams, x_p: float = 0.0) -> np.ndarray:
    """Static equilibrium at ``x_p`` (default home) with the directional valve centred.

    The chamber on the low-pressure side of the load sits at the charge
    pressure and the blocked other one carries the force balance
    ``A_a p_a = A_b p_b + F_grav(x_p)``.  At home ``F_grav = 0``, so
    ``p_a = p_charge`` (the initial P_A = 0.55 MPa of chapter 4) and
    ``p_b = p_charge / alpha_ab``: both chambers at the charge pressure would
    push the single-rod piston out with ``(A_a - A_b) p_charge``.
    """
    pc = params.p_charge
    f = gravity_force(params, x_p)
    p_b = (params.A_a * pc - f) / params.A_b
    if p_b >= pc:
        p_a = pc
    else:
        p_a = (params.A_b * pc + f) / params.A_a
        p_b = pc
    return np.array([x_p, 0.0, p_a, p_b, 0.0])


class EHAPlant:
    """Stateful wrapper of the plant kernels with run-time fault injection.

    Parameters
    ----------
    params : PlantParams
        Parameter set (copied; faults change the copy).
    x0 : array_like, shape (5,), optional
        Initial state ``[x_p, v_p, p_a, p_b, omega_m]``; defaults to
        :func:`rest_state` (static equilibrium at home, valve centred).
    max_substep : float, optional
        Largest RK4 sub-step for accuracy, s; the step actually used is
        :func:`stable_substep` of the current parameters (faults included).

    Examples
    --------
    Extending against 163 kg at 3 V: the velocity is the pump flow over A_a.

    >>> plant = EHAPlant(PlantParams(m_load=163.0))
    >>> t = 0.0
    >>> for _ in range(2500):
    ...     x = plant.step(t, 1e-3, 3.0, True, False)
    ...     t += 1e-3
    >>> round(plant.velocity / (3.0 * 5.8 * 8e-6 / 3167e-6), 2)
    1.0
    """

    def __init__(self, params: PlantParams, x0=None, max_substep: float = DEFAULT_MAX_SUBSTEP):
        self._params0 = params
        self.params = params
        self._p = params.to_array()
        self.max_substep = float(max_substep)
        self._h = stable_substep(params, self.max_substep)
        self._x0 = rest_state(params) if x0 is None else np.asarray(x0, dtype=np.float64).copy()
        if self._x0.shape != (N_STATES,):
            raise ValueError("x0 must have 5 elements [x_p, v_p, p_a, p_b, omega_m]")
        self.x = self._x0.copy()
        self.u = np.zeros(N_INPUTS)  # [u_volts, open_y, open_z] of the last step
        self.t = 0.0

    # -- simulation -----------------------------------------------------------
    def reset(self, x0=None) -> np.ndarray:
        """Restore the initial state and the parameters given at construction."""
        if x0 is not None:
            self._x0 = np.asarray(x0, dtype=np.float64).copy()
        self.params = self._params0
        self._p = self._params0.to_array()
        self._h = stable_substep(self.params, self.max_substep)
        self.x = self._x0.copy()
        self.u[:] = 0.0
        self.t = 0.0
        return self.x.copy()

    def step(self, t: float, dt: float, u_volts: float, sol_y: bool, sol_z: bool) -> np.ndarray:
        """Advance from time ``t`` to ``t + dt`` with the inputs held; return the new state.

        The valve paths first move toward the solenoid commands with the
        switching lag ``valve_tau`` (:func:`valve_opening`), then the plant is
        integrated with motor voltage and openings held.
        """
        gain = valve_gain(dt, self.params.valve_tau)
        self.u[U_VOLTS] = u_volts
        self.u[U_OPEN_Y] = valve_opening(self.u[U_OPEN_Y], 1.0 if sol_y else 0.0, gain)
        self.u[U_OPEN_Z] = valve_opening(self.u[U_OPEN_Z], 1.0 if sol_z else 0.0, gain)
        step_state(self.x, self.u, self._p, float(dt), n_substeps(dt, self._h))
        self.t = t + dt
        return self.x.copy()

    def derivative(self) -> np.ndarray:
        """``dx/dt`` at the current state and last input."""
        return updfcn(self.t, self.x, self.u, self._p)

    def flows(self) -> dict[str, float]:
        """Instantaneous flows in m^3/s at the current state and last input.

        Keys: ``pump`` (b->a), ``leakage`` (a->b), ``pump_leakage`` (a->b),
        ``comp_a``/``comp_b`` (charge line -> side), ``check_a``/``check_b``
        (charge line -> side), ``relief_a``/``relief_b`` (side -> charge line).
        """
        f = plant_flows(self.x, self.u, self._p)
        names = (
            "pump", "leakage", "pump_leakage", "comp_a", "comp_b",
            "check_a", "check_b", "relief_a", "relief_b",
        )
        return {n: float(v) for n, v in zip(names, f)}

    # -- faults ---------------------------------------------------------------
    def _update(self, **changes) -> None:
        self.params = self.params.model_copy(update=changes)
        # Re-validate (e.g. negative values) through a full construction.
        self.params = PlantParams(**self.params.model_dump())
        self._p = self.params.to_array()
        self._h = stable_substep(self.params, self.max_substep)

    def set_leakage_coeff(self, k_l: float) -> None:
        """Set the internal leakage coefficient ``K_l``, m^3/(s*sqrt(Pa))."""
        self._update(K_l=float(k_l))

    def set_leakage_lpm(self, q_lpm: float, dp_pa: float) -> None:
        """Set the leakage so that it passes ``q_lpm`` L/min at ``dp_pa`` Pa."""
        self._update(K_l=leakage_coeff_from_lpm(q_lpm, dp_pa))

    def set_bulk_modulus(self, beta: float) -> None:
        """Set the effective bulk modulus, Pa."""
        self._update(beta_e=float(beta))

    def set_load_mass(self, kg: float) -> None:
        """Set the load mass at the tip of the load arm, kg."""
        self._update(m_load=float(kg))

    @property
    def param_array(self) -> np.ndarray:
        """Copy of the flat parameter array currently in use."""
        return self._p.copy()

    # -- named state ----------------------------------------------------------
    @property
    def position(self) -> float:
        """Piston position from home, m."""
        return float(self.x[X_POS])

    @property
    def velocity(self) -> float:
        """Piston velocity, m/s."""
        return float(self.x[X_VEL])

    @property
    def p_a(self) -> float:
        """Cap-side pressure, Pa."""
        return float(self.x[X_PA])

    @property
    def p_b(self) -> float:
        """Rod-side pressure, Pa."""
        return float(self.x[X_PB])

    @property
    def omega_m(self) -> float:
        """Motor speed, rev/s."""
        return float(self.x[X_OMEGA])

    @property
    def valve_openings(self) -> tuple[float, float]:
        """Openings (0..1) of the b-side (solenoid y) and a-side (solenoid z) paths."""
        return float(self.u[U_OPEN_Y]), float(self.u[U_OPEN_Z])

    @property
    def load_pressure(self) -> float:
        """``p_L = p_a - alpha_ab p_b``, Pa (eq 5)."""
        return float(self.x[X_PA] - self.params.alpha_ab * self.x[X_PB])
