"""Objective of the FOPID tuning (thesis eq 61) and its closed-loop evaluation.

``OF = w_E * RMSE(v_ref - v_est) + w_J * RMS(jerk)`` over one run of a
reference profile, with the weights of Table 5.1's three cases
(:data:`CASES`).  The run is scored by :func:`score_run` from *measured*
signals only, so the same function scores a simulated run (offline tuning)
and a run on the rig or the simulator service (online tuning):

* the velocity error is ``reference - v_est``, the regression velocity of
  eq 32 that the controller acts on (on the rig the true velocity does not
  exist);
* the jerk is the centred Savitzky-Golay third derivative of the measured
  rod position (:func:`eha.conditioning.derivatives.jerk`, window 101,
  cubic: the same estimator the fault detector uses, aligned with the
  velocity estimate).

A run that leaves the safety envelope (:class:`SafetyLimits`: non-finite
signals, ``|v_est|``, chamber pressure, ``|error|``, persistent output
saturation, or a raw OF at or above the cap) is *failed* and gets the
finite penalty ``cap * (2 - k/n)``, ``k`` the first violating sample of
``n``: every failed run ranks above every accepted run (whose OF is below
``cap`` by construction), and among failed runs one that fails later ranks
better, which gives the simplex a slope out of the unstable region.

The parameter vector is ``[Kp, Ki, Kd, mu, lam]`` (:data:`PARAM_ORDER`), the
column order of Tables 5.1-5.3 and 5.6, with the bounds of Table 5.1
(:data:`LOWER`, :data:`UPPER`); section 5.2 writes Λ as ``[Kp, Ki, lam, Kd,
mu]`` (ERRATA, Control) but the order only pairs bounds with parameters.

:class:`SimObjective` is the picklable callable ``x -> OF`` of the offline
tuner.  Its simulation goes through :func:`simulate`, the one adapter to the
simulation back end (today :func:`eha.sim.run_closed_loop`).

References
----------
.. [1] Thesis, section 5.2, eq 61 and Table 5.1.
.. [2] A. Savitzky and M. J. E. Golay, Anal. Chem. 36(8), 1627-1639, 1964.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from eha.conditioning.derivatives import jerk as sg_jerk
from eha.control.catalog import resolve_profile
from eha.control.fopid import DEFAULT_U_LIMIT, FOPID
from eha.control.gains import FOPIDParams
from eha.plant.params import PlantParams
from eha.sim import FaultEvent, run_closed_loop

__all__ = [
    "PARAM_ORDER",
    "LOWER",
    "UPPER",
    "CASES",
    "Weights",
    "SafetyLimits",
    "ObjectiveConfig",
    "Score",
    "LoopTraces",
    "parse_target",
    "params_from_vector",
    "vector_from_params",
    "score_run",
    "simulate",
    "evaluate",
    "SimObjective",
]

#: Order of the tuned vector (the column order of Tables 5.1-5.3).
PARAM_ORDER = ("kp", "ki", "kd", "mu", "lam")
#: Bounds of Table 5.1, in :data:`PARAM_ORDER`.
LOWER = (0.1, 0.1, 0.1, 0.01, 0.01)
UPPER = (200.0, 200.0, 200.0, 1.0, 1.0)


class Weights(BaseModel):
    """Weights ``w_E`` (velocity-error RMSE) and ``w_J`` (jerk RMS) of eq 61."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    w_e: float = Field(ge=0.0, allow_inf_nan=False)
    w_j: float = Field(ge=0.0, allow_inf_nan=False)


#: Table 5.1 / 5.2 cases.
CASES: dict[int, Weights] = {
    1: Weights(w_e=1.0, w_j=0.1111),
    2: Weights(w_e=1.5, w_j=0.1111),
    3: Weights(w_e=1.0, w_j=0.2111),
}


class SafetyLimits(BaseModel):
    """Envelope of an acceptable tuning run; outside it the run is failed.

    The defaults suit the 0.05-0.07 m/s profiles of chapter 5: five times
    the reference speed, the relief valves' cracking pressure (ch. 3,
    ~6.7 MPa) less a margin, three times the largest reference step as
    error, and half of any one-second window at the output limit.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    v_max: float = Field(0.25, gt=0.0, description="bound on |v_est|, m/s")
    p_max: float = Field(6.0e6, gt=0.0, description="bound on either chamber pressure, Pa")
    e_max: float = Field(0.15, gt=0.0, description="bound on |v_ref - v_est|, m/s")
    saturation_s: float = Field(1.0, gt=0.0, description="window of the saturation test, s")
    saturation_fraction: float = Field(0.5, gt=0.0, le=1.0,
                                       description="largest allowed share of a window at the output limit")
    of_cap: float = Field(10.0, gt=0.0, description="raw OF at or above this fails; penalty base")


_TARGET = re.compile(r"^(healthy|leakage:(\d+(?:\.\d*)?))$")


def parse_target(target: str) -> float:
    """Leakage of a tuning target in L/min: ``healthy`` -> 0, ``leakage:7`` -> 7."""
    m = _TARGET.match(target.strip())
    if not m:
        raise ValueError(f"target must be 'healthy' or 'leakage:<L/min>', got {target!r}")
    return float(m.group(2)) if m.group(2) else 0.0


class ObjectiveConfig(BaseModel):
    """What one evaluation of the objective runs.

    ``target`` ``leakage:<L/min>`` puts that internal leakage (at 3 MPa, see
    :class:`eha.sim.FaultEvent`) on the plant from t = 0: the faulty-condition
    tuning of section 5.4.1.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    case: Literal[1, 2, 3] = 3
    target: str = "healthy"
    profile: str = "dig-and-dump"
    rate_hz: float = Field(1000.0, gt=0.0)
    order: int = Field(2, ge=2, le=4, description="Oustaloup order M (Table 5.1: 2)")
    seed: int | None = Field(0, description="sensor-noise seed of the simulated run")
    load_kg: float | None = Field(None, ge=0.0, description="payload; default that of PlantParams")
    limits: SafetyLimits = Field(default_factory=SafetyLimits)

    @field_validator("target")
    @classmethod
    def _target(cls, v: str) -> str:
        parse_target(v)
        return v.strip()

    @property
    def weights(self) -> Weights:
        return CASES[self.case]


@dataclass(frozen=True)
class Score:
    """Result of scoring one run; ``of`` is what the optimiser sees."""

    of: float
    rmse: float
    jerk_rms: float
    ok: bool
    reason: str = ""


@dataclass(frozen=True)
class LoopTraces:
    """The measured signals of one run, one value per loop sample."""

    rate_hz: float
    reference: np.ndarray
    v_est: np.ndarray
    x_meas: np.ndarray
    u: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    u_limit: float = DEFAULT_U_LIMIT


def params_from_vector(x) -> FOPIDParams:
    """:class:`FOPIDParams` from a vector in :data:`PARAM_ORDER`."""
    x = np.asarray(x, dtype=float)
    if x.shape != (len(PARAM_ORDER),):
        raise ValueError(f"expected {len(PARAM_ORDER)} values {PARAM_ORDER}, got shape {x.shape}")
    return FOPIDParams(**dict(zip(PARAM_ORDER, map(float, x))))


def vector_from_params(p: FOPIDParams) -> np.ndarray:
    """Vector in :data:`PARAM_ORDER` from :class:`FOPIDParams`."""
    return np.array([getattr(p, k) for k in PARAM_ORDER])


def _first_violation(tr: LoopTraces, limits: SafetyLimits) -> tuple[int, str] | None:
    """Index of the first sample outside the envelope and the rule, or None."""
    n = tr.reference.size
    checks = []
    finite = (np.isfinite(tr.v_est) & np.isfinite(tr.x_meas) & np.isfinite(tr.u)
              & np.isfinite(tr.p_a) & np.isfinite(tr.p_b))
    checks.append((~finite, "non-finite signal"))
    with np.errstate(invalid="ignore"):
        checks.append((np.abs(tr.v_est) > limits.v_max, f"|velocity| > {limits.v_max:g} m/s"))
        checks.append((np.maximum(tr.p_a, tr.p_b) > limits.p_max, f"pressure > {limits.p_max / 1e6:g} MPa"))
        checks.append((np.abs(tr.reference - tr.v_est) > limits.e_max, f"|error| > {limits.e_max:g} m/s"))
    first = None
    for bad, rule in checks:
        if bad.any():
            k = int(np.argmax(bad))
            if first is None or k < first[0]:
                first = (k, rule)
    # Persistent saturation: the output at its limit for at least
    # ``saturation_fraction`` of a sliding window of ``saturation_s``
    # (a bang-bang chatter between the two limits counts as well).
    w = max(1, int(round(limits.saturation_s * tr.rate_hz)))
    if n >= w:
        with np.errstate(invalid="ignore"):
            pinned = (np.abs(tr.u) >= tr.u_limit * (1.0 - 1e-9)).astype(np.int64)
        c = np.concatenate([[0], np.cumsum(pinned)])
        frac = (c[w:] - c[:-w]) / w  # window ending at sample w-1+i
        bad = frac >= limits.saturation_fraction
        if bad.any():
            k = int(np.argmax(bad)) + w - 1
            if first is None or k < first[0]:
                first = (k, f"saturated >= {limits.saturation_fraction:.0%} of {limits.saturation_s:g} s")
    return None if first is None else (min(first[0], n - 1), first[1])


def score_run(tr: LoopTraces, weights: Weights, limits: SafetyLimits = SafetyLimits()) -> Score:
    """Eq 61 for one run, or the penalty if the run left the envelope.

    Parameters
    ----------
    tr : LoopTraces
        Measured signals of the run (at least 101 samples for the jerk fit).
    weights : Weights
        ``w_E``, ``w_J``.
    limits : SafetyLimits
        Envelope; ``limits.of_cap`` is the penalty base.

    Returns
    -------
    Score
        ``of`` is ``w_E*RMSE + w_J*RMS(jerk)`` below ``of_cap`` for an accepted
        run, ``of_cap*(2 - k/n)`` in ``[of_cap, 2*of_cap]`` for a failed one.
    """
    n = tr.reference.size
    viol = _first_violation(tr, limits)
    if viol is None:
        rmse = float(np.sqrt(np.mean((tr.reference - tr.v_est) ** 2)))
        j = sg_jerk(tr.x_meas, 1.0 / tr.rate_hz)
        jrms = float(np.sqrt(np.mean(j ** 2)))
        of = weights.w_e * rmse + weights.w_j * jrms
        if of < limits.of_cap:
            return Score(of=of, rmse=rmse, jerk_rms=jrms, ok=True)
        viol = (n - 1, f"OF >= {limits.of_cap:g}")
    k, rule = viol
    return Score(of=limits.of_cap * (2.0 - k / n), rmse=float("nan"), jerk_rms=float("nan"),
                 ok=False, reason=f"{rule} at t = {k / tr.rate_hz:.3f} s")


def simulate(config: ObjectiveConfig, params: FOPIDParams) -> LoopTraces:
    """One closed-loop run of ``config`` with a FOPID of ``params`` (the back-end adapter).

    Everything the tuner needs from a simulation passes through here, so a
    different back end (e.g. :func:`eha.sim.scenario.run_scenario`) only
    replaces this function.
    """
    plant = PlantParams() if config.load_kg is None else PlantParams(m_load=config.load_kg)
    lpm = parse_target(config.target)
    faults = (FaultEvent(0.0, "leakage_lpm", lpm),) if lpm > 0 else ()
    ctrl = FOPID(params, config.rate_hz, order=config.order)
    res = run_closed_loop(resolve_profile(config.profile), plant, controller=ctrl,
                          rate_hz=config.rate_hz, seed=config.seed, faults=faults)
    return LoopTraces(rate_hz=config.rate_hz, reference=res.reference, v_est=res.v_est,
                      x_meas=res.x_meas, u=res.u, p_a=res.p_a_meas, p_b=res.p_b_meas,
                      u_limit=ctrl.u_limit)


def evaluate(config: ObjectiveConfig, params: FOPIDParams) -> Score:
    """Simulate and score one parameter set."""
    return score_run(simulate(config, params), config.weights, config.limits)


class SimObjective:
    """Picklable ``x -> OF`` over :data:`PARAM_ORDER` vectors for the offline tuner."""

    def __init__(self, config: ObjectiveConfig) -> None:
        self.config = config

    def __call__(self, x) -> float:
        return evaluate(self.config, params_from_vector(x)).of
