"""Validation battery of the detectors on sampled truth-model rigs (issue 13).

Every case is one closed-loop run of the in-process loop
(:class:`eha.sim.closed_loop.ClosedLoopSim` with a :func:`eha.plant.truth.sample_truth`
rig and the healthy FOPID of section 5.3) over one motion class, with or
without a fault, followed by the detectors on its measured signals exactly as
the service would get them (flow balance: applied command, solenoids, encoder
position, both pressures; fractal DoF: the denoised rod-side pressure).

Seeds: truth rigs ``PLANT_SEED0 + i`` and noise seeds ``NOISE_SEED0 + case``, disjoint
from every seed used for calibration (0-3) or validation/tuning (10-31, 100-105).

Everything here is pure: :func:`run_case` returns arrays, :func:`summarise`
turns case results into the tables of ``docs/fault_detection.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eha.control.arbiter import DofLatch
from eha.control.fopid import FOPID
from eha.control.gains import preset
from eha.control.profiles import dig_and_dump
from eha.detection.flow_balance import FlowBalanceModel, FlowDecision, default_model, flow_blocks, flow_estimates
from eha.plant.truth import sample_truth
from eha.sim.closed_loop import (
    T_PA_MEAS,
    T_PB_MEAS,
    T_SOL_Y,
    T_SOL_Z,
    T_U,
    T_X_MEAS,
    ClosedLoopSim,
    FaultEvent,
)

PLANT_SEED0 = 10_000
NOISE_SEED0 = 20_000
RATE_HZ = 1000.0

#: Motion classes of the battery (issue 13); ``sine`` and ``triangle`` come in variants.
PROFILE_CLASSES = ("four-pulse", "dig-and-dump", "sine", "triangle", "joystick", "long-rests", "idle")
SINE_VARIANTS = ((0.02, 0.1), (0.05, 0.1), (0.02, 0.25), (0.04, 0.25))  # (amplitude m/s, frequency Hz)

LEAK_SEVERITIES = (0.25, 0.5, 1.2, 3.2, 7.0)
BETA_SEVERITIES = (344.5e6, 1033.5e6, 1378e6)
FAULTS = tuple([("leak", v) for v in LEAK_SEVERITIES] + [("beta", v) for v in BETA_SEVERITIES]
               + [("growing", 7.0), ("intermittent", 7.0)])

GROWING_S = 300.0  # 0 -> 7 L/min over this long
INTERMITTENT_S = 5.0  # on / off phase


def profile(kind: str, duration: float, variant: int = 0, seed: int = 0, fs: float = RATE_HZ) -> np.ndarray:
    """Velocity reference (m/s) of a motion class, ``duration`` s at ``fs``; net displacement bounded."""
    n = int(round(duration * fs))
    t = np.arange(n) / fs
    if kind == "four-pulse":
        one = dig_and_dump(0.05)
        base = np.asarray(one(np.arange(int(round(one.duration * fs))) / fs), dtype=np.float64)
        return np.resize(base, n)
    if kind == "dig-and-dump":
        # dig slowly, lift fast, dump, with short rests: zero net displacement per cycle
        seg = [(1.0, 0.0), (3.0, -0.03), (1.0, 0.0), (2.5, 0.06), (1.0, 0.0), (1.5, -0.04), (1.0, 0.0)]
        base = np.concatenate([np.full(int(round(d * fs)), v) for d, v in seg])
        return np.resize(base, n)
    if kind == "sine":
        a, f = SINE_VARIANTS[variant % len(SINE_VARIANTS)]
        return a * np.sin(2 * np.pi * f * t)
    if kind == "triangle":
        period = 8.0 if variant % 2 == 0 else 4.0
        ph = (t / period) % 1.0
        return 0.04 * (4 * np.abs(ph - 0.5) - 1.0)
    if kind == "joystick":
        rng = np.random.default_rng([0x6A6F, seed])
        # operator-like: a new stick position every 0.5-3 s, first-order smoothed (0.3 s),
        # and a weak pull back to home so the arm stays inside the stroke
        v = np.zeros(n)
        k = 0
        while k < n:
            d = int(rng.uniform(0.5, 3.0) * fs)
            v[k:k + d] = rng.choice([0.0, rng.uniform(-0.06, 0.06)], p=[0.25, 0.75])
            k += d
        a = 1.0 / (0.3 * fs)
        out = np.empty(n)
        s = x = 0.0
        for i in range(n):
            s += a * (v[i] - s)
            out[i] = s - 0.5 * x
            x += out[i] / fs
        return out
    if kind == "long-rests":
        one = dig_and_dump(0.05)
        base = np.asarray(one(np.arange(int(round(one.duration * fs))) / fs), dtype=np.float64)
        return np.resize(np.concatenate([base, np.zeros(int(30 * fs))]), n)
    if kind == "idle":
        return np.zeros(n)
    raise ValueError(f"unknown motion class {kind!r}")


def fault_events(kind: str, value: float, onset: float, duration: float) -> list[FaultEvent]:
    """The schedule of a battery fault from ``onset`` to ``duration``."""
    if kind == "none":
        return []
    if kind == "leak":
        return [FaultEvent(onset, "leakage_lpm", value)]
    if kind == "beta":
        return [FaultEvent(onset, "bulk_modulus", value)]
    if kind == "growing":
        ts = np.arange(onset, duration, 0.5)
        return [FaultEvent(float(t), "leakage_lpm", float(min(value, value * (t - onset) / GROWING_S))) for t in ts]
    if kind == "intermittent":
        ts = np.arange(onset, duration, INTERMITTENT_S)
        return [FaultEvent(float(t), "leakage_lpm", value if i % 2 == 0 else 0.0) for i, t in enumerate(ts)]
    raise ValueError(f"unknown fault kind {kind!r}")


def true_leak(kind: str, value: float, onset: float, t: np.ndarray) -> np.ndarray:
    """The true leak (L/min at 3 MPa) at times ``t`` (the value of the last event before ``t``)."""
    t = np.asarray(t, dtype=np.float64)
    if kind == "leak":
        return np.where(t >= onset, value, 0.0)
    if kind == "growing":
        tk = np.floor((t - onset) / 0.5) * 0.5
        return np.where(t >= onset, np.minimum(value, value * tk / GROWING_S), 0.0)
    if kind == "intermittent":
        on = (np.floor((t - onset) / INTERMITTENT_S) % 2) == 0
        return np.where((t >= onset) & on, value, 0.0)
    return np.zeros_like(t)


@dataclass(frozen=True)
class CaseSpec:
    plant: int  # index of the truth rig
    profile: str
    variant: int
    fault: str  # none | leak | beta | growing | intermittent
    value: float
    onset: float
    duration: float
    noise_seed: int


@dataclass
class CaseResult:
    spec: CaseSpec
    load: float
    t: np.ndarray  # decision times of the flow balance
    ready: np.ndarray
    detected: np.ndarray
    fault_type: np.ndarray
    leak: np.ndarray
    beta: np.ndarray
    dof: np.ndarray
    reason: np.ndarray
    fractal_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fractal_ready: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    fractal_detected: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def _controller():
    return FOPID(preset("healthy"), RATE_HZ, order=2, u_limit=6.4)


def simulate_case(spec: CaseSpec) -> tuple[np.ndarray, float]:
    """Trace matrix of a case and the rig's load."""
    truth = sample_truth(PLANT_SEED0 + spec.plant)
    ref = profile(spec.profile, spec.duration, spec.variant, spec.noise_seed)
    sim = ClosedLoopSim(truth=truth, controller=_controller(), rate_hz=RATE_HZ, seed=spec.noise_seed,
                        faults=fault_events(spec.fault, spec.value, spec.onset, spec.duration))
    return sim.advance(ref), truth.plant.m_load


def flow_decisions(tr: np.ndarray, model: FlowBalanceModel, dt: float = 1.0 / RATE_HZ):
    """The flow balance's decisions over a trace (batch form, identical to the stream)."""
    st = model.settings
    blocks = flow_blocks(tr[:, T_U], tr[:, T_SOL_Y] > 0.5, tr[:, T_SOL_Z] > 0.5, tr[:, T_X_MEAS],
                         tr[:, T_PA_MEAS], tr[:, T_PB_MEAS], dt, st)
    return FlowDecision(model).run(flow_estimates(blocks, st))


def _decisions(spec, load, tr, model):
    dec = flow_decisions(tr, model)
    return CaseResult(
        spec=spec, load=load,
        t=np.array([d.t for d in dec]), ready=np.array([d.ready for d in dec], dtype=bool),
        detected=np.array([d.detected for d in dec], dtype=bool),
        fault_type=np.array([d.fault_type for d in dec]), leak=np.array([d.leak_lpm for d in dec]),
        beta=np.array([d.beta for d in dec]), dof=np.array([d.dof for d in dec]),
        reason=np.array([d.reason for d in dec]),
    )


def run_case(spec: CaseSpec, model: FlowBalanceModel | None = None, fractal_model=None,
             models: dict | None = None) -> CaseResult | dict:
    """Simulate one case and run the detectors on it.

    With ``models`` (name -> :class:`FlowBalanceModel`, or None for a rig whose
    commissioning was refused: all its decisions undecidable) the result is a dict of
    :class:`CaseResult` per name, all on the same simulated run; the fractal DoF is
    attached to each.
    """
    tr, load = simulate_case(spec)
    named = models if models is not None else {"": model if model is not None else default_model()}
    out = {name: _decisions(spec, load, tr, m) for name, m in named.items() if m is not None}
    for name in (n for n, m in named.items() if m is None):
        # a rig whose commissioning was refused has no detector: every decision is undecidable
        like = next(iter(out.values())) if out else _decisions(spec, load, tr, default_model())
        none = np.zeros(like.t.size, dtype=bool)
        out[name] = CaseResult(spec=spec, load=load, t=like.t, ready=none, detected=none,
                               fault_type=np.full(like.t.size, "none"), leak=np.full(like.t.size, np.nan),
                               beta=np.full(like.t.size, np.nan), dof=np.zeros(like.t.size),
                               reason=np.full(like.t.size, "not commissioned (commissioning refused)"))
    if fractal_model is not None:
        from eha.detection.dof import degree_of_fault_trajectory
        from eha.detection.signals import monitored_signal

        sig = monitored_signal(fractal_model.signal, 1.0 / RATE_HZ, p_a=tr[:, T_PA_MEAS], p_b=tr[:, T_PB_MEAS],
                               x=tr[:, T_X_MEAS])
        traj = degree_of_fault_trajectory(sig, 1.0 / RATE_HZ, fractal_model)
        ready = np.asarray(traj.ready, dtype=bool)
        for r in out.values():
            r.fractal_t = np.asarray(traj.t)
            r.fractal_ready = ready
            r.fractal_detected = ready & (np.asarray(traj.dof) > fractal_model.detection_threshold)
    return out if models is not None else out[""]


COMMISSION_SEED0 = 30_000
COMMISSION_CLASSES = ("four-pulse", "dig-and-dump", "joystick")


COMMISSION_S = 80.0  # simulated seconds of each commissioning run
#: Simulated seconds of one rig's commissioning (:func:`commission_rig` at its default length).
RIG_COMMISSIONING_S = len(COMMISSION_CLASSES) * COMMISSION_S


def commission_rig(plant: int, seconds: float = COMMISSION_S, base: FlowBalanceModel | None = None):
    """Self-calibrate the flow balance on rig ``plant`` from healthy commissioning runs.

    Returns ``(model or None, note)``: None with the reason when commissioning refuses.
    """
    from eha.detection.flow_balance import CommissioningError, FlowBalanceSettings, commission

    st = FlowBalanceSettings() if base is None else base.settings
    records = []
    for j, cls in enumerate(COMMISSION_CLASSES):
        tr, _ = simulate_case(CaseSpec(plant, cls, j, "none", 0.0, 0.0, seconds, COMMISSION_SEED0 + 10 * plant + j))
        records.append(dict(u=tr[:, T_U], sol_y=tr[:, T_SOL_Y] > 0.5, sol_z=tr[:, T_SOL_Z] > 0.5, x=tr[:, T_X_MEAS],
                            p_a=tr[:, T_PA_MEAS], p_b=tr[:, T_PB_MEAS]))
    try:
        m = commission(records, 1.0 / RATE_HZ, st)
    except CommissioningError as exc:
        return None, str(exc)
    return m, m.source


def battery_cases(plants: int = 50, hours: float = 10.0, fault_s: float = 120.0, onset: float = 60.0,
                  first_plant: int = 0):
    """The cases of a battery: healthy time spread over rigs and motion classes, then one fault case per
    (rig, fault) pair in round robin over the fault list and the motion classes.

    ``first_plant``: rigs ``first_plant .. first_plant + plants - 1`` (and noise seeds offset by
    ``1000 * first_plant``): a development set at e.g. 1000 shares no rig and no seed with the
    reported battery (rigs 0-49).
    """
    cases = []
    per_plant = hours * 3600.0 / plants
    n_cls = len(PROFILE_CLASSES)
    seg = per_plant / n_cls
    k = 1000 * first_plant
    for i in range(first_plant, first_plant + plants):
        for j, cls in enumerate(PROFILE_CLASSES):
            cases.append(CaseSpec(i, cls, i, "none", 0.0, 0.0, seg, NOISE_SEED0 + k))
            k += 1
    for i in range(first_plant, first_plant + plants):
        for j, (kind, value) in enumerate(FAULTS):
            if (i + j) % 5:  # a fifth of the (rig, fault) pairs: every fault on plants/5 rigs
                continue
            cls = PROFILE_CLASSES[(i + 2 * j) % n_cls]
            dur = onset + (GROWING_S + 20.0 if kind == "growing" else fault_s)
            cases.append(CaseSpec(i, cls, i + j, kind, value, onset, dur, NOISE_SEED0 + k))
            k += 1
    return cases


def _fmt(x, f="{:.1f}"):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f.format(x)


#: The latch rules the battery evaluates on its leak cases (``DofLatch(severity=...)``).
LATCH_RULES = ("thesis", "track")


def latch_case(r: CaseResult, hold_s: float = 20.0, severity: str = "thesis") -> tuple[float, float]:
    """Feed a case's decisions to :class:`DofLatch` as the controller service does.

    Each decision covers the time to the next one and is given as the fault detector's status
    gives it (its DoF, detected, decidable): only a leak has a DoF above 0, so only a leak
    indicates, and an undecidable decision is "cannot see". Returns ``(latch time, DoF_set
    at the end of the case)``; ``(nan, 0)`` if it never latched.
    """
    latch = DofLatch(hold_s, severity=severity)
    gaps = np.diff(r.t)
    dts = np.append(gaps, gaps[-1] if gaps.size else 0.5)
    latched_t = np.nan
    for t, dt, dof, det, ready in zip(r.t, dts, r.dof, r.detected, r.ready):
        st = latch.step(float(t), float(dt), float(dof), bool(det), decidable=bool(ready))
        if st.latched and not np.isfinite(latched_t):
            latched_t = float(t + dt)
    return latched_t, latch.state.dof_set if latch.state.latched else 0.0


def _latch_figures(rs: list[CaseResult], kind: str, window_s: float, hold_s: float = 20.0) -> dict:
    """Per latch rule: cases latched, latch delay after onset, and DoF_set at the end of each case
    against the DoF its leak estimate indicated (the consistency of issue 13's rule)."""
    out = {}
    for rule in LATCH_RULES:
        delays, ratios = [], []
        for r in rs:
            latched_t, dof_set = latch_case(r, hold_s, rule)
            if not np.isfinite(latched_t):
                continue
            delays.append(latched_t - r.spec.onset)
            leak_on = r.detected & (r.fault_type == "internal_leakage")
            # the estimate's DoF: over the fault window (a growing leak: over its last hold)
            since = r.t[-1] - hold_s if kind == "growing" else r.spec.onset + window_s
            est = r.dof[leak_on & (r.t >= since)]
            if est.size and np.median(est) > 0:
                ratios.append(dof_set / float(np.median(est)) - 1.0)
        ratios_a = np.asarray(ratios)
        out[rule] = {"latched": len(delays), "cases": len(rs),
                     "delay_median": float(np.median(delays)) if delays else np.nan,
                     "ratio_median": float(np.median(ratios_a)) if ratios else np.nan,
                     "ratio_worst": float(ratios_a[np.argmax(np.abs(ratios_a))]) if ratios else np.nan,
                     "within_25": float(np.mean(np.abs(ratios_a) <= 0.25)) if ratios else np.nan}
    return out


def summarise(results: list[CaseResult], window_s: float = 10.0, startup_s: float = 10.0) -> dict:
    """Figures of a battery: false alarms, detection per severity, decidability per class, estimates.

    Every case starts the detector afresh, and its first ``startup_s`` (one estimate window)
    cannot be decided by construction: the decidable fraction of a motion class is counted
    after it (``decidable``), and also over the whole run (``decidable_with_startup``).
    """
    out: dict = {"healthy": {}, "faults": {}, "classes": {}, "fractal": {}}
    healthy = [r for r in results if r.spec.fault == "none"]
    hours = sum(r.spec.duration for r in healthy) / 3600.0
    fa_leak = sum(int(np.sum(r.detected & (r.fault_type == "internal_leakage"))) for r in healthy)
    fa_beta = sum(int(np.sum(r.detected & (r.fault_type == "bulk_modulus"))) for r in healthy)
    n_dec = sum(int(r.ready.sum()) for r in healthy)
    worst = max((float(np.nanmax(np.abs(r.leak[r.ready]))) for r in healthy if r.ready.any()), default=np.nan)
    out["healthy"] = {"hours": hours, "rigs": len({r.spec.plant for r in healthy}), "decisions": n_dec,
                      "false_leak": fa_leak, "false_beta": fa_beta, "max_abs_leak": worst,
                      "leak_q999": float(np.quantile(np.abs(np.concatenate([r.leak[r.ready] for r in healthy])), 0.999))
                      if n_dec else np.nan}
    frac_h = [r for r in healthy if r.fractal_t.size]
    if frac_h:
        out["fractal"]["healthy"] = {"decisions": int(sum(r.fractal_ready.sum() for r in frac_h)),
                                     "false": int(sum(r.fractal_detected.sum() for r in frac_h)),
                                     "hours": sum(r.spec.duration for r in frac_h) / 3600.0}
    for cls in PROFILE_CLASSES:
        rs = [r for r in results if r.spec.profile == cls and r.spec.fault == "none"]
        if rs:
            after = [r.ready[r.t >= startup_s] for r in rs]
            ready = np.concatenate(after)
            per_rig = [float(a.mean()) for a in after if a.size]
            # why the rest is not decidable: the commonest reasons, as shares of all the class's decisions
            why = np.concatenate([r.reason[r.t >= startup_s][~r.ready[r.t >= startup_s]] for r in rs])
            names, counts = np.unique(why, return_counts=True)
            out["classes"][cls] = {"decidable": float(ready.mean()) if ready.size else np.nan,
                                   "worst_rig": min(per_rig) if per_rig else np.nan, "decisions": int(ready.size),
                                   "decidable_with_startup": float(np.concatenate([r.ready for r in rs]).mean()),
                                   "why_not": [(str(n), c / ready.size) for c, n in
                                               sorted(zip(counts, names), reverse=True)[:3]]}
    for kind, value in FAULTS:
        rs = [r for r in results if r.spec.fault == kind and r.spec.value == value]
        if not rs:
            continue
        right = "bulk_modulus" if kind == "beta" else "internal_leakage"
        wrong = "internal_leakage" if kind == "beta" else "bulk_modulus"
        hits = n = wrong_n = decidable = total = 0
        delays, est_err, at_detect, frac_hits, frac_n = [], [], [], 0, 0
        for r in rs:
            on = r.spec.onset
            win = r.t >= on + window_s
            if kind == "intermittent":
                win = r.t >= on + window_s
            sel = win & r.ready
            truth = true_leak(kind, value, on, r.t)
            if kind == "growing":
                sel = sel & (truth >= 0.5)
            hits += int(np.sum(r.detected[sel] & (r.fault_type[sel] == right)))
            wrong_n += int(np.sum(r.detected[r.t >= on] & (r.fault_type[r.t >= on] == wrong)))
            n += int(sel.sum())
            decidable += int(np.sum(r.ready[r.t >= on]))
            total += int(np.sum(r.t >= on))
            first = np.flatnonzero((r.t >= on) & r.detected & (r.fault_type == right))
            delays.append(float(r.t[first[0]] - on) if first.size else np.inf)
            if first.size and kind == "growing":
                at_detect.append(float(truth[first[0]]))
            if kind == "leak" and sel.any():
                est_err.append(float(np.median(r.leak[sel]) / value - 1.0))
            if r.fractal_t.size:
                fs = (r.fractal_t >= on + window_s) & r.fractal_ready
                frac_hits += int(r.fractal_detected[fs].sum())
                frac_n += int(fs.sum())
        d = np.asarray(delays)
        out["faults"][f"{kind} {value:g}"] = {
            "cases": len(rs), "detected": hits / n if n else np.nan, "decisions": n,
            "decidable": decidable / total if total else np.nan, "misattributed": wrong_n,
            "first_median": float(np.median(d)), "first_max": float(np.max(d)),
            "never": int(np.sum(~np.isfinite(d))),
            "estimate_err_median": float(np.median(est_err)) if est_err else np.nan,
            "estimate_err_worst": float(est_err[int(np.argmax(np.abs(est_err)))]) if est_err else np.nan,
            "true_leak_at_detection_max": float(np.max(at_detect)) if at_detect else np.nan,
            "fractal_detected": frac_hits / frac_n if frac_n else np.nan,
        }
        if kind != "beta":
            out["faults"][f"{kind} {value:g}"]["latch"] = _latch_figures(rs, kind, window_s)
    return out


def tables(summary: dict) -> str:
    """Markdown tables of :func:`summarise`."""
    h = summary["healthy"]
    lines = [f"Healthy: {h['hours']:.2f} h on {h['rigs']} truth rigs, {h['decisions']} decidable flow-balance "
             f"decisions: **{h['false_leak']} false leak** and **{h['false_beta']} false bulk-modulus** decisions; "
             f"largest |leak estimate| {_fmt(h['max_abs_leak'], '{:.3f}')} L/min "
             f"(0.999 quantile {_fmt(h['leak_q999'], '{:.3f}')}).", ""]
    if "healthy" in summary["fractal"]:
        f = summary["fractal"]["healthy"]
        lines += [f"Fractal DoF, healthy: {f['false']} detections of {f['decisions']} ready points "
                  f"({f['hours']:.2f} h).", ""]
    lines += ["| motion class | decidable (flow balance, after the start-up window) | worst rig | decisions "
              "| decidable with the start-up | not decidable: commonest reasons (share of the decisions) |",
              "|---|---|---|---|---|---|"]
    for cls, c in summary["classes"].items():
        why = "; ".join(f"{100 * share:.1f} % {reason.split(' (')[0]}" for reason, share in c["why_not"]
                        if share >= 0.0005)
        lines.append(f"| {cls} | {100 * c['decidable']:.1f} % | {100 * c['worst_rig']:.1f} % | {c['decisions']} "
                     f"| {100 * c['decidable_with_startup']:.1f} % | {why or 'none'} |")
    lines += ["", "| fault | cases | detected (right type, decidable, from onset + 10 s) | decidable after onset "
              "| first detection median / max s (never) | median estimate error (worst) | misattributed decisions "
              "| fractal DoF detected |", "|---|---|---|---|---|---|---|---|"]
    for name, f in summary["faults"].items():
        extra = ""
        if np.isfinite(f["true_leak_at_detection_max"]):
            extra = f"; true leak at first detection ≤ {f['true_leak_at_detection_max']:.2f} L/min"
        lines.append(
            f"| {name} | {f['cases']} | {_fmt(100 * f['detected'] if np.isfinite(f['detected']) else np.nan)} % "
            f"| {_fmt(100 * f['decidable'] if np.isfinite(f['decidable']) else np.nan)} % "
            f"| {_fmt(f['first_median'])} / {_fmt(f['first_max'])} ({f['never']}){extra} "
            f"| {_fmt(100 * f['estimate_err_median'], '{:+.0f} %')} ({_fmt(100 * f['estimate_err_worst'], '{:+.0f} %')}) "
            f"| {f['misattributed']} | {_fmt(100 * f['fractal_detected'] if np.isfinite(f['fractal_detected']) else np.nan)} % |")
    latches = {name: f["latch"] for name, f in summary["faults"].items() if "latch" in f}
    if latches:
        lines += ["", "DoF_set latch (20 s hold) over each leak case's decisions, as the controller service feeds it; "
                  "DoF_set at the case's end against the DoF of its leak estimate (median over the fault window; "
                  "a growing leak: over its last 20 s):", "",
                  "| fault | rule | latched | latched after onset, median s | DoF_set / estimate's DoF − 1: median (worst) "
                  "| within ±25 % |", "|---|---|---|---|---|---|"]
        for name, by in latches.items():
            for rule, x in by.items():
                lines.append(f"| {name} | {rule} | {x['latched']} of {x['cases']} | {_fmt(x['delay_median'])} "
                             f"| {_fmt(100 * x['ratio_median'], '{:+.0f} %')} ({_fmt(100 * x['ratio_worst'], '{:+.0f} %')}) "
                             f"| {_fmt(100 * x['within_25'] if np.isfinite(x['within_25']) else np.nan)} % |")
    return "\n".join(lines)


#: Where a pool worker reports its simulated seconds (set by :func:`_init_worker`; None in the parent).
_progress_queue = None


def _init_worker(queue):
    global _progress_queue
    _progress_queue = queue


def _rig_seconds(cases) -> float:
    """Simulated seconds of one rig's job: its commissioning runs and its cases."""
    return RIG_COMMISSIONING_S + sum(c.duration for c in cases)


def _rig_job(args, on_seconds=None):
    """Commission one rig and run its cases; ``on_seconds(s)`` after each simulated piece of ``s`` seconds
    (in a pool worker: onto the parent's queue)."""
    plant, cases, fractal_every = args
    if on_seconds is None and _progress_queue is not None:
        on_seconds = _progress_queue.put
    commissioned, note = commission_rig(plant)
    beta_on = commissioned is not None and commissioned.beta_identified
    if on_seconds:
        on_seconds(RIG_COMMISSIONING_S)
    fractal = _fractal_model() if fractal_every else None
    models = {"packaged": default_model(), "commissioned": commissioned}
    out = {"packaged": [], "commissioned": []}
    for c in cases:
        use = fractal is not None and (c.fault != "none" or plant % fractal_every == 0)
        res = run_case(c, fractal_model=fractal if use else None, models=models)
        for name, r in res.items():
            out[name].append(r)
        if on_seconds:
            on_seconds(c.duration)
    return plant, (note, beta_on), commissioned is not None, out


def _fractal_model():
    from eha.sim.scenario import DetectionSpec, detector_model

    return detector_model(DetectionSpec(method="fractal"))


def run_battery(plants: int = 50, hours: float = 10.0, jobs: int = 1, fractal_every: int = 5, progress=None,
                first_plant: int = 0):
    """Run the battery; returns ``(results per detector name, commissioning notes per rig)``.

    A rig's note is ``(accepted, text, bulk-modulus band identified)``.

    ``fractal_every``: the fractal DoF runs on every fault case and on the healthy cases of
    every n-th rig (0: never; it costs about as much as the simulation).
    ``progress(done, total)``: simulated seconds done and in total, at the start and after each
    commissioning and each case (a rig's job is minutes of simulation in the full battery).
    """
    cases = battery_cases(plants, hours, first_plant=first_plant)
    by_rig: dict[int, list] = {}
    for c in cases:
        by_rig.setdefault(c.plant, []).append(c)
    jobs_args = [(i, by_rig[i], fractal_every) for i in sorted(by_rig)]
    total = sum(_rig_seconds(by_rig[i]) for i in by_rig)
    done = 0.0

    def advance(seconds: float) -> None:
        nonlocal done
        done += seconds
        if progress:
            progress(done, total)

    advance(0.0)  # the total, before the first rig's minutes of work
    results = {"packaged": [], "commissioned": []}
    notes = {}

    def collect(plant, note, ok, out) -> None:
        notes[plant] = (ok, *note)
        for name, rs in out.items():
            results[name] += rs

    if jobs > 1:
        import multiprocessing as mp
        import queue

        ctx = mp.get_context("spawn")
        reports = ctx.Queue()  # at most one item per commissioning and case: bounded by the battery
        with ctx.Pool(jobs, initializer=_init_worker, initargs=(reports,)) as pool:
            it = pool.imap_unordered(_rig_job, jobs_args)
            pending = len(jobs_args)
            while pending:
                try:
                    collect(*it.next(timeout=0.5))  # wakes up to move the bar while the rigs run
                    pending -= 1
                except mp.TimeoutError:
                    pass
                while True:
                    try:
                        advance(reports.get_nowait())
                    except queue.Empty:
                        break
        if done < total:  # reports still in the queue's pipe when the last rig returned
            advance(total - done)
        reports.close()
    else:
        for a in jobs_args:
            collect(*_rig_job(a, on_seconds=advance))
    return results, notes


def report(results, notes, plants: int, hours: float, first_plant: int = 0) -> str:
    """The battery's markdown: commissioning, then the tables per detector."""
    refused = {p: n for p, (ok, n, _) in notes.items() if not ok}
    beta_off = sorted(p for p, (ok, _, beta_on) in notes.items() if ok and not beta_on)
    rigs = f"i = {first_plant}-{first_plant + plants - 1}, " if first_plant else ""
    lines = [f"Battery: {plants} truth rigs (`sample_truth(PLANT_SEED0 + i)`, {rigs}PLANT_SEED0 = {PLANT_SEED0}), "
             f"{hours:g} h healthy in total over the motion classes, every fault on {max(1, plants // 5)} rigs; "
             f"noise seeds from {NOISE_SEED0}, commissioning seeds from {COMMISSION_SEED0}.", "",
             f"Commissioning (self-calibration, `commission`): {plants - len(refused)} of {plants} rigs accepted."]
    for p, n in sorted(refused.items()):
        lines.append(f"* rig {p} refused: {n}")
    accepted = plants - len(refused)
    lines.append(f"* bulk-modulus band identified on {accepted - len(beta_off)} of the {accepted} accepted rigs; on "
                 "the others the healthy runs gave no well-excited bulk-modulus estimate, so their bulk-modulus "
                 "decision is off" + (f" (rigs {', '.join(map(str, beta_off))})" if beta_off else ""))
    for name, title in (("commissioned", "Flow balance, self-calibrated on each rig (`commission`)"),
                        ("packaged", "Flow balance as it stands (packaged design-model calibration)")):
        if results[name]:
            lines += ["", f"**{title}.**", "", tables(summarise(results[name]))]
        on = [r for r in results[name] if r.spec.plant not in beta_off and r.spec.fault == "beta"]
        if name == "commissioned" and on and beta_off:
            faults = summarise(on)["faults"]
            lines += ["", "Bulk-modulus changes on the rigs whose band was identified: " + "; ".join(
                f"{k.removeprefix('beta ')} Pa: {faults[k]['cases']} cases, "
                f"{_fmt(100 * faults[k]['detected'] if np.isfinite(faults[k]['detected']) else np.nan)} % detected"
                for k in faults) + "."]
    return "\n".join(lines)
