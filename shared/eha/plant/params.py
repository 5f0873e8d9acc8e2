"""Physical parameters of the single-rod EHA test rig.

Every field is in SI units. Values marked "Table 2.2" come from the thesis
(Table 2.2 of the specification); values marked "identified" are not given by
the thesis and were chosen within physically plausible ranges as documented in
``docs/model.md`` (section "Identification").

The numba kernels of :mod:`eha.plant.model` take the parameters as one flat
``float64`` array; :meth:`PlantParams.to_array` builds it and the ``P_*``
integer constants below name its slots.

References
----------
.. [1] Thesis, chapter 2, eqs (1)-(14) and Table 2.2; ERRATA "Plant model".
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

PSI = 6894.757293168
"""One pound per square inch in pascal."""

LPM = 1.0e-3 / 60.0
"""One litre per minute in m^3/s."""

# Slots of the flat parameter array consumed by the numba kernels.  Derived
# quantities (A_b, inverse reflected mass, gravity force amplitude, inverse
# time constant) are precomputed so the derivative function, evaluated 16
# times per 1 ms loop sample, does as few divisions as possible.
P_VD = 0
P_INV_TAU_M = 1  # 1 / tau_m
P_KM = 2
P_AA = 3
P_AB = 4
P_BETA = 5
P_F = 6
P_L1 = 7
P_INV_M_EQ = 8  # 1 / reflected mass
P_GRAV_FORCE = 9  # gravity moment / l1
P_VOA = 10
P_VOB = 11
P_XMIN = 12
P_XMAX = 13
P_PC = 14
P_CV_SG = 15
P_DP_SMOOTH = 16
P_P_RELIEF = 17
P_G_RELIEF = 18
P_DP_CHECK = 19
P_G_CHECK = 20
P_KL = 21
P_K_PUMP_LEAK = 22
P_K_STOP = 23
P_C_STOP = 24
N_PARAMS = 25


def leakage_coeff_from_lpm(q_lpm: float, dp_pa: float) -> float:
    """Turbulent leakage coefficient giving a stated flow at a stated pressure drop.

    Inverts the orifice law of eq (14), ``Q_l = K_l sqrt(|p_a - p_b|)``.

    Parameters
    ----------
    q_lpm : float
        Leakage flow in L/min (>= 0).
    dp_pa : float
        Pressure difference across the leak, in Pa (> 0), at which that flow
        is observed.

    Returns
    -------
    float
        ``K_l`` in m^3/(s*sqrt(Pa)).

    Examples
    --------
    7 L/min at 3 MPa (ERRATA "Plant model": K_l is about 5-8e-8):

    >>> round(leakage_coeff_from_lpm(7.0, 3e6) * 1e8, 2)
    6.74
    """
    if q_lpm < 0.0:
        raise ValueError("leakage flow must be >= 0 L/min")
    if dp_pa <= 0.0:
        raise ValueError("pressure difference must be > 0 Pa")
    return q_lpm * LPM / math.sqrt(dp_pa)


def leakage_lpm_from_coeff(k_l: float, dp_pa: float) -> float:
    """Leakage flow in L/min produced by ``K_l`` at pressure difference ``dp_pa``.

    Inverse of :func:`leakage_coeff_from_lpm`.
    """
    if dp_pa < 0.0:
        raise ValueError("pressure difference must be >= 0 Pa")
    return k_l * math.sqrt(dp_pa) / LPM


class PlantParams(BaseModel):
    """Parameter set of the EHA plant (hydraulics, linkage, valves, faults).

    Geometry convention: ``x_p = 0`` is the home position (arm vertical,
    ``theta = 0``); positive ``x_p`` extends the cylinder.  The linkage follows
    the thesis's horizontal-cylinder simplification ``x_p = l1 sin(theta)``
    (eqs 1-3), so the load is a pendulum hanging from the hinge: moving away
    from home in either direction lifts it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    # --- pump and servomotor (Table 2.2) -----------------------------------
    V_d: float = Field(8e-6, gt=0, description="Pump displacement, m^3/rev (Table 2.2).")
    tau_m: float = Field(
        1.0 / 3.0,
        gt=0,
        description="Servomotor time constant, s. Table 2.2 gives 3 '1/s' used as a "
        "rate in eq 7: the time constant is 1/3 s (ERRATA).",
    )
    K_m: float = Field(5.8, gt=0, description="Servomotor gain, rev/(s*V) (Table 2.2).")

    # --- cylinder (Table 2.2) ----------------------------------------------
    A_a: float = Field(3167e-6, gt=0, description="Cap-side piston area, m^2 (Table 2.2).")
    alpha_ab: float = Field(
        0.75, gt=0, lt=1, description="Area ratio A_b/A_a, eq 4 (Table 2.2)."
    )
    beta_e: float = Field(
        689e6, gt=0, description="Effective bulk modulus, Pa (Table 2.2; a fault parameter)."
    )
    m_rod: float = Field(10.0, gt=0, description="Piston and rod mass, kg (Table 2.2).")
    f: float = Field(
        900.0, ge=0, description="Viscous damping coefficient, N*s/m (Table 2.2)."
    )
    x_min: float = Field(
        -0.25,
        lt=0,
        description="Retracted hard end stop, m from home (identified, see docs/model.md).",
    )
    x_max: float = Field(
        0.25,
        gt=0,
        description="Extended hard end stop, m from home (identified, see docs/model.md).",
    )
    V_oa: float = Field(
        1.29e-3,
        gt=0,
        description="Cap-side volume (chamber + lines) at home, m^3 (identified from "
        "C = 3.46e-12 m^3/Pa, see docs/model.md).",
    )
    V_ob: float = Field(
        1.094e-3,
        gt=0,
        description="Rod-side volume (chamber + lines) at home, m^3 (identified from "
        "C = 3.46e-12 m^3/Pa, see docs/model.md).",
    )

    # --- arm linkage (Table 2.2, Appendix A) ---------------------------------
    l1: float = Field(0.3, gt=0, description="Effort arm length, m (Table 2.2).")
    l2: float = Field(1.2, gt=0, description="Load arm length, m (Table 2.2).")
    m_load: float = Field(
        0.0, ge=0, description="Load mass at l2, kg (Table 2.2 range 0-367; a fault parameter)."
    )
    m_arm: float = Field(
        40.0, ge=0, description="Mass of the bare arm, kg (identified, see docs/model.md)."
    )
    l_arm_cg: float = Field(
        0.6,
        ge=0,
        description="Hinge-to-centre-of-gravity distance of the bare arm, m (identified).",
    )
    I_arm: float = Field(
        19.2,
        ge=0,
        description="Moment of inertia of the bare arm about the hinge, kg*m^2 (identified).",
    )
    g: float = Field(9.81, gt=0, description="Gravitational acceleration, m/s^2.")

    # --- charge circuit, directional and flow-control valves ------------------
    p_charge: float = Field(
        80.0 * PSI,
        gt=0,
        description="Charge-pump pressure = cracking pressure p0 of its relief valve, Pa "
        "(80 psi, section 2.2).",
    )
    C_v: float = Field(
        4e-8,
        gt=0,
        description="Flow coefficient of the flow-control orifice V2 in eqs 12/13, "
        "m^3/(s*sqrt(Pa)) (identified).",
    )
    sg: float = Field(0.87, gt=0, description="Specific gravity of the oil (identified).")
    dp_smooth: float = Field(
        2e4,
        gt=0,
        description="Pressure scale of the laminar region of the smoothed signed square "
        "root used in eqs 12-14, Pa (ERRATA; identified).",
    )
    p_relief: float = Field(
        6.7e6,
        gt=0,
        description="Cracking pressure of the main relief valves, Pa (ch. 3, ~6.7 MPa).",
    )
    G_relief: float = Field(
        2e-9,
        gt=0,
        description="Pressure-flow gradient of the main relief valves above cracking, "
        "m^3/(s*Pa) (identified: full pump flow at +0.15 MPa).",
    )
    valve_tau: float = Field(
        0.03,
        ge=0,
        description="Switching time constant of the solenoid directional valve V1, s: each "
        "path opens/closes as a first-order lag of its solenoid (0 = instantaneous; "
        "identified from Table 2.3, see docs/model.md).",
    )
    dp_check: float = Field(
        35e3, ge=0, description="Cracking pressure of the make-up check valves, Pa (identified)."
    )
    G_check: float = Field(
        1.5e-9,
        gt=0,
        description="Pressure-flow gradient of the make-up check valves, m^3/(s*Pa) (identified).",
    )

    # --- leakage -------------------------------------------------------------
    K_l: float = Field(
        0.0,
        ge=0,
        description="Turbulent internal (cross-port) leakage coefficient of eq 14, "
        "m^3/(s*sqrt(Pa)); 0 = healthy (a fault parameter; ERRATA: 7 L/min at 2-5 MPa "
        "is 5-8e-8).",
    )
    K_pump_leak: float = Field(
        0.0,
        ge=0,
        description="Laminar cross-port leakage of the pump, m^3/(s*Pa); 0 = the ideal pump "
        "of eq 6 (identified, see docs/model.md; 2.5e-12 is 1 L/min at 6.7 MPa).",
    )

    # --- hard end stops --------------------------------------------------------
    k_stop: float = Field(
        5e7, gt=0, description="Contact stiffness of the hard end stops, N/m (identified)."
    )
    c_stop: float = Field(
        2e4, ge=0, description="Contact damping of the hard end stops, N*s/m (identified)."
    )

    @model_validator(mode="after")
    def _volumes_positive(self) -> PlantParams:
        # Each chamber must keep a positive volume over the whole stroke,
        # including a small end-stop penetration.
        if self.V_oa + self.A_a * self.x_min <= 0.0:
            raise ValueError("V_oa too small: cap-side volume vanishes at x_min")
        if self.V_ob - self.A_b * self.x_max <= 0.0:
            raise ValueError("V_ob too small: rod-side volume vanishes at x_max")
        if self.x_max >= self.l1 or -self.x_min >= self.l1:
            raise ValueError("stroke must stay within |x_p| < l1 (x_p = l1 sin(theta))")
        return self

    @property
    def A_b(self) -> float:
        """Rod-side area ``alpha_ab * A_a``, m^2 (eq 4)."""
        return self.alpha_ab * self.A_a

    @property
    def reflected_mass(self) -> float:
        """Mass seen by the piston: ``m_rod + (I_arm + m_load l2^2) / l1^2``, kg (eq 3)."""
        inertia = self.I_arm + self.m_load * self.l2**2
        return self.m_rod + inertia / self.l1**2

    @property
    def gravity_moment(self) -> float:
        """Gravity moment amplitude ``g (m_load l2 + m_arm l_arm_cg)``, N*m (eq 1)."""
        return self.g * (self.m_load * self.l2 + self.m_arm * self.l_arm_cg)

    @property
    def compliance(self) -> float:
        """Hydraulic compliance ``(V_oa + V_ob) / beta_e`` at home, m^3/Pa (Table 2.2: C)."""
        return (self.V_oa + self.V_ob) / self.beta_e

    @property
    def max_pump_flow(self) -> float:
        """Steady pump flow at 6.4 V, m^3/s."""
        return self.K_m * 6.4 * self.V_d

    def with_leakage_lpm(self, q_lpm: float, dp_pa: float) -> PlantParams:
        """Copy with ``K_l`` set to leak ``q_lpm`` L/min at ``dp_pa`` Pa."""
        return self.model_copy(update={"K_l": leakage_coeff_from_lpm(q_lpm, dp_pa)})

    def to_array(self) -> np.ndarray:
        """Flat ``float64`` parameter array for the numba kernels (slots ``P_*``)."""
        p = np.empty(N_PARAMS, dtype=np.float64)
        p[P_VD] = self.V_d
        p[P_INV_TAU_M] = 1.0 / self.tau_m
        p[P_KM] = self.K_m
        p[P_AA] = self.A_a
        p[P_AB] = self.A_b
        p[P_BETA] = self.beta_e
        p[P_F] = self.f
        p[P_L1] = self.l1
        p[P_INV_M_EQ] = 1.0 / self.reflected_mass
        p[P_GRAV_FORCE] = self.gravity_moment / self.l1
        p[P_VOA] = self.V_oa
        p[P_VOB] = self.V_ob
        p[P_XMIN] = self.x_min
        p[P_XMAX] = self.x_max
        p[P_PC] = self.p_charge
        p[P_CV_SG] = self.C_v / math.sqrt(self.sg)
        p[P_DP_SMOOTH] = self.dp_smooth
        p[P_P_RELIEF] = self.p_relief
        p[P_G_RELIEF] = self.G_relief
        p[P_DP_CHECK] = self.dp_check
        p[P_G_CHECK] = self.G_check
        p[P_KL] = self.K_l
        p[P_K_PUMP_LEAK] = self.K_pump_leak
        p[P_K_STOP] = self.k_stop
        p[P_C_STOP] = self.c_stop
        return p
