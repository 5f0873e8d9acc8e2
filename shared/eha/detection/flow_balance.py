"""Volumetric flow balance of the closed chamber: a model-based leakage estimate.

The fractal and wavelet indicators of thesis chapter 4 look for a change of
*roughness*.  On the identified model an internal leak is a smooth orifice
flow and changes the roughness by less than the healthy spread
(``docs/fault_detection.md``).  What a leak certainly changes is the volume
balance: the pump must deliver the flow that crosses the piston.  This module
estimates that cross-port flow from signals every rig has (motor command,
solenoid states, rod position, both chamber pressures) and the plate data of
the pump and cylinder, in the spirit of the parity-equation and
parameter-estimation methods for hydraulic actuators [1]_, [2]_.

Model (continuity of the chamber whose port is closed, eqs 9-10, 14 of the
thesis; ``docs/model.md``)::

    A closed (solenoid z off):  Q_p - A_a v - Q_x = (V_a / beta) dp_a/dt
    B closed (solenoid y off):  Q_p - A_b v - Q_x = -(V_b / beta) dp_b/dt
    Q_p = V_d omega,  tau_m domega/dt = K_m u - omega,  Q_x = K_l ssqrt(p_a - p_b)

Over a block of ``T`` seconds the balance is integrated exactly: the pumped
volume from the motor lag driven by the command (zero-order hold), the swept
volume from the position difference, the compressed volume from the pressure
difference at the block ends.  With ``y = (V_pumped - A dx) / T`` each valid
block gives one equation ``y = K_l s + c / beta`` with ``s`` the block mean of
``ssqrt(p_a - p_b)`` and ``c = V_a dp_a / T`` (A closed) or ``-V_b dp_b / T``
(B closed).  A least-squares fit over the blocks of the last ``window_s``
seconds estimates the leak coefficient ``K_l`` and the effective bulk modulus
``beta`` together, so a bulk-modulus change is not mistaken for a leak.  The
leak is reported as the flow it would pass at ``dp_ref`` (3 MPa: the unit of
the simulator's ``leakage_lpm`` fault), in L/min.

A block is used only where the equation holds: the solenoid of the open port
has not changed for ``settle_s`` (the valve lag), the closed chamber stays
``p_margin`` above the cracking level of its make-up check valve
(``p_charge - dp_check``: the valve is shut) and ``p_margin`` below the
relief pressure (both on a ``p_smooth_s`` moving average), and the motor-lag state has
converged since the last restart (``warmup_s``).

References
----------
.. [1] R. Isermann, *Fault-Diagnosis Systems*, Springer, 2006, ch. 10
   (parity equations) and ch. 9 (parameter estimation).
.. [2] L. An and N. Sepehri, "Hydraulic actuator leakage fault detection
   using extended Kalman filter", *Int. J. Fluid Power* 6(1), 41-51, 2005.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, model_validator
from scipy.signal import lfilter

from eha.plant.params import PSI

__all__ = [
    "FlowBalanceSettings",
    "FlowBalanceModel",
    "FlowBlocks",
    "FlowEstimate",
    "FlowBalance",
    "FlowDecision",
    "FlowDecisionResult",
    "flow_blocks",
    "flow_estimates",
    "calibrate_flow_balance",
    "fit_pump_gain",
    "THESIS_DOF_TABLE",
    "default_model",
]

M3S_TO_LPM = 6.0e4

#: Leak flow at 3 MPa (L/min) -> DoF: the DoF values the thesis's detector
#: latched at 1.5 / 3.2 / 7 L/min (section 5.4.3), so the arbiter sees the same
#: inputs as in the thesis.  Beyond the last point the last slope continues,
#: up to 1.
THESIS_DOF_TABLE = ((0.0, 0.0), (1.5, 0.07), (3.2, 0.15), (7.0, 0.8))


class FlowBalanceSettings(BaseModel):
    """Plate data of the rig and the block / window settings of the estimate.

    Defaults are Table 2.2 and the identified values of ``docs/model.md``;
    :meth:`from_plant` copies them from a :class:`~eha.plant.PlantParams`.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    V_d: PositiveFloat = Field(8e-6, description="pump displacement, m^3/rev")
    K_m: PositiveFloat = Field(5.8, description="motor gain, rev/(s V)")
    tau_m: PositiveFloat = Field(1.0 / 3.0, description="motor time constant, s")
    A_a: PositiveFloat = Field(3167e-6, description="cap-side area, m^2")
    A_b: PositiveFloat = Field(0.75 * 3167e-6, description="rod-side area, m^2")
    V_oa: PositiveFloat = Field(1.29e-3, description="cap-side volume at x = 0, m^3")
    V_ob: PositiveFloat = Field(1.094e-3, description="rod-side volume at x = 0, m^3")
    beta_nominal: PositiveFloat = Field(689e6, description="healthy effective bulk modulus, Pa")
    p_charge: PositiveFloat = Field(80.0 * PSI, description="charge pressure, Pa (80 psi)")
    p_relief: PositiveFloat = Field(6.7e6, description="relief pressure, Pa")
    dp_smooth: PositiveFloat = Field(2e4, description="smoothing of ssqrt near 0 (eq 14), Pa")
    dp_ref: PositiveFloat = Field(3e6, description="pressure drop at which the leak is stated, Pa")
    block_s: PositiveFloat = Field(0.5, description="block length, s")
    window_s: PositiveFloat = Field(10.0, description="blocks of the last window_s enter the fit, s")
    min_rows: PositiveInt = Field(6, description="valid equations needed for an estimate")
    settle_s: float = Field(0.15, ge=0, description="valve settling after a solenoid change, s")
    warmup_s: float = Field(2.0, ge=0, description="motor-lag convergence after a restart, s")
    dp_check: float = Field(35e3, ge=0, description="cracking pressure of the make-up check valves, Pa")
    p_margin: float = Field(
        0.05e6, ge=0, description="distance of the closed chamber from check-valve cracking and from relief, Pa")
    p_smooth_s: float = Field(
        0.025, ge=0, description="moving average of the pressure before its block minimum/maximum is taken, s")
    beta_prior: float = Field(
        0.05, ge=0,
        description="weight of the nominal bulk modulus in the fit, as a share of the pressure excitation")
    max_window_s: PositiveFloat = Field(
        10.0, description="a window with fewer than min_rows valid equations extends back up to this long, s")
    onset_min_rows: int = Field(
        0, ge=0, description="> 0: also fit the window's newest equations apart from its older ones (a change "
        "point, least residual over the splits that leave at least this many equations after it), so that a leak "
        "that began inside the window is seen before the window holds only its equations; 0: off (commissioning: 4)")
    k_cross_lam: float = Field(
        0.0, description="healthy laminar cross-port flow (pump) per Pa of p_a - p_b, m^3/(s Pa) (commissioning)")
    k_case: float = Field(
        0.0, description="healthy case drain of the closed chamber per Pa, m^3/(s Pa) (commissioning)")
    min_dp: float = Field(
        0.0, ge=0, description="a block whose mean |p_a - p_b| is below this is not used: the leak is stated at "
        "dp_ref, a flow error at small dp is magnified sqrt(dp_ref / dp) times, and transducer offsets (+-0.03 MPa "
        "each) move ssqrt(dp) by up to 15 % at 0.2 MPa; Pa (commissioning: 0.2 MPa)")
    max_corr: float = Field(
        1.0, gt=0, le=1.0, description="a window whose leak and bulk-modulus regressors correlate more than "
        "this is not decidable (the two cannot be told apart); 1: off")
    motor_zeta: float = Field(
        0.0, ge=0, description="0: first-order motor lag tau_m; > 0: second-order drive with this damping and "
        "w_n = 2 zeta / tau_m (commissioning)")
    air_fraction: float = Field(
        0.0, ge=0, le=0.05, description="entrained air volume fraction at 1 atm (commissioning); its "
        "compressibility, large at low pressure, is subtracted from the balance")
    air_polytropic: float = Field(1.2, ge=1.0, le=1.4, description="polytropic exponent of the entrained air")
    air_uncertainty: float = Field(
        0.0, ge=0, le=0.05, description="how far the true entrained-air fraction may be from air_fraction: the "
        "healthy bulk-modulus band is widened by the compressibility this much air adds at the pressure of "
        "each estimate (commissioning: AIR_FRACTION_MAX, since the fit cannot pin the air down); 0: off")

    @classmethod
    def from_plant(cls, params, **overrides) -> FlowBalanceSettings:
        """Settings with the plate data of a :class:`~eha.plant.PlantParams`."""
        plate = dict(V_d=params.V_d, K_m=params.K_m, tau_m=params.tau_m, A_a=params.A_a, A_b=params.A_b,
                     V_oa=params.V_oa, V_ob=params.V_ob, beta_nominal=params.beta_e,
                     p_charge=params.p_charge, p_relief=params.p_relief, dp_smooth=params.dp_smooth,
                     dp_check=params.dp_check)
        return cls(**{**plate, **overrides})

    def block_samples(self, dt: float) -> int:
        return max(1, int(round(self.block_s / dt)))

    def window_blocks(self) -> int:
        return max(1, int(round(self.window_s / self.block_s)))

    def max_window_blocks(self) -> int:
        return max(self.window_blocks(), int(round(self.max_window_s / self.block_s)))


#: The ``beta_band`` of a rig whose healthy records gave no well-excited bulk-modulus estimate:
#: every estimate is inside it, so no bulk-modulus change is ever decided.
BETA_BAND_OFF = (1.0, 1e15)


class FlowBalanceModel(BaseModel):
    """Calibrated flow-balance detector: settings, healthy bands and the DoF map (versioned JSON)."""

    model_config = ConfigDict(extra="forbid")

    schema_version: int = 1
    method: str = Field("flow_balance", pattern="^flow_balance$")
    created: str = ""
    source: str = ""
    settings: FlowBalanceSettings = FlowBalanceSettings()
    threshold_lpm: PositiveFloat = Field(0.5, description="leak estimate above which a leak is detected")
    beta_band: tuple[PositiveFloat, PositiveFloat] = Field(
        (0.75 * 689e6, 1.25 * 689e6), description="healthy range of the bulk-modulus estimate, Pa")
    dof_table: tuple[tuple[float, float], ...] = Field(
        THESIS_DOF_TABLE, description="(leak L/min at dp_ref, DoF) points, increasing")
    beta_max_rel_se: PositiveFloat = Field(0.1, description="bulk-modulus estimates with a larger relative SE are ignored")
    beta_points: PositiveInt = Field(12, description="the bulk modulus is the median of this many recent estimates")
    beta_ci_z: float = Field(
        0.0, ge=0, description="a bulk-modulus change needs median * (1 +- z * median rel. SE) outside beta_band")
    leak_ci_z: float = Field(
        0.0, ge=0, description="a leak needs leak - z * SE above threshold_lpm, health leak + z * SE at or below "
        "it; a window between the two is not decidable; 0: the point estimate decides")
    leak_leave_one_out: bool = Field(
        False, description="a leak needs every fit that leaves out one equation above threshold_lpm too; one that "
        "does not is not decidable")

    @model_validator(mode="after")
    def _check(self):
        x = np.array([p[0] for p in self.dof_table])
        y = np.array([p[1] for p in self.dof_table])
        if x.size < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) < 0) or y.min() < 0 or y.max() > 1:
            raise ValueError("dof_table needs >= 2 points, increasing in flow, non-decreasing DoF in [0, 1]")
        if not self.beta_band[0] < self.beta_band[1]:
            raise ValueError("beta_band must be (low, high) with low < high")
        return self

    @property
    def beta_identified(self) -> bool:
        """False when calibration found no bulk modulus to judge (``beta_band`` is :data:`BETA_BAND_OFF`)."""
        return self.beta_band[1] < BETA_BAND_OFF[1]

    def dof(self, leak_lpm):
        """DoF of a leak estimate: the table, linear between points, last slope beyond, in [0, 1]."""
        x = np.array([p[0] for p in self.dof_table])
        y = np.array([p[1] for p in self.dof_table])
        q = np.asarray(leak_lpm, dtype=np.float64)
        slope = (y[-1] - y[-2]) / (x[-1] - x[-2])
        d = np.where(q > x[-1], y[-1] + slope * (q - x[-1]), np.interp(q, x, y))
        return np.clip(np.nan_to_num(d, nan=0.0), 0.0, 1.0)



@dataclass(frozen=True)
class FlowDecisionResult:
    """One decision (per block): the DoF of eq. 62's input and what it rests on."""

    t: float
    dof: float
    detected: bool
    fault_type: str
    confidence: float
    leak_lpm: float
    beta: float
    ready: bool
    reason: str = ""  # why the block cannot be decided ("" when ready)
    onset: bool = False  # the leak was decided from the equations after the window's change point


#: Why a chamber equation of a block is not valid (codes of FlowBlocks.a_why / b_why).
REASONS = ("", "port open or valve settling", "warming up", "closed chamber at charge pressure (make-up check valve)",
           "closed chamber at relief pressure", "too little pressure across the piston (a leak would pass almost no flow)")


#: Why a ready estimate is not decided (``leak_ci_z``).
UNCERTAIN = "leak estimate too uncertain (its confidence interval contains the threshold)"
HINGES = "leak decision rests on one equation (leaving it out crosses the threshold)"


class FlowDecision:
    """Leak / bulk-modulus decision over the stream of :class:`FlowEstimate`.

    A leak is detected when the leak estimate, less ``leak_ci_z`` standard
    errors, exceeds ``threshold_lpm``; its DoF is the model's table (of the
    estimate).  A window whose confidence interval contains the threshold
    cannot tell a leak from none and is not decided (the healthy band was set on
    well-excited commissioning windows; a window with few or ill-fitting
    equations has a wider interval than those).  With ``leak_leave_one_out`` a
    leak also needs the least of the window's fits without one equation above
    the threshold: a window whose leak rests on a single equation is not decided
    either.  The same two rules apply to the leak of the equations after the window's
    change point (:func:`_onset_fit`, when the settings have ``onset_min_rows``): a leak
    that began inside the window is decided from them (``onset`` in the result), while
    the window's one fit still mixes it with the healthy past.  Otherwise, a bulk-modulus change is reported
    when the median of the last ``beta_points`` well-excited bulk-modulus
    estimates leaves ``beta_band`` (its DoF is 0: the arbiter's faulty
    controller is for leakage).  With ``air_uncertainty`` in the settings both
    edges of the band are widened by the factor ``1 + air_ambiguity`` at the
    median pressure of those estimates.  The same object serves the batch form
    (:meth:`run`) and the stream (:meth:`update`).
    """

    def __init__(self, model: FlowBalanceModel) -> None:
        self.model = model
        self.reset()

    def reset(self) -> None:
        self._betas = deque(maxlen=self.model.beta_points)

    def update(self, est: FlowEstimate) -> FlowDecisionResult:
        m = self.model
        if est.ready and np.isfinite(est.beta) and est.beta_rel_se <= m.beta_max_rel_se:
            self._betas.append((est.beta, est.beta_rel_se, est.beta_p))
        enough = len(self._betas) >= max(1, m.beta_points // 2)
        beta = float(np.median([b[0] for b in self._betas])) if enough else np.nan
        se = float(np.median([b[1] for b in self._betas])) if enough else np.inf
        if not est.ready:
            return FlowDecisionResult(est.t, 0.0, False, "none", 0.0, est.leak_lpm, beta, False,
                                      est.reason or "not enough valid blocks")
        leak = self._leak(est.leak_lpm, est.leak_se_lpm, est.leak_loo_min_lpm)
        if leak == "leak":
            return self._leak_result(est.t, est.leak_lpm, beta, onset=False)
        if self._leak(est.onset_leak_lpm, est.onset_se_lpm, est.onset_loo_min_lpm) == "leak":
            return self._leak_result(est.t, est.onset_leak_lpm, beta, onset=True)
        if leak == "uncertain":
            return FlowDecisionResult(est.t, 0.0, False, "none", 0.0, est.leak_lpm, beta, False, UNCERTAIN)
        if leak == "hinges":
            return FlowDecisionResult(est.t, 0.0, False, "none", 0.0, est.leak_lpm, beta, False, HINGES)
        lo, hi = m.beta_band
        if m.settings.air_uncertainty > 0.0 and enough:
            ps = [b[2] for b in self._betas if np.isfinite(b[2])]
            widen = 1.0 + float(air_ambiguity(float(np.median(ps)) if ps else 0.0, m.settings))
            lo, hi = lo / widen, hi * widen
        ci = m.beta_ci_z * se
        if np.isfinite(beta) and (beta * (1.0 - ci) > hi or beta * (1.0 + ci) < lo):
            ratio = beta / hi if beta > hi else lo / beta
            return FlowDecisionResult(est.t, 0.0, True, "bulk_modulus", float(min(1.0, 1.0 - 1.0 / ratio)),
                                      est.leak_lpm, beta, True)
        return FlowDecisionResult(est.t, 0.0, False, "none", 0.0, est.leak_lpm, beta, True)

    def _leak(self, leak_lpm: float, se_lpm: float, loo_min_lpm: float) -> str:
        """"leak", "healthy", "uncertain" (the interval holds the threshold) or "hinges" (one equation)."""
        m = self.model
        half = m.leak_ci_z * se_lpm if m.leak_ci_z > 0.0 else 0.0
        if leak_lpm - half > m.threshold_lpm:
            return "hinges" if m.leak_leave_one_out and not loo_min_lpm > m.threshold_lpm else "leak"
        return "healthy" if leak_lpm + half <= m.threshold_lpm else "uncertain"

    def _leak_result(self, t: float, leak_lpm: float, beta: float, onset: bool) -> FlowDecisionResult:
        m = self.model
        conf = float(min(1.0, 1.0 - m.threshold_lpm / leak_lpm))
        return FlowDecisionResult(t, float(m.dof(leak_lpm)), True, "internal_leakage", conf, leak_lpm, beta, True,
                                  onset=onset)

    def run(self, estimates) -> list[FlowDecisionResult]:
        """Decisions of a sequence of estimates, from a fresh state."""
        self.reset()
        return [self.update(e) for e in estimates]


@dataclass(frozen=True)
class FlowBlocks:
    """Per-block equations: ``t`` (end sample time), ``y`` [m^3/s], ``s`` [Pa^0.5], ``c`` [m^3 Pa/s],
    and which chamber equation is valid (``a_ok``, ``b_ok``).  Row ``j`` of ``y``/``c`` has two
    columns: the A-closed and the B-closed equation."""

    t: np.ndarray
    y: np.ndarray
    s: np.ndarray
    c: np.ndarray
    a_ok: np.ndarray
    b_ok: np.ndarray
    a_why: np.ndarray | None = None  # REASONS code per block (0: valid)
    b_why: np.ndarray | None = None
    p: np.ndarray | None = None  # mean p_a, p_b per block (Pa), shape (n, 2)


@dataclass(frozen=True)
class FlowEstimate:
    """Window fit after a block: leak at ``dp_ref`` (L/min), ``K_l`` (m^3/(s Pa^0.5)), bulk modulus (Pa)
    and its relative standard error, valid equations in the window, ``ready`` (window full)."""

    t: float
    leak_lpm: float
    k_l: float
    beta: float
    beta_rel_se: float
    rows: int
    ready: bool
    reason: str = ""  # the commonest rejection in the window when not ready
    leak_se_lpm: float = np.nan  # standard error of leak_lpm (from the window fit's residuals)
    beta_p: float = np.nan  # closed-chamber pressure at which beta was measured (|c|-weighted mean), Pa
    leak_loo_min_lpm: float = -np.inf  # least leak_lpm of the fits that each leave out one equation
    onset_leak_lpm: float = np.nan  # leak of the equations after the window's change point (onset_min_rows)
    onset_se_lpm: float = np.inf  # its standard error
    onset_rows: int = 0  # equations after the change point
    onset_loo_min_lpm: float = -np.inf  # least onset_leak_lpm of the fits that each leave out one equation


def _ssqrt(dp, dp_s):
    return dp / np.sqrt(np.sqrt(dp * dp + dp_s * dp_s))


def _motor_volume_terms(u, dt, st: FlowBalanceSettings, state=0.0):
    """Per-sample pumped volume / V_d and the motor state after the samples (zero-order-held ``u``).

    First order (``motor_zeta = 0``): exact, the state is the speed.  Second
    order: the speed from the exact ZOH discretisation of
    ``w_n^2 K_m / (s^2 + 2 zeta w_n s + w_n^2)``, the volume by the trapezoid
    rule (the speed of a second-order lag is smooth); the state is
    ``(filter state, speed)``.
    """
    u = np.asarray(u, dtype=np.float64)
    if st.motor_zeta <= 0.0:
        omega0 = float(state)
        a = np.exp(-dt / st.tau_m)
        w_ss = st.K_m * u
        zi = np.array([a * omega0])
        # omega_k (before sample k's input): omega_{k+1} = a omega_k + (1 - a) K_m u_k
        after, _ = lfilter([1.0 - a], [1.0, -a], w_ss, zi=zi)
        omega = np.concatenate(([omega0], after[:-1])) if w_ss.size else w_ss
        return dt * w_ss + (omega - w_ss) * st.tau_m * (1.0 - a), (after[-1] if w_ss.size else omega0)
    b, a = _second_order(dt, st)
    zi, omega0 = (np.zeros(2), 0.0) if np.isscalar(state) else state
    after, zf = lfilter(b, a, st.K_m * u, zi=zi)
    if not u.size:
        return u, (zi, omega0)
    before = np.concatenate(([omega0], after[:-1]))
    return 0.5 * dt * (before + after), (zf, float(after[-1]))


_SECOND_ORDER_CACHE: dict = {}


def _second_order(dt, st):
    key = (dt, st.tau_m, st.motor_zeta)
    if key not in _SECOND_ORDER_CACHE:
        from scipy.signal import cont2discrete

        wn = 2.0 * st.motor_zeta / st.tau_m
        num, den, _ = cont2discrete(([wn * wn], [1.0, 2.0 * st.motor_zeta * wn, wn * wn]), dt, method="zoh")
        _SECOND_ORDER_CACHE[key] = (np.ravel(num)[1:] if np.ravel(num)[0] == 0 else np.ravel(num), np.ravel(den))
    return _SECOND_ORDER_CACHE[key]


def _since(i0, last_change):
    """Samples from a solenoid's last change (index ``last_change``; 0: never changed) to ``i0``."""
    return i0 - last_change if last_change > 0 else i0 + 10 ** 9


def _bound_code(p, lo, hi, smooth_s, dt):
    """0 if the moving average of ``p`` stays within ``[lo, hi]``, else the REASONS code."""
    w = min(p.size, max(1, int(round(smooth_s / dt))))
    m = np.convolve(p, np.full(w, 1.0 / w), mode="valid") if w > 1 else p
    if m.min() < lo:
        return 3
    return 4 if m.max() > hi else 0


P_ATM = 101325.0


def _air_volume(p0, p1, st: FlowBalanceSettings):
    """Volume of entrained air, per unit chamber volume and per unit air fraction, given up between
    gauge pressures ``p0`` and ``p1``: ``int dp X(p) / (n p_abs)`` with ``X(p) = (p_atm / p_abs)^(1/n)``.

    With air the effective bulk modulus is ``1/beta = 1/beta_l + X0 X(p) / (n p_abs)`` (air
    compressed polytropically beside the liquid), so the compressed volume of a chamber is
    ``V (dp / beta_l + X0 [X(p0) - X(p1)])``.  Absolute pressure bounded below by 0.2 atm.
    """
    inv_n = 1.0 / st.air_polytropic
    r0 = (P_ATM / np.maximum(p0 + P_ATM, 0.2 * P_ATM)) ** inv_n
    r1 = (P_ATM / np.maximum(p1 + P_ATM, 0.2 * P_ATM)) ** inv_n
    return r0 - r1


#: Upper end of the plausible entrained-air fraction at 1 atm (``docs/model.md``: 0-0.5 % by volume;
#: Gholizadeh, Burton & Schoenau 2011).
AIR_FRACTION_MAX = 0.005


def air_ambiguity(p, st: FlowBalanceSettings):
    """Relative compressibility that ``st.air_uncertainty`` of entrained air adds at gauge pressure ``p``.

    The air's compressibility ``X0 (p_atm / p_abs)^(1/n) / (n p_abs)`` (:func:`_air_volume`)
    over the liquid's ``1 / beta_nominal``, at the largest over polytropic exponents
    ``n`` in 1.0-1.4 (``docs/model.md``).  It falls with pressure: 0.5 % air adds 114 %
    at 0.5 MPa, 40 % at 1 MPa and 10 % at 2.4 MPa to a 689 MPa liquid.  A bulk-modulus
    estimate within that factor of the healthy band cannot be told from air the
    commissioning fit did not resolve.
    """
    ns = np.linspace(1.0, 1.4, 9)
    p_abs = np.maximum(np.asarray(p, dtype=np.float64) + P_ATM, 0.2 * P_ATM)[..., None]
    comp = st.air_uncertainty * (P_ATM / p_abs) ** (1.0 / ns) / (ns * p_abs)
    return comp.max(axis=-1) * st.beta_nominal


def _block_rows(vol, x, p_a, p_b, sol_y, sol_z, i0, n, dt, st, since_y, since_z, since_start):
    """The two equations of the block of samples ``i0 .. i0 + n`` (arrays indexed from 0)."""
    i1 = i0 + n
    T = n * dt
    v_pumped = st.V_d * vol[i0:i1].sum()
    dx = x[i1] - x[i0]
    xm = 0.5 * (x[i0] + x[i1])
    dp = p_a[i0:i1] - p_b[i0:i1]
    s = _ssqrt(dp, st.dp_smooth).mean()
    dp_m, pa_m, pb_m = float(dp.mean()), float(p_a[i0:i1].mean()), float(p_b[i0:i1].mean())
    settle = st.settle_s - 1e-12
    a_ok = (not sol_z[i0:i1].any()) and since_z * dt >= settle
    b_ok = (not sol_y[i0:i1].any()) and since_y * dt >= settle
    warm = since_start * dt >= st.warmup_s - 1e-12
    # The closed chamber's make-up check valve is shut while its pressure is above
    # p_charge - dp_check; the raw minimum of noisy samples would understate it, so the
    # bounds apply to a short moving average within the block.
    lo, hi = st.p_charge - st.dp_check + st.p_margin, st.p_relief - st.p_margin
    a_why = 0 if a_ok else 1
    b_why = 0 if b_ok else 1
    if a_why == 0:
        a_why = 2 if not warm else _bound_code(p_a[i0:i1 + 1], lo, hi, st.p_smooth_s, dt)
    if b_why == 0:
        b_why = 2 if not warm else _bound_code(p_b[i0:i1 + 1], lo, hi, st.p_smooth_s, dt)
    if st.min_dp > 0.0 and abs(dp_m) < st.min_dp:
        a_why, b_why = (5 if a_why == 0 else a_why), (5 if b_why == 0 else b_why)
    # Healthy cross-port (pump) and case-drain flows found at commissioning are part of the
    # healthy balance: subtracted, so that only the change is reported as a leak.
    base = st.k_cross_lam * dp_m
    y = ((v_pumped - st.A_a * dx) / T - base - st.k_case * pa_m,
         (v_pumped - st.A_b * dx) / T - base + st.k_case * pb_m)
    v_a, v_b = st.V_oa + st.A_a * xm, st.V_ob - st.A_b * xm
    c = (v_a * (p_a[i1] - p_a[i0]) / T, -v_b * (p_b[i1] - p_b[i0]) / T)
    if st.air_fraction > 0.0:
        # the entrained air's share of the compressed volume is known from commissioning
        y = (y[0] - st.air_fraction * v_a * _air_volume(p_a[i0], p_a[i1], st) / T,
             y[1] + st.air_fraction * v_b * _air_volume(p_b[i0], p_b[i1], st) / T)
    return y, s, c, a_why == 0, b_why == 0, a_why, b_why, (pa_m, pb_m)


def _no_fit(rows: int) -> tuple:
    """The :func:`_fit` result of a window without an estimate (``rows`` as :func:`_fit` counts them)."""
    return np.nan, np.nan, rows, np.inf, np.inf, np.nan, -np.inf


def _valid_equations(y, s, c, ok):
    """The valid equations of a window as flat arrays ``(y, s, c)``, in time order."""
    return y[ok], np.broadcast_to(s[:, None], ok.shape)[ok], c[ok]


def _fit(y, s, c, ok, st: FlowBalanceSettings, p=None):
    """Least squares of ``y = K s + g c`` over the valid equations, ``g = 1/beta`` pulled to nominal.

    Returns ``(K, beta, rows, beta_rel_se, k_se, beta_p, k_loo)``: ``beta_rel_se`` is the standard
    error of ``g`` relative to ``g`` (inf when the window has no pressure
    excitation), so that a bulk-modulus decision can ignore poorly excited windows;
    ``k_se`` is the standard error of ``K``, so that a leak decision can ignore an
    estimate too uncertain to tell a leak from none; ``beta_p`` is the mean pressure
    ``p`` (per block and chamber) of the valid equations, weighted by their ``|c|``:
    where the bulk modulus was measured; ``k_loo`` is the least ``K`` of the window
    without any one of its equations, so that a leak decision can ignore a window
    whose leak rests on a single equation.
    """
    yv, sv, cv = _valid_equations(y, s, c, ok)
    rows = int(yv.size)
    if rows < st.min_rows:
        return _no_fit(rows)
    g0 = 1.0 / st.beta_nominal
    lam = st.beta_prior * (cv @ cv) + 1e-300
    m = np.array([[sv @ sv, sv @ cv], [sv @ cv, cv @ cv + lam]])
    rhs = np.array([sv @ yv, cv @ yv + lam * g0])
    det = m[0, 0] * m[1, 1] - m[0, 1] ** 2
    if not np.isfinite(m).all() or det <= 1e-12 * (m[0, 0] * m[1, 1] + 1e-300):
        return _no_fit(rows)
    k, g = np.linalg.solve(m, rhs)
    resid = yv - k * sv - g * cv
    sigma2 = (resid @ resid) / max(rows - 2, 1)
    rel_se = float(np.sqrt(sigma2 * m[0, 0] / det) / abs(g)) if g != 0 else np.inf
    k_se = float(np.sqrt(sigma2 * m[1, 1] / det))
    w = np.abs(cv)
    beta_p = float((w @ p[ok]) / w.sum()) if p is not None and w.sum() > 0 else np.nan
    corr = abs(sv @ cv) / np.sqrt((sv @ sv) * (cv @ cv) + 1e-300)
    if corr > st.max_corr:
        return _no_fit(-rows)  # negative rows: valid equations, but not separable
    k_loo = _least_leave_one_out(yv, sv, cv, st.beta_prior, g0)
    return float(k), (float(1.0 / g) if g > 0 else np.inf), rows, rel_se, k_se, beta_p, k_loo


def _least_leave_one_out(yv, sv, cv, beta_prior, g0):
    """The least ``K`` of the fits that each leave out one equation (same prior on ``g``).

    Each fit is :func:`_fit`'s normal equations without that equation's terms (closed form, no
    refit); a window that is singular without some equation gives ``-inf``.
    """
    ss, sc, cc = sv @ sv - sv * sv, sv @ cv - sv * cv, cv @ cv - cv * cv
    sy, cy = sv @ yv - sv * yv, cv @ yv - cv * yv
    lam = beta_prior * cc + 1e-300
    m11 = cc + lam
    det = ss * m11 - sc * sc
    if not (det > 1e-12 * (ss * m11 + 1e-300)).all():
        return -np.inf
    return float(((m11 * sy - sc * (cy + lam * g0)) / det).min())


#: The :func:`_onset_fit` result when there is no change-point fit.
_NO_ONSET = (np.nan, np.inf, 0, -np.inf)


def _onset_fit(yv, sv, cv, beta_prior, g0, min_post):
    """Change-point fit: the leak of the newest equations apart from the older ones, ``g`` shared.

    ``y = K_pre s + g c`` before the split and ``y = K_post s + g c`` after it (time order,
    ``g = 1/beta`` with :func:`_fit`'s prior); the split is the one of least residual among
    those that leave ``min_post`` or more equations after it and two before.  Returns
    ``(K_post, its standard error, equations after the split, least K_post of the fits that
    each leave out one equation)``, or :data:`_NO_ONSET` when no split can be fitted.  A
    leak that began inside the window shows here as soon as ``min_post`` equations follow
    it, while the one-leak fit of the whole window still mixes it with the healthy past.
    """
    n = yv.size
    posts = np.arange(min_post, n - 1)
    if posts.size == 0:
        return _NO_ONSET
    lam = beta_prior * (cv @ cv) + 1e-300

    def tail(v):  # sums over the last m equations, for each m in posts
        return np.cumsum(v[::-1])[posts - 1]

    qq, qc, qy = tail(sv * sv), tail(sv * cv), tail(sv * yv)
    pp, pc, py = sv @ sv - qq, sv @ cv - qc, sv @ yv - qy
    cc = np.full(posts.size, cv @ cv + lam)
    zero = np.zeros(posts.size)
    m = np.stack([np.stack([pp, zero, pc], -1), np.stack([zero, qq, qc], -1), np.stack([pc, qc, cc], -1)], -2)
    rhs = np.stack([py, qy, np.full(posts.size, cv @ yv + lam * g0)], -1)
    det = np.linalg.det(m)
    fine = np.isfinite(det) & (det > 1e-12 * pp * qq * cc)
    if not fine.any():
        return _NO_ONSET
    m, rhs, posts, det = m[fine], rhs[fine], posts[fine], det[fine]
    coef = np.linalg.solve(m, rhs[..., None])[..., 0]
    after = np.arange(n)[None, :] >= (n - posts)[:, None]
    fitted = np.where(after, coef[:, 1:2], coef[:, 0:1]) * sv + coef[:, 2:3] * cv
    rss = ((yv - fitted) ** 2).sum(axis=1)
    j = int(np.argmin(rss))
    sigma2 = rss[j] / max(n - 3, 1)
    inv = np.linalg.inv(m[j])
    k_se = float(np.sqrt(sigma2 * inv[1, 1]))
    # each equation's terms taken out of the chosen split's normal equations (the prior's weight
    # kept): one batched solve, no refit of the data
    a = np.stack([np.where(after[j], 0.0, sv), np.where(after[j], sv, 0.0), cv], -1)
    m_out = m[j][None] - a[:, :, None] * a[:, None, :]
    r_out = rhs[j][None] - a * yv[:, None]
    d_out = np.linalg.det(m_out)
    if not (np.isfinite(d_out) & (np.abs(d_out) > 1e-12 * det[j])).all():
        k_loo = -np.inf
    else:
        k_loo = float(np.linalg.solve(m_out, r_out[..., None])[:, 1, 0].min())
    return float(coef[j, 1]), k_se, int(posts[j]), k_loo


def _window_fit(y, s, c, ok, why, st, p=None):
    """Fit over the newest ``window_blocks`` blocks, extended back (up to all given) while too few are valid.

    Only a window that still holds a valid equation is extended: one whose every equation
    is older than ``window_s`` would decide the present from the past (a leak that began
    since would go unseen while the detector reported a decision), so it is not decided,
    with the reason of its newest blocks.
    """
    w = st.window_blocks()
    n = y.shape[0]
    lo = max(0, n - w)
    if ok[lo:].any():
        while lo > 0 and int(ok[lo:].sum()) < st.min_rows:
            lo -= 1
    fit = _fit(y[lo:], s[lo:], c[lo:], ok[lo:], st, None if p is None else p[lo:])
    reason = ""
    if fit[2] < 0:
        return _no_fit(-fit[2]), "leak and bulk modulus not separable (too little pressure motion)", _NO_ONSET
    fitted = fit[2] >= st.min_rows and np.isfinite(fit[0])
    onset = _NO_ONSET
    if fitted and st.onset_min_rows > 0:
        onset = _onset_fit(*_valid_equations(y[lo:], s[lo:], c[lo:], ok[lo:]), st.beta_prior, 1.0 / st.beta_nominal,
                           st.onset_min_rows)
    if not fitted:
        # A block's reason is its closed chamber's (charge or relief pressure, warming up) rather
        # than "port open" of the other, which is the normal state of the other chamber.
        recent = why[max(0, n - w):]
        codes = np.where((recent > 0).all(axis=1), recent.max(axis=1), 0) if recent.size else recent.ravel()
        codes = codes[codes > 0]
        reason = REASONS[int(np.bincount(codes).argmax())] if codes.size else "no pressure excitation"
    return fit, reason, onset


def _estimate(t, fit, full, st, reason="", onset=_NO_ONSET):
    k, beta, rows, rel_se, k_se, beta_p, k_loo = fit
    k_on, k_on_se, on_rows, k_on_loo = onset
    ready = bool(full and rows >= st.min_rows and np.isfinite(k))
    if not full:
        reason = "warming up"
    to_lpm = np.sqrt(np.sqrt(st.dp_ref ** 2 + st.dp_smooth ** 2)) * M3S_TO_LPM
    leak = float(k * to_lpm) if np.isfinite(k) else np.nan
    return FlowEstimate(t=float(t), leak_lpm=leak, k_l=k, beta=beta, beta_rel_se=rel_se, rows=rows, ready=ready,
                        reason="" if ready else reason, leak_se_lpm=float(k_se * to_lpm), beta_p=beta_p,
                        leak_loo_min_lpm=float(k_loo * to_lpm), onset_leak_lpm=float(k_on * to_lpm),
                        onset_se_lpm=float(k_on_se * to_lpm), onset_rows=on_rows,
                        onset_loo_min_lpm=float(k_on_loo * to_lpm))


def flow_blocks(u, sol_y, sol_z, x, p_a, p_b, dt, settings=FlowBalanceSettings(), t0=0.0) -> FlowBlocks:
    """The block equations of a whole record (batch form of :class:`FlowBalance`).

    Parameters
    ----------
    u : array_like
        Motor command applied from each sample to the next, V.
    sol_y, sol_z : array_like of bool
        Solenoid states applied with ``u``.
    x, p_a, p_b : array_like
        Rod position (m) and chamber pressures (Pa) at each sample.
    dt : float
        Sample period, s.
    settings : FlowBalanceSettings
    t0 : float
        Time of the first sample, s.
    """
    st = settings
    u, x, p_a, p_b = (np.asarray(v, dtype=np.float64) for v in (u, x, p_a, p_b))
    sol_y, sol_z = np.asarray(sol_y, dtype=bool), np.asarray(sol_z, dtype=bool)
    n = st.block_samples(dt)
    nb = (u.size - 1) // n
    vol, _ = _motor_volume_terms(u, dt, st)
    # index of the last change of each solenoid at every sample (0: none yet)
    idx = np.arange(u.size)
    last_y = np.maximum.accumulate(np.where(np.r_[True, sol_y[1:] != sol_y[:-1]], idx, 0))
    last_z = np.maximum.accumulate(np.where(np.r_[True, sol_z[1:] != sol_z[:-1]], idx, 0))
    rows = [_block_rows(vol, x, p_a, p_b, sol_y, sol_z, i0, n, dt, st,
                        _since(i0, last_y[i0]), _since(i0, last_z[i0]), i0) for i0 in range(0, nb * n, n)]
    y, s, c, a_ok, b_ok, a_why, b_why, pm = (list(col) for col in zip(*rows)) if rows else ([],) * 8
    return FlowBlocks(t=t0 + (np.arange(nb) + 1) * n * dt, y=np.asarray(y, dtype=np.float64).reshape(-1, 2),
                      s=np.asarray(s, dtype=np.float64), c=np.asarray(c, dtype=np.float64).reshape(-1, 2),
                      a_ok=np.asarray(a_ok, dtype=bool), b_ok=np.asarray(b_ok, dtype=bool),
                      a_why=np.asarray(a_why, dtype=np.int64), b_why=np.asarray(b_why, dtype=np.int64),
                      p=np.asarray(pm, dtype=np.float64).reshape(-1, 2))


def flow_estimates(blocks: FlowBlocks, settings=FlowBalanceSettings()) -> list[FlowEstimate]:
    """The window fit after every block (what :class:`FlowBalance` returns, in order)."""
    st = settings
    w, wmax = st.window_blocks(), st.max_window_blocks()
    ok = np.stack([blocks.a_ok, blocks.b_ok], axis=1) if blocks.t.size else np.zeros((0, 2), bool)
    if blocks.a_why is not None and blocks.t.size:
        why = np.stack([blocks.a_why, blocks.b_why], axis=1)
    else:
        why = np.where(ok, 0, 1)
    out = []
    for j in range(blocks.t.size):
        lo = max(0, j + 1 - wmax)
        fit, reason, onset = _window_fit(blocks.y[lo:j + 1], blocks.s[lo:j + 1], blocks.c[lo:j + 1], ok[lo:j + 1],
                                         why[lo:j + 1], st, None if blocks.p is None else blocks.p[lo:j + 1])
        out.append(_estimate(blocks.t[j], fit, j + 1 >= w, st, reason, onset))
    return out


class FlowBalance:
    """Streaming flow-balance estimate, one :class:`FlowEstimate` per completed block.

    ``push(t0, dt, u, sol_y, sol_z, x, p_a, p_b)`` takes any number of samples
    (time of the first one and the period passed in) and returns the
    estimates of the blocks completed by them: identical to
    :func:`flow_estimates` of :func:`flow_blocks` over the same record.
    :meth:`reset` restarts after a sequence gap (the motor-lag state and the
    window are unknown after a hole).
    """

    _KEYS = ("vol", "x", "p_a", "p_b", "y", "z", "chg_y", "chg_z")

    def __init__(self, settings: FlowBalanceSettings = FlowBalanceSettings()) -> None:
        self.settings = settings
        self._dt = None
        self.reset()

    def reset(self) -> None:
        """Forget everything (sequence gap, new source)."""
        self._omega = 0.0
        self._buf = {k: [] for k in self._KEYS}
        self._t_first = None  # time of the first sample since the restart
        self._index = 0  # samples since the restart at the buffer start
        self._count = 0  # samples since the restart
        self._level = {"y": None, "z": None}
        self._changed = {"y": 0, "z": 0}  # index of the last change (0: none, as the batch form)
        self._rows = deque(maxlen=self.settings.max_window_blocks())
        self._blocks = 0

    def push(self, t0, dt, u, sol_y, sol_z, x, p_a, p_b) -> list[FlowEstimate]:
        st = self.settings
        if self._dt is not None and abs(dt - self._dt) > 1e-12:
            self.reset()
        self._dt = dt
        if self._t_first is None:
            self._t_first = float(t0)
        u = np.atleast_1d(np.asarray(u, dtype=np.float64))
        vol, self._omega = _motor_volume_terms(u, dt, st, self._omega)
        b = self._buf
        b["vol"].extend(vol.tolist())
        for key, v in (("x", x), ("p_a", p_a), ("p_b", p_b)):
            b[key].extend(np.atleast_1d(np.asarray(v, dtype=np.float64)).tolist())
        ys = np.atleast_1d(np.asarray(sol_y, dtype=bool)).tolist()
        zs = np.atleast_1d(np.asarray(sol_z, dtype=bool)).tolist()
        for i, (ly, lz) in enumerate(zip(ys, zs)):
            k = self._count + i
            for key, level in (("y", ly), ("z", lz)):
                if self._level[key] is not None and level != self._level[key]:
                    self._changed[key] = k
                self._level[key] = level
                b[key].append(level)
                b["chg_" + key].append(self._changed[key])
        self._count += len(ys)
        n = st.block_samples(dt)
        out = []
        while len(b["x"]) >= n + 1:
            a = {k: np.asarray(v[:n + 1]) for k, v in b.items()}
            i0 = self._index
            row = _block_rows(a["vol"], a["x"], a["p_a"], a["p_b"], a["y"], a["z"], 0, n, dt, st,
                              _since(i0, a["chg_y"][0]), _since(i0, a["chg_z"][0]), i0)
            self._rows.append(row)
            self._blocks += 1
            for v in b.values():
                del v[:n]
            self._index += n
            rows = list(self._rows)
            fit, reason, onset = _window_fit(
                np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                np.array([(r[3], r[4]) for r in rows]), np.array([(r[5], r[6]) for r in rows]), st,
                np.array([r[7] for r in rows]))
            out.append(_estimate(self._t_first + self._index * dt, fit, self._blocks >= st.window_blocks(), st,
                                 reason, onset))
        return out


def fit_pump_gain(records, dt, settings=FlowBalanceSettings()) -> float:
    """Volumetric gain correction ``eta`` of the pump from healthy records.

    The pumped volume is ``eta V_d K_m`` per volt-second; on a healthy rig the
    cross flow is 0, so ``eta`` is the least-squares solution of
    ``eta q_p - A dx/T - c/beta_nominal = 0`` over the valid block equations
    (``q_p``: the pumped flow with the plate data).  Plate data of K_m and V_d
    are rarely better than a few per cent, and an error there looks like a
    leak proportional to the pump flow.
    """
    num = den = 0.0
    g0 = 1.0 / settings.beta_nominal
    bumped = settings.model_copy(update={"K_m": settings.K_m * 1.01})
    for r in records:
        cols = (r["u"], r["sol_y"], r["sol_z"], r["x"], r["p_a"], r["p_b"])
        b1, b2 = flow_blocks(*cols, dt, settings), flow_blocks(*cols, dt, bumped)
        ok = np.stack([b1.a_ok, b1.b_ok], axis=1)
        q_p = (b2.y - b1.y) / 0.01  # y is linear in the pumped volume
        num += float((q_p[ok] * (b1.y[ok] - g0 * b1.c[ok])).sum())
        den += float((q_p[ok] ** 2).sum())
    if den <= 0.0:
        raise ValueError("no valid block equation in the records")
    return 1.0 - num / den


def calibrate_flow_balance(records, dt, settings=FlowBalanceSettings(), quantile=0.999, margin=0.25,
                           beta_margin=0.1, floor_lpm=0.2, beta_points=40, dof_table=THESIS_DOF_TABLE,
                           pump_gain=True, source="", created=None) -> FlowBalanceModel:
    """Healthy bands of the leak and bulk-modulus estimates from healthy records.

    Parameters
    ----------
    records : iterable of dict
        Healthy records with keys ``u, sol_y, sol_z, x, p_a, p_b`` (arrays, SI units).
    dt : float
        Sample period, s.
    settings : FlowBalanceSettings
        The rig's plate data and block settings.
    quantile, margin : float
        ``threshold_lpm = max(floor_lpm, (1 + margin) * quantile(|leak|))`` over
        the ready estimates.
    beta_margin : float
        The bulk-modulus band is the ``1 - quantile`` and ``quantile`` quantiles
        of the tracked (median) estimate, widened by ``beta_margin`` on each side.
    beta_points : int
        Estimates in the tracked median (:class:`FlowDecision`).
    pump_gain : bool
        First correct ``K_m`` by the healthy volumetric gain (:func:`fit_pump_gain`).
    floor_lpm : float
        Smallest threshold, L/min (a noise-free simulation would otherwise give
        a threshold of ~0).
    created : str, optional
        Creation time (the library does not read the clock).
    """
    records = list(records)
    eta_note = ""
    if pump_gain:
        eta = fit_pump_gain(records, dt, settings)
        settings = settings.model_copy(update={"K_m": settings.K_m * eta})
        eta_note = f"pump volumetric gain x{eta:.4f} (K_m {settings.K_m:.4g}); "
    leaks, betas = [], []
    probe = FlowDecision(FlowBalanceModel(settings=settings, beta_points=beta_points))
    for r in records:
        est = flow_estimates(flow_blocks(r["u"], r["sol_y"], r["sol_z"], r["x"], r["p_a"], r["p_b"], dt,
                                         settings), settings)
        leaks += [e.leak_lpm for e in est if e.ready]
        betas += [d.beta for d in probe.run(est) if d.ready and np.isfinite(d.beta)]
    if not leaks:
        raise ValueError("no ready estimate in the healthy records (too short, or no valid blocks)")
    leaks = np.abs(np.asarray(leaks))
    thr = max(floor_lpm, (1.0 + margin) * float(np.quantile(leaks, quantile)))
    note = eta_note + f"healthy: {len(leaks)} estimates, |leak| q{quantile:g} = {np.quantile(leaks, quantile):.3f} L/min, "
    if betas:
        lo, hi = np.quantile(betas, [1.0 - quantile, quantile])
        band = (float(lo / (1.0 + beta_margin)), float(hi * (1.0 + beta_margin)))
        note += f"bulk modulus (median of {beta_points}) q = {lo / 1e6:.0f}-{hi / 1e6:.0f} MPa"
    else:
        # No well-excited bulk-modulus estimate: bulk-modulus changes cannot be judged.
        band = BETA_BAND_OFF
        note += "bulk modulus not identifiable from these records (bulk-modulus decision disabled)"
    return FlowBalanceModel(settings=settings, threshold_lpm=thr, beta_band=band, dof_table=dof_table,
                            beta_points=beta_points,
                            source=f"{source}; {note}" if source else note,
                            created=created or datetime.fromtimestamp(0, timezone.utc).isoformat())


#: Packaged calibration of the simulated rig (``tools/calibration/make_flow_calibration.py``).
DEFAULT_MODEL_RESOURCE = "data/sim_rig_flow_balance.json"


def default_model() -> FlowBalanceModel:
    """The packaged flow-balance calibration of the simulated rig."""
    from importlib.resources import files

    return FlowBalanceModel.model_validate_json(files("eha.detection").joinpath(DEFAULT_MODEL_RESOURCE).read_text())


class CommissioningError(ValueError):
    """The commissioning records do not allow a self-calibration (with the reason)."""


def _nuisance_rows(records, dt, st: FlowBalanceSettings):
    """Regressors of the healthy balance per valid equation.

    ``y = e_a A_a v [A closed] + e_b A_b v [B closed] + k_lam dp + k_case (+-p) + g c + X0 c_air``
    (``c_air``: the chamber's air volume term of :func:`_air_volume`, per unit air fraction); a
    chamber's swept flow ``A v`` (``v = dx / T``) with its own coefficient, because the
    ratio of the true pump displacement to the true piston area differs between the two
    chambers (``K_m V_d``, ``A_a`` and ``A_b`` are each known to a few per cent only); a
    single pump gain would leave the difference as a leak that depends on which chamber
    carries the motion.
    """
    cols = []
    n = st.block_samples(dt)
    for r in records:
        b1 = flow_blocks(r["u"], r["sol_y"], r["sol_z"], r["x"], r["p_a"], r["p_b"], dt, st)
        p_a, p_b = np.asarray(r["p_a"], dtype=np.float64), np.asarray(r["p_b"], dtype=np.float64)
        x = np.asarray(r["x"], dtype=np.float64)
        nb = b1.t.size
        pa_m = p_a[:nb * n].reshape(nb, n).mean(axis=1)
        pb_m = p_b[:nb * n].reshape(nb, n).mean(axis=1)
        ends = np.arange(nb + 1) * n
        v = np.diff(x[ends]) / (n * dt)
        xm = 0.5 * (x[ends[:-1]] + x[ends[1:]])
        T = n * dt
        air = ((st.V_oa + st.A_a * xm) * _air_volume(p_a[ends[:-1]], p_a[ends[1:]], st) / T,
               -(st.V_ob - st.A_b * xm) * _air_volume(p_b[ends[:-1]], p_b[ends[1:]], st) / T)
        zero = np.zeros(nb)
        for j, ok in ((0, b1.a_ok), (1, b1.b_ok)):
            side = pa_m if j == 0 else -pb_m
            swept_a, swept_b = (st.A_a * v, zero) if j == 0 else (zero, st.A_b * v)
            cols.append(np.column_stack([b1.y[ok, j], swept_a[ok], swept_b[ok], (pa_m - pb_m)[ok], side[ok],
                                         b1.c[ok, j], air[j][ok]]))
    m = np.vstack(cols) if cols else np.zeros((0, 7))
    return m[:, 0], m[:, 1:]


#: Lower bounds of the nuisance coefficients (columns of :func:`_nuisance_rows`): the area
#: corrections are free; gap flows run from high to low pressure, and the liquid's
#: compressibility and the air fraction are positive, so those are >= 0.  Without the
#: bounds a light-load rig, whose pressures all sit near 0.5-1 MPa, traded a negative
#: cross flow against a positive case drain.
_NUISANCE_LOWER = np.array([-np.inf, -np.inf, 0.0, 0.0, 0.0, 0.0])


def _nuisance_fit(y, a, lower=_NUISANCE_LOWER):
    from scipy.optimize import lsq_linear

    scale = np.sqrt((a * a).sum(axis=0))
    scale[scale == 0.0] = 1.0
    res = lsq_linear(a / scale, y, bounds=(lower, np.inf), method="bvls")
    coef = res.x / scale
    resid = y - a @ coef
    return coef, float(resid @ resid / max(1, y.size - a.shape[1]))


def _held_out_fit(y, a, full_coef, full_norm, min_share: float):
    """Nuisance fit of the records other than a held-out one.

    A coefficient whose regressor those records hardly excite (its norm under ``min_share``
    of the norm over all records) is not identified by them: it keeps the full fit's value,
    and the others are fitted around it. Left free, such a coefficient came out 0 and the
    held-out record read that error as a leak: on a 7-8 kg rig only the four-pulse record
    closes chamber A while the rod moves, so without it the A-side area correction (4-6.5 %)
    went to 0, and the held-out threshold to 1.2-1.8 L/min (docs/fault_detection.md).
    """
    fixed = np.sqrt((a * a).sum(axis=0)) < min_share * full_norm
    if not fixed.any():
        return _nuisance_fit(y, a)[0]
    coef = np.array(full_coef, dtype=np.float64)
    coef[~fixed] = _nuisance_fit(y - a[:, fixed] @ coef[fixed], a[:, ~fixed], _NUISANCE_LOWER[~fixed])[0]
    return coef


def commission(records, dt, settings=FlowBalanceSettings(), tau_grid=(0.9, 0.95, 1.0, 1.05, 1.1),
               zeta_grid=(0.0, 0.7, 0.85, 1.0, 1.2),
               max_cross_lpm_7mpa=1.5, max_half_diff_lpm=0.15, max_window_s=30.0, beta_ci_z=2.0, leak_ci_z=2.0,
               leak_leave_one_out=True, max_corr=0.95, held_out_min_share=0.1,
               min_dp=0.2e6, onset_min_rows=4,
               source="", created=None, **calibrate_kw) -> FlowBalanceModel:
    """Self-calibration of the nuisance parameters from healthy operation on the rig, then the healthy bands.

    From plate data and healthy records only, it identifies what plate data
    get wrong and a healthy rig has: each chamber's effective area (its true
    area over the pump's true ``K_m V_d``, both relative to plate data: the
    two chambers differ, because ``A_a``, ``A_b`` and ``K_m V_d`` are each off
    by a few per cent), the motor's dynamics (first order, or a second-order drive:
    a grid over ``tau_grid`` times the plate ``tau_m`` and ``zeta_grid``, least
    residual), the healthy laminar cross-port flow of the
    pump (``k_cross_lam``, per Pa of ``p_a - p_b``), the case drain of the
    closed chamber (``k_case``), the liquid's bulk modulus and the entrained
    air fraction (:func:`_air_volume`); the gap flows, the compressibility and
    the air are bounded at >= 0 (bounded least squares).  Pressure-sensor
    offsets need no parameter: only pressure differences over time and
    ``ssqrt(p_a - p_b)`` enter, and an offset of 0.03 MPa moves the latter by
    under 1 % above 1.5 MPa.

    Guard against absorbing a leak: the healthy cross flow is fitted as a
    *laminar* term (gap flow, ∝ Δp/μ) while the leak is the turbulent
    ``K_l ssqrt(Δp)``; and a leak present or growing during commissioning is
    refused rather than absorbed: the cross flow must stay below
    ``max_cross_lpm_7mpa`` (cross flow plus case drain of a closed chamber at
    7 MPa; a healthy pump of 17.8 L/min loses a few per cent), and the fits of the
    first and the second half of the records must agree within
    ``max_half_diff_lpm`` (stated at ``dp_ref``).  Nuisance parameters are
    constants on the time scale of a commissioning run (minutes), a leak that
    develops there is not; after commissioning they are frozen, so a later
    leak cannot drift into them.

    The leak threshold and the bulk-modulus band are set on motion the fit has
    not seen: besides the in-sample healthy quantiles of
    :func:`calibrate_flow_balance`, each record is judged with the nuisance fit
    of the other records (leave one record out; a coefficient they excite with
    less than ``held_out_min_share`` of its regressor's norm over all records keeps
    the full fit's value, :func:`_held_out_fit`), and the wider band is kept.
    The operating settings decide only blocks with ``min_dp`` or more across
    the piston (the fit itself uses every valid block), a bulk-modulus change only
    when ``beta_ci_z`` standard errors keep it outside the band widened by what
    unresolved entrained air could do at its pressure (:func:`air_ambiguity`), and a
    leak (or its absence) only when ``leak_ci_z`` standard errors keep the estimate
    on one side of the threshold, and a leak only when it does not rest on one
    equation (``leak_leave_one_out``); a leak may also be decided from the equations
    after the window's change point (``onset_min_rows``, :func:`_onset_fit`) under the
    same two rules.

    Raises
    ------
    CommissioningError
        If no valid equation is found, or a guard trips (with the figures).
    """
    records = list(records)
    if not records:
        raise CommissioningError("no commissioning records")
    best = None
    for f, z in ((f, z) for f in tau_grid for z in zeta_grid):
        st = settings.model_copy(update={"tau_m": settings.tau_m * float(f), "motor_zeta": float(z)})
        y, a = _nuisance_rows(records, dt, st)
        if y.size < 20:
            raise CommissioningError(f"only {y.size} valid block equations in the commissioning records")
        coef, s2 = _nuisance_fit(y, a)
        if best is None or s2 < best[0]:
            best = (s2, st, coef, a)
    _, st, coef, a_all = best
    e_a, e_b, k_lam, k_case, g, air = coef
    # cross flow and case drain are nearly collinear (the closed chamber carries the pressure):
    # the guard is on their sum, the healthy flow lost from a closed chamber at 7 MPa
    cross_7 = (k_lam + k_case) * 7e6 * M3S_TO_LPM
    if cross_7 > max_cross_lpm_7mpa:
        raise CommissioningError(f"healthy cross flow {cross_7:.2f} L/min at 7 MPa exceeds {max_cross_lpm_7mpa} "
                                 "L/min: more than a healthy pump leaks; check the rig for a leak")
    # two halves of the records (in time) must agree: a growing leak would not
    halves = []
    for part in (0, 1):
        recs = []
        for r in records:
            n = len(r["u"])
            sl = slice(0, n // 2 + 1) if part == 0 else slice(n // 2, n)
            recs.append({k: np.asarray(v)[sl] for k, v in r.items()})
        y2, a2 = _nuisance_rows(recs, dt, st)
        if y2.size < 10:
            raise CommissioningError("too few valid equations in one half of the commissioning records")
        c2, _ = _nuisance_fit(y2, a2)
        dp = settings.dp_ref
        # healthy cross flow at dp_ref, plus the swept-flow terms at the pump flow of 1 V
        q_1v = st.K_m * st.V_d
        halves.append(((c2[2] + c2[3]) * dp + 0.5 * (c2[0] + c2[1]) * q_1v) * M3S_TO_LPM)
    if abs(halves[1] - halves[0]) > max_half_diff_lpm:
        raise CommissioningError(f"the cross flow changed by {halves[1] - halves[0]:+.3f} L/min between the halves "
                                 "of commissioning (a leak developing?); not absorbed")
    grid_st = st
    st = _commissioned(grid_st, coef, max_window_s, max_corr, min_dp, onset_min_rows)
    note = (f"commissioned: effective areas A_a x{1.0 + e_a:.4f}, A_b x{1.0 + e_b:.4f}, tau_m {st.tau_m:.4f} s, "
            f"zeta {st.motor_zeta:g}, healthy cross flow + case drain {cross_7:.3f} L/min at 7 MPa, "
            f"beta {st.beta_nominal / 1e6:.0f} MPa, air {air:.4f}")
    # The healthy band is set on motion the fit has not seen: each record is judged by the
    # nuisance fit of the others (leave one record out). In-sample residuals of a few
    # minutes understate how far a held-out motion class moves the healthy estimate.
    quantile, margin = calibrate_kw.get("quantile", 0.999), calibrate_kw.get("margin", 0.25)
    beta_margin, beta_points = calibrate_kw.get("beta_margin", 0.1), calibrate_kw.get("beta_points", 40)
    held_out, held_out_betas = [], []
    if len(records) > 1:
        full_norm = np.sqrt((a_all * a_all).sum(axis=0))
        for k, rec in enumerate(records):
            y_k, a_k = _nuisance_rows(records[:k] + records[k + 1:], dt, grid_st)
            coef_k = _held_out_fit(y_k, a_k, coef, full_norm, held_out_min_share)
            # the held-out pass reads the window fit's leak and bulk modulus only: no change point
            st_k = _commissioned(grid_st, coef_k, max_window_s, max_corr, min_dp)
            est = flow_estimates(flow_blocks(rec["u"], rec["sol_y"], rec["sol_z"], rec["x"], rec["p_a"], rec["p_b"],
                                             dt, st_k), st_k)
            held_out += [abs(e.leak_lpm) for e in est if e.ready]
            probe = FlowDecision(FlowBalanceModel(settings=st_k, beta_points=beta_points))
            held_out_betas += [d.beta for d in probe.run(est) if d.ready and np.isfinite(d.beta)]
    try:
        model = calibrate_flow_balance(records, dt, st, pump_gain=False,
                                       source=f"{source}; {note}" if source else note, created=created, **calibrate_kw)
    except ValueError as exc:
        raise CommissioningError(f"{exc}: the commissioning motion must put {min_dp / 1e6:g} MPa across the piston "
                                 "(run it with a load)") from exc
    update = {"beta_ci_z": beta_ci_z, "leak_ci_z": leak_ci_z, "leak_leave_one_out": leak_leave_one_out}
    if held_out:
        q = float(np.quantile(held_out, quantile))
        update["threshold_lpm"] = max(model.threshold_lpm, (1.0 + margin) * q)
        update["source"] = f"{model.source}; held out (leave one record out): |leak| q{quantile:g} = {q:.3f} L/min"
        lo, hi = model.beta_band
        if held_out_betas and model.beta_identified:  # widened to the held-out estimates, never enabled by them
            q_lo, q_hi = np.quantile(held_out_betas, [1.0 - quantile, quantile])
            update["beta_band"] = (min(lo, float(q_lo / (1.0 + beta_margin))), max(hi, float(q_hi * (1.0 + beta_margin))))
            update["source"] += f", bulk modulus q = {q_lo / 1e6:.0f}-{q_hi / 1e6:.0f} MPa"
    return model.model_copy(update=update)


def _commissioned(st: FlowBalanceSettings, coef, max_window_s: float, max_corr: float,
                  min_dp: float, onset_min_rows: int = 0) -> FlowBalanceSettings:
    """Operating settings: the nuisance coefficients of :func:`_nuisance_rows` applied (the fit itself
    uses every valid block, whatever its pressure drop)."""
    e_a, e_b, k_lam, k_case, g, air = coef
    st = st.model_copy(update={"A_a": st.A_a * (1.0 + e_a), "A_b": st.A_b * (1.0 + e_b),
                               "air_uncertainty": AIR_FRACTION_MAX,
                               "k_cross_lam": float(k_lam), "k_case": float(k_case),
                               "air_fraction": float(min(air, 0.05)),
                               "max_window_s": max(max_window_s, st.window_s), "max_corr": max_corr,
                               "min_dp": min_dp, "onset_min_rows": onset_min_rows})
    return st.model_copy(update={"beta_nominal": float(1.0 / g)}) if g > 0 else st
