"""Closed-loop scenarios: plant, denoiser, fault detector and controller in one process.

:func:`run_scenario` runs a :class:`ScenarioSpec` with the same library code
the services run, without Zenoh:

* the fast loop (:class:`eha.sim.closed_loop.ClosedLoopSim`: plant, sensors,
  regression velocity, controller, valve) advances in chunks of
  ``detection.chunk`` samples (512 = one fractal hop at 1 kHz);
* after each chunk the measured signal named by the calibration
  (fractal method; ``model.signal``: denoised P_B by default, in MPa) is conditioned exactly as
  the fault-detector service conditions it
  (:class:`eha.detection.signals.SignalConditioner`: the streaming wavelet
  denoiser, or the Savitzky-Golay jerk) and fed to the streaming fault
  decision (:class:`eha.detection.dof.FaultDecision`);
* the chunk's decisions feed the DoF_set latch
  (:class:`eha.control.arbiter.DofLatch`, :func:`chunk_indication`): the chunk
  counts as an indication if every decision in it that could decide detected
  a fault, and the latch holds the DoF of the last of them; a chunk in which
  the detector could not decide at all is "cannot see", as a status with
  ``decidable: false`` is to the controller service;
* the latched ``DoF_set`` is the arbiter input of the *next* chunk, i.e. the
  controller reacts one chunk (0.512 s at 1 kHz) after the detector, as a
  service reading ``fault/dof`` between samples would at the earliest.

A fixed ``dof_set`` (optionally from a time ``dof_set_t``) overrides the
latch, for controller comparisons independent of the detector's calibration.
The detector still runs and its trajectory is reported.

Detector (``detection.method``): the flow-balance leak estimate
(:mod:`eha.detection.flow_balance`, default: fed with the applied command,
solenoids, measured position and pressures of every chunk) or the thesis's
fractal DoF.  Calibration: ``detection.model_path`` (a
:class:`~eha.detection.flow_balance.FlowBalanceModel` or
:class:`eha.detection.dof.DegreeOfFault` JSON file) or, if none is given, the
packaged calibration of the simulated rig for that method; for the fractal
method the thesis lab-rig preset (:func:`eha.detection.dof.thesis_lab_rig`)
only if that file is missing.  The packaged fractal calibration states that
7 L/min is not detectable on the simulator (healthy-only, C_DoF = 1); the
``ftc-leak-*`` scenarios use a fixed ``DoF_set`` to compare controllers, the
``ftc-leak-*-live`` ones the latch of the flow-balance detector.

Named scenarios (:data:`SCENARIOS`, :func:`named_scenario`) are the cases of
docs/control.md; ``eha scenario run NAME`` writes their results.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from eha.conditioning.derivatives import jerk
from eha.control.arbiter import ArbiterConfig, DofLatch
from eha.control.catalog import resolve_profile
from eha.control.fopid import FOPID
from eha.control.gains import FOPIDParams, preset
from eha.control.pid import PID, PIDGains
from eha.control.valve import DEFAULT_OMEGA
from eha.detection.dof import DegreeOfFault, FaultDecision, thesis_lab_rig
from eha.detection.flow_balance import FlowBalance, FlowBalanceModel, FlowDecision
from eha.detection.flow_balance import default_model as default_flow_model
from eha.detection.signals import SignalConditioner
from eha.plant.params import PlantParams
from eha.plant.truth import sample_truth
from eha.sim.closed_loop import (
    T_PA_MEAS,
    T_PB_MEAS,
    T_SOL_Y,
    T_SOL_Z,
    T_U,
    T_X_MEAS,
    ClosedLoopResult,
    ClosedLoopSim,
    FaultEvent,
    FaultTolerantPair,
)

__all__ = [
    "ControllerSpec",
    "DetectionSpec",
    "FaultSpec",
    "RunResult",
    "SCENARIOS",
    "ScenarioResult",
    "ScenarioSpec",
    "build_controller",
    "chunk_indication",
    "detector_model",
    "named_scenario",
    "run_scenario",
    "segment_metrics",
    "switch_spikes",
    "write_results",
]


class FaultSpec(BaseModel):
    """A fault starting at ``t`` (s): see :class:`eha.sim.closed_loop.FaultEvent`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t: float = Field(ge=0.0, allow_inf_nan=False)
    kind: Literal["leakage_lpm", "leakage_coeff", "bulk_modulus", "load_mass"] = "leakage_lpm"
    value: float = Field(ge=0.0, allow_inf_nan=False)
    dp_pa: float = Field(3e6, gt=0.0, description="pressure difference of a leakage given in L/min [Pa]")

    def event(self) -> FaultEvent:
        return FaultEvent(self.t, self.kind, self.value, self.dp_pa)


class ControllerSpec(BaseModel):
    """Controller kind and its parameter sets."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["pid", "fopid", "ftc"] = "ftc"
    pid: PIDGains = Field(default_factory=PIDGains)
    healthy: FOPIDParams = Field(default_factory=lambda: preset("healthy"))
    faulty: FOPIDParams = Field(default_factory=lambda: preset("faulty"))
    order: int = Field(2, ge=2, le=4, description="Oustaloup order M")
    u_limit: float = Field(6.4, gt=0.0, le=10.0)
    arbiter: ArbiterConfig = Field(default_factory=ArbiterConfig)
    tracking: bool = Field(True, description="both FOPIDs track the blended output")


class DetectionSpec(BaseModel):
    """Online fault-detection path of the scenario."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = True
    method: Literal["flow_balance", "fractal"] = Field(
        "flow_balance", description="flow-balance leak estimate, or the thesis's fractal DoF (eqs 38-41)")
    model_path: str | None = Field(
        None, description="FlowBalanceModel or DegreeOfFault JSON (by method); None: packaged simulated rig")
    chunk: int = Field(512, ge=16, le=65536, description="samples per loop chunk")
    hold_s: float = Field(20.0, gt=0.0, description="DoF_set latch hold")
    latch_severity: Literal["thesis", "track"] = Field(
        "thesis", description="thesis: latch the DoF at the end of the hold; track: the hold's median, then "
        "the median of the fault's episode, restarted when the fault grows (eha.control.arbiter.DofLatch)")


class ScenarioSpec(BaseModel):
    """Everything that defines a closed-loop scenario (validated, extra keys are errors)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "custom"
    profile: str = Field("dig-and-dump", description="profile name or time,velocity CSV path")
    repeats: int = Field(1, ge=1, le=1000, description="profile repetitions back to back")
    loads: tuple[float, ...] = Field((367.0,), min_length=1, description="one run per load [kg]")
    faults: tuple[FaultSpec, ...] = ()
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    rate_hz: float = Field(1000.0, gt=0.0, le=20000.0)
    seed: int = Field(0, ge=0)
    plant: Literal["design", "truth"] = Field(
        "design", description="design model, or a truth-model rig drawn from plant_seed (eha.plant.truth)")
    plant_seed: int = Field(0, ge=0, description="seed of the truth-model rig (load: the run's)")
    window: int = Field(100, ge=2, le=5000, description="regression length N")
    omega: float = Field(DEFAULT_OMEGA, ge=0.0, description="valve hysteresis [Pa]")
    detection: DetectionSpec = Field(default_factory=DetectionSpec)
    dof_set: float | None = Field(None, ge=0.0, allow_inf_nan=False,
                                  description="fixed DoF_set overriding the latch")
    dof_set_t: float = Field(0.0, ge=0.0, description="time from which the fixed DoF_set applies [s]")

    @model_validator(mode="after")
    def _loads_in_range(self) -> "ScenarioSpec":
        for m in self.loads:
            if not 0.0 <= m <= 367.0:
                raise ValueError(f"load {m} kg outside 0-367 kg")
        return self


def build_controller(spec: ControllerSpec, rate_hz: float):
    """The controller object of ``spec`` for :class:`ClosedLoopSim`."""
    if spec.kind == "pid":
        return PID(spec.pid.model_copy(update={"u_limit": spec.u_limit}))
    healthy = FOPID(spec.healthy, rate_hz, order=spec.order, u_limit=spec.u_limit)
    if spec.kind == "fopid":
        return healthy
    faulty = FOPID(spec.faulty, rate_hz, order=spec.order, u_limit=spec.u_limit)
    return FaultTolerantPair(healthy, faulty, spec.arbiter, spec.tracking)


#: Packaged calibration of the simulated rig (owned by eha.detection).
DEFAULT_CALIBRATION = files("eha.detection").joinpath("data/sim_rig_calibration.json")
#: Trace column of each raw input the monitored signals are computed from.
_INPUT_COLUMN = {"p_b": T_PB_MEAS, "p_a": T_PA_MEAS, "x": T_X_MEAS}


def detector_model(spec: DetectionSpec) -> DegreeOfFault | FlowBalanceModel:
    """The calibration a scenario uses (see the module docstring)."""
    if spec.method == "flow_balance":
        if spec.model_path is not None:
            return FlowBalanceModel.model_validate_json(Path(spec.model_path).read_text(encoding="utf-8"))
        return default_flow_model()
    if spec.model_path is not None:
        return DegreeOfFault.model_validate_json(Path(spec.model_path).read_text(encoding="utf-8"))
    if DEFAULT_CALIBRATION.is_file():
        return DegreeOfFault.model_validate_json(DEFAULT_CALIBRATION.read_text(encoding="utf-8"))
    return thesis_lab_rig()


@dataclass(frozen=True)
class RunResult:
    """One load of a scenario: loop traces, detector trajectory and figures.

    ``dof_t``, ``dof``, ``detected`` are the detector's decisions (one per
    new fractal point or level-4 coefficient), ``latch_t`` the time the
    latch closed (NaN if never).
    """

    load: float
    loop: ClosedLoopResult
    dof_t: np.ndarray
    dof: np.ndarray
    detected: np.ndarray
    latch_t: float
    metrics: dict


@dataclass(frozen=True)
class ScenarioResult:
    """All runs of a scenario and its spec."""

    spec: ScenarioSpec
    runs: list[RunResult] = field(default_factory=list)
    detector_source: str = ""

    def summary(self) -> dict:
        """JSON-serialisable figures of every run."""
        return {
            "scenario": self.spec.model_dump(mode="json"),
            "detector": self.detector_source,
            "runs": [{"load": r.load, "latch_t": None if np.isnan(r.latch_t) else r.latch_t,
                      "metrics": r.metrics} for r in self.runs],
        }


def segment_metrics(res: ClosedLoopResult, t0: float, t1: float, settle_tail_s: float = 0.5) -> dict:
    """Figures of the loop over ``[t0, t1)``.

    ``sse`` is the steady-state error: the mean over the pulses (non-zero
    constant-reference segments longer than 1 s) of ``|mean(v_ref - v_est)|``
    over each pulse's last ``settle_tail_s``.  ``jerk_rms`` is the RMS of the
    true piston jerk and ``jerk_rms_meas`` that of the encoder position
    (Savitzky-Golay, 101 samples, cubic: :func:`eha.conditioning.derivatives.jerk`).
    ``overshoot`` is the largest excess of ``v_est`` beyond a pulse's reference
    in its direction.
    """
    fs = res.rate_hz
    a, b = int(round(t0 * fs)), min(int(round(t1 * fs)), res.t.size)
    r, ve = res.reference[a:b], res.v_est[a:b]
    err = r - ve
    edges = np.flatnonzero(np.diff(r) != 0.0) + 1
    bounds = np.concatenate([[0], edges, [r.size]])
    tails, over = [], 0.0
    n_tail = int(round(settle_tail_s * fs))
    for s0, s1 in zip(bounds[:-1], bounds[1:]):
        if r[s0] != 0.0 and s1 - s0 > fs:
            tails.append(abs(float(np.mean(err[s1 - n_tail:s1]))))
            over = max(over, float(np.max(np.sign(r[s0]) * (ve[s0:s1] - r[s0]))))
    dt = 1.0 / fs
    j_true = jerk(res.x, dt)[a:b]
    j_meas = jerk(res.x_meas, dt)[a:b]
    u = res.u[a:b]
    return {
        "t0": float(t0), "t1": float(b / fs),
        "rmse": float(np.sqrt(np.mean(err ** 2))),
        "rmse_true": float(np.sqrt(np.mean((r - res.v_true[a:b]) ** 2))),
        "sse": float(np.mean(tails)) if tails else float("nan"),
        "overshoot": over,
        "max_abs_u": float(np.max(np.abs(u))),
        "u_rms": float(np.sqrt(np.mean(u ** 2))),
        "saturated_fraction": float(np.mean(np.abs(u) >= 6.4 * (1.0 - 1e-12))),
        "jerk_rms": float(np.sqrt(np.mean(j_true ** 2))),
        "jerk_rms_meas": float(np.sqrt(np.mean(j_meas ** 2))),
    }


def switch_spikes(res: ClosedLoopResult, after_s: float = 0.3) -> np.ndarray:
    """Velocity spike at every solenoid change: the largest ``|v - v(t_switch)|``
    of the true velocity within ``after_s`` after it (section 2.5, Table 2.3)."""
    n = int(round(after_s * res.rate_hz))
    change = np.flatnonzero((np.diff(res.sol_y.astype(int)) != 0) | (np.diff(res.sol_z.astype(int)) != 0)) + 1
    return np.array([np.max(np.abs(res.v_true[k:k + n] - res.v_true[k])) for k in change
                     if k + n <= res.v_true.size])


def chunk_indication(results: list) -> tuple[float, bool, bool]:
    """``(dof, detected, decidable)`` of one chunk's decisions, for :meth:`DofLatch.step`.

    Only the decisions that could decide (``ready``) count, as for the controller
    service, which feeds the latch each status's ``decidable``: the chunk indicates
    the fault when every one of them detected it, and holds the DoF of the last;
    a chunk without one (the detector could not see) neither clears a running
    indication nor extends it by itself.
    """
    decided = [r for r in results if r.ready]
    if not decided:
        return 0.0, False, False
    return float(decided[-1].dof), all(r.detected for r in decided), True


def _run_one(spec: ScenarioSpec, load: float, ref: np.ndarray,
             model: DegreeOfFault | FlowBalanceModel | None) -> RunResult:
    fs = spec.rate_hz
    dt = 1.0 / fs
    if spec.plant == "truth":
        plant = {"truth": sample_truth(spec.plant_seed, load=load)}
    else:
        plant = {"plant_params": PlantParams(m_load=load)}
    sim = ClosedLoopSim(**plant, controller=build_controller(spec.controller, fs),
                        rate_hz=fs, seed=spec.seed, faults=[f.event() for f in spec.faults],
                        window=spec.window, omega=spec.omega)
    det = spec.detection
    flow = isinstance(model, FlowBalanceModel)
    decision = None
    if flow:
        balance, decision = FlowBalance(model.settings), FlowDecision(model)
    elif model is not None:
        decision = FaultDecision(model)
        cond = SignalConditioner(model.signal, dt)
        col = _INPUT_COLUMN[cond.column]
    latch = DofLatch(det.hold_s, severity=det.latch_severity)
    chunks, dof_t, dof, detected = [], [], [], []
    latch_t = float("nan")
    n_fed = 0  # samples given to the detector so far
    for k0 in range(0, ref.size, det.chunk):
        n = min(det.chunk, ref.size - k0)
        t = k0 * dt + np.arange(n) * dt
        if spec.dof_set is not None:
            d = np.where(t >= spec.dof_set_t, spec.dof_set, 0.0)
        else:
            d = np.full(n, latch.state.dof_set)
        tr = sim.advance(ref[k0:k0 + n], d)
        chunks.append(tr)
        if decision is None:
            continue
        if flow:
            # The command of each row is the one applied from that sample on (as the actuator side).
            results = [decision.update(e) for e in balance.push(
                k0 * dt, dt, tr[:, T_U], tr[:, T_SOL_Y] > 0.5, tr[:, T_SOL_Z] > 0.5,
                tr[:, T_X_MEAS], tr[:, T_PA_MEAS], tr[:, T_PB_MEAS])]
        else:
            x = cond.push(tr[:, col])
            results = decision.step(n_fed * dt, dt, x) if x.size else []
            n_fed += x.size
        for r in results:
            dof_t.append(r.t)
            dof.append(r.dof)
            detected.append(r.detected)
        was = latch.state.latched
        st = latch.step(k0 * dt, n * dt, *chunk_indication(results))
        if st.latched and not was:
            latch_t = (k0 + n) * dt
    tr = np.vstack(chunks)
    loop = sim.result(tr)
    total = ref.size * dt
    cuts = sorted({0.0, total, *(f.t for f in spec.faults if f.t < total),
                   *([spec.dof_set_t] if spec.dof_set is not None and 0 < spec.dof_set_t < total else []),
                   *([latch_t] if np.isfinite(latch_t) else [])})
    metrics = {
        "whole": segment_metrics(loop, 0.0, total),
        "segments": [segment_metrics(loop, a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b - a > 1.0],
        "loop": {k: v for k, v in loop.metrics.items()},
    }
    spikes = switch_spikes(loop)
    metrics["switch_spikes"] = {"n": int(spikes.size),
                                "max": float(spikes.max()) if spikes.size else 0.0,
                                "mean": float(spikes.mean()) if spikes.size else 0.0}
    if dof:
        metrics["detector"] = {"max_dof": float(np.max(dof)), "detected_fraction": float(np.mean(detected))}
    return RunResult(load=float(load), loop=loop, dof_t=np.asarray(dof_t), dof=np.asarray(dof),
                     detected=np.asarray(detected, dtype=bool), latch_t=latch_t, metrics=metrics)


def run_scenario(spec: ScenarioSpec, on_run=None) -> ScenarioResult:
    """Run every load of ``spec``; pure (no I/O except reading a detector model file).

    ``on_run(done, total)``, if given, is called after each load's run (progress display).

    Examples
    --------
    >>> spec = ScenarioSpec(profile="step-0.05", controller=ControllerSpec(kind="pid"),
    ...                     detection=DetectionSpec(enabled=False))
    >>> res = run_scenario(spec)
    >>> round(float(res.runs[0].loop.t[-1]), 3), res.runs[0].metrics["whole"]["max_abs_u"] < 6.4
    (5.999, True)
    """
    profile = resolve_profile(spec.profile)
    _, one = profile.sample(spec.rate_hz)
    ref = np.tile(np.asarray(one, dtype=np.float64), spec.repeats)
    model = detector_model(spec.detection) if spec.detection.enabled else None
    runs = []
    for m in spec.loads:
        runs.append(_run_one(spec, m, ref, model))
        if on_run is not None:
            on_run(len(runs), len(spec.loads))
    return ScenarioResult(spec=spec, runs=runs, detector_source=model.source if model else "off")


def _ftc(name: str, lpm: float, dof: float) -> ScenarioSpec:
    # Six dig-and-dump cycles (108 s): two healthy, fault from 36 s, DoF_set
    # from 72 s (36 s after the fault: the detector's 31 s window plus part of
    # the 20 s hold), so cycles 3-4 show U_H alone on the faulty plant and
    # cycles 5-6 the arbiter, on identical reference segments.
    return ScenarioSpec(name=name, repeats=6, faults=(FaultSpec(t=36.0, value=lpm),),
                        dof_set=dof, dof_set_t=72.0)


#: Named scenarios: name -> (spec, description).
SCENARIOS: dict[str, tuple[ScenarioSpec, str]] = {
    "healthy-pid": (ScenarioSpec(name="healthy-pid", loads=(0.0, 163.0, 367.0),
                                 controller=ControllerSpec(kind="pid"), detection=DetectionSpec(enabled=False)),
                    "eq-34 PID, four pulses 0.05 m/s, 0/163/367 kg"),
    "healthy-fopid": (ScenarioSpec(name="healthy-fopid", loads=(0.0, 163.0, 367.0),
                                   controller=ControllerSpec(kind="fopid"), detection=DetectionSpec(enabled=False)),
                      "Table 5.3 FOPID, four pulses 0.05 m/s, 0/163/367 kg"),
    "ftc-leak-7": (_ftc("ftc-leak-7", 7.0, 0.8), "7 L/min leak at 36 s, DoF_set 0.8 from 72 s (fixed)"),
    "ftc-leak-3.2": (_ftc("ftc-leak-3.2", 3.2, 0.15), "3.2 L/min leak at 36 s, DoF_set 0.15 from 72 s (fixed)"),
    "ftc-leak-1.5": (_ftc("ftc-leak-1.5", 1.5, 0.07), "1.5 L/min leak at 36 s, DoF_set 0.07 from 72 s (fixed)"),
    **{f"ftc-leak-{v:g}-live": (ScenarioSpec(name=f"ftc-leak-{v:g}-live", repeats=6, faults=(FaultSpec(t=36.0, value=v),)),
                                f"{v:g} L/min leak at 36 s, DoF_set latched from the flow-balance detector")
       for v in (7.0, 3.2, 1.5)},
    "hysteresis-0": (ScenarioSpec(name="hysteresis-0", loads=(163.0, 367.0), omega=0.0,
                                  controller=ControllerSpec(kind="fopid"), detection=DetectionSpec(enabled=False)),
                     "healthy FOPID, valve without hysteresis"),
    "hysteresis-0.2": (ScenarioSpec(name="hysteresis-0.2", loads=(163.0, 367.0), omega=0.2e6,
                                    controller=ControllerSpec(kind="fopid"), detection=DetectionSpec(enabled=False)),
                       "healthy FOPID, valve hysteresis 0.2 MPa"),
}


def named_scenario(name: str) -> ScenarioSpec:
    """The spec of a named scenario (:data:`SCENARIOS`)."""
    try:
        return SCENARIOS[name][0]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; one of {', '.join(SCENARIOS)}") from None


def write_results(result: ScenarioResult, out_dir: str | Path, plots: bool = True) -> list[Path]:
    """Write ``<name>.npz`` (traces per load), ``<name>.json`` (summary) and plots.

    Returns the written paths.  Plots need matplotlib (imported here, Agg backend).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = result.spec.name
    arrays = {}
    for i, r in enumerate(result.runs):
        lp = r.loop
        for key in ("t", "reference", "v_est", "v_true", "x", "x_meas", "u", "u_h", "u_f", "w_f",
                    "dof_set", "p_a", "p_b", "p_a_meas", "p_b_meas", "sol_y", "sol_z"):
            arrays[f"run{i}_{key}"] = getattr(lp, key)
        arrays[f"run{i}_dof_t"], arrays[f"run{i}_dof"] = r.dof_t, r.dof
        arrays[f"run{i}_detected"] = r.detected
    paths = [out / f"{name}.npz", out / f"{name}.json"]
    np.savez_compressed(paths[0], loads=np.array([r.load for r in result.runs]), **arrays)
    paths[1].write_text(json.dumps(result.summary(), indent=2) + "\n", encoding="utf-8")
    if plots:
        paths += _plot(result, out)
    return paths


def _plot(result: ScenarioResult, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for r in result.runs:
        lp = r.loop
        fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
        ax[0].plot(lp.t, lp.reference, "k", lw=1, label="reference")
        ax[0].plot(lp.t, lp.v_est, lw=0.8, label="v_est")
        ax[0].set_ylabel("velocity [m/s]")
        ax[1].plot(lp.t, lp.u, lw=0.8, label="U")
        if result.spec.controller.kind == "ftc":
            ax[1].plot(lp.t, lp.u_h, lw=0.6, alpha=0.7, label="U_H")
            ax[1].plot(lp.t, lp.u_f, lw=0.6, alpha=0.7, label="U_F")
        ax[1].set_ylabel("motor [V]")
        ax[2].plot(lp.t, lp.p_a * 1e-6, lw=0.8, label="p_a")
        ax[2].plot(lp.t, lp.p_b * 1e-6, lw=0.8, label="p_b")
        ax[2].set_ylabel("pressure [MPa]")
        ax[3].plot(lp.t, lp.dof_set, lw=1, label="DoF_set")
        ax[3].plot(lp.t, lp.w_f, lw=1, label="w_F")
        if r.dof.size:
            ax[3].plot(r.dof_t, r.dof, ".", ms=1, label="DoF (detector)")
        ax[3].set_ylabel("DoF / weight")
        ax[3].set_xlabel("t [s]")
        for a in ax:
            a.legend(loc="upper right", fontsize=7)
            a.grid(alpha=0.3)
        fig.suptitle(f"{result.spec.name}, {r.load:g} kg")
        fig.tight_layout()
        p = out / f"{result.spec.name}_{int(r.load)}kg.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
