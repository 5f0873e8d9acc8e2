"""Control validation: PID vs FOPID, hysteresis, fault-tolerant pair (docs/control.md, section 6).

Pre-generated reference mode at 1 kHz with the sensor noise of section 5.3
(the default :class:`eha.plant.SensorConfig`), in-process
(:func:`eha.sim.scenario.run_scenario`).  Prints Markdown tables.

    python tools/validate_control.py            # all tables, about 10 s
    python tools/validate_control.py --seed 3
    python tools/validate_control.py --bench     # loop speed per controller kind only
    python tools/validate_control.py --dom       # faulty preset: derivative on error vs measurement only
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from eha.control.fopid import FOPID
from eha.control.gains import preset
from eha.control.profiles import dig_and_dump
from eha.plant import PlantParams
from eha.sim import FaultEvent, FaultTolerantPair, run_closed_loop
from eha.sim.scenario import ControllerSpec, DetectionSpec, ScenarioSpec, named_scenario, run_scenario

LOADS = (0.0, 163.0, 367.0)
THESIS_54 = {"dig-and-dump": (0.0114, 0.0114, 0.0117), "dig-and-dump-0.07": (0.0173, 0.0173, 0.0176)}
OFF = DetectionSpec(enabled=False)


def healthy_tables(seed: int) -> None:
    print("### Healthy loop, four pulses (RMSE of v_est m/s / max |u| V / jerk RMS true, encoder m/s^3)\n")
    print("| profile | controller | 0 kg | 163 kg | 367 kg | thesis Table 5.4 (FOPID, experiment) |")
    print("|---|---|---|---|---|---|")
    for prof in ("dig-and-dump", "dig-and-dump-0.07"):
        for kind in ("pid", "fopid"):
            spec = ScenarioSpec(profile=prof, loads=LOADS, controller=ControllerSpec(kind=kind), seed=seed,
                                detection=OFF)
            cells = []
            for r in run_scenario(spec).runs:
                w = r.metrics["whole"]
                cells.append(f"{w['rmse']:.4f} / {w['max_abs_u']:.2f} / {w['jerk_rms']:.3f}, {w['jerk_rms_meas']:.3f}")
            print(f"| {prof} | {kind} | " + " | ".join(cells) + " | " + " / ".join(map(str, THESIS_54[prof])) + " |")
    print("\nThesis simulation (Fig 5.4, FOPID, 0.05 m/s): RMSE 0.0132 m/s, max |u| 4 V, jerk RMS 0.0836 m/s^3.\n")


def hysteresis_table(seed: int, n_seeds: int = 5) -> None:
    seeds = list(range(seed, seed + n_seeds))
    print(f"### Valve hysteresis, healthy FOPID, four pulses 0.05 m/s, seeds {seeds[0]}..{seeds[-1]}\n")
    print("Per run: the largest and the mean spike over its solenoid changes; mean +- sd over the seeds.\n")
    print("| load | Omega | solenoid changes | largest spike m/s | mean spike m/s | RMSE m/s |")
    print("|---|---|---|---|---|---|")
    res = {}
    for name in ("hysteresis-0", "hysteresis-0.2"):
        rows = {}
        for sd in seeds:
            spec = named_scenario(name).model_copy(update={"seed": sd})
            for r in run_scenario(spec).runs:
                s = r.metrics["switch_spikes"]
                rows.setdefault(r.load, []).append((s["n"], s["max"], s["mean"], r.metrics["whole"]["rmse"]))
        for load, vals in rows.items():
            v = np.array(vals)
            res[(name, load)] = v
            cell = [f"{v[:, i].mean():.4f} +- {v[:, i].std(ddof=1):.4f}" for i in (1, 2, 3)]
            print(f"| {load:g} kg | {named_scenario(name).omega / 1e6:g} MPa | {v[:, 0].mean():.0f} | "
                  + " | ".join(cell) + " |")
    for load in (163.0, 367.0):
        a, b = res[("hysteresis-0", load)], res[("hysteresis-0.2", load)]
        print(f"\n{load:g} kg: largest spike {100 * (b[:, 1].mean() / a[:, 1].mean() - 1):+.0f} %, "
              f"mean spike {100 * (b[:, 2].mean() / a[:, 2].mean() - 1):+.0f} % with 0.2 MPa (thesis: -25 %)")
    print()


def ftc_table(seed: int) -> None:
    print("### Fault-tolerant pair: leak from 36 s, DoF_set fixed from 72 s, 367 kg\n")
    print("Windows: healthy [0, 36) s, fault with U_H [36, 72) s, after the switch [72, 108) s "
          "(same reference cycles). `alone` = healthy FOPID throughout.\n")
    print("| leak | DoF_set (w_F) | controller | RMSE after | steady-state error after | overshoot after | "
          "jerk RMS after | u RMS after | max abs u after | sat. after |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    summary = []
    for name in ("ftc-leak-7", "ftc-leak-3.2", "ftc-leak-1.5"):
        base = named_scenario(name).model_copy(update={"seed": seed, "detection": OFF})
        runs = {}
        for label, ctrl in (("alone", ControllerSpec(kind="fopid")), ("arbiter", ControllerSpec(kind="ftc"))):
            runs[label] = run_scenario(base.model_copy(update={"controller": ctrl})).runs[0]
        for label, r in runs.items():
            seg = r.metrics["segments"]
            a = seg[-1]
            w_f = float(r.loop.w_f[-1])
            print(f"| {base.faults[0].value:g} L/min | {base.dof_set:g} ({w_f:.3f}) | {label} | {a['rmse']:.4f} | "
                  f"{a['sse']:.4f} | {a['overshoot']:.4f} | {a['jerk_rms']:.3f} | {a['u_rms']:.2f} | "
                  f"{a['max_abs_u']:.2f} | {a['saturated_fraction']:.4f} |")
        h, fa, after = (runs["arbiter"].metrics["segments"][i] for i in range(3))
        alone_after = runs["alone"].metrics["segments"][2]
        summary.append((base.faults[0].value, h, fa, after, alone_after))
    print("\n| leak | healthy RMSE / sse [0,36) | U_H with fault RMSE / sse [36,72) | sse reduction vs alone "
          "| RMSE after / healthy RMSE |")
    print("|---|---|---|---|---|")
    for q, h, fa, after, alone in summary:
        print(f"| {q:g} L/min | {h['rmse']:.4f} / {h['sse']:.4f} | {fa['rmse']:.4f} / {fa['sse']:.4f} | "
              f"{100 * (1 - after['sse'] / alone['sse']):.0f} % | {after['rmse'] / h['rmse']:.2f} |")
    print()


def settled_ftc_table(seed: int) -> None:
    print("### Settled pulses: four 4 s pulses of 0.05 m/s (2 s rests, 26 s), leak from t = 0, 367 kg\n")
    print("Steady-state error over each pulse's last 1 s (the healthy loop has settled there).\n")
    print("| leak | DoF_set (w_F) | controller | RMSE | sse | overshoot | jerk RMS | u RMS |")
    print("|---|---|---|---|---|---|---|---|")
    from eha.control.arbiter import FuzzyArbiter
    from eha.sim.scenario import segment_metrics

    prof = dig_and_dump(pulse_s=4.0)
    for leak, dof in ((0.0, 0.0), (7.0, 0.8), (3.2, 0.15), (1.5, 0.07)):
        faults = [FaultEvent(0.0, "leakage_lpm", leak)] if leak else []
        sse = {}
        for label, ctrl in (("alone", FOPID(preset("healthy"), 1000.0)),
                            ("arbiter", FaultTolerantPair(FOPID(preset("healthy"), 1000.0),
                                                          FOPID(preset("faulty"), 1000.0)))):
            if leak == 0.0 and label == "arbiter":
                continue
            r = run_closed_loop(prof, PlantParams(m_load=367.0), controller=ctrl, faults=faults, seed=seed,
                                dof_set=dof)
            m = segment_metrics(r, 0.0, prof.duration, settle_tail_s=1.0)
            sse[label] = m["sse"]
            w_f = float(FuzzyArbiter().weights(dof)[1]) if label == "arbiter" else 0.0
            print(f"| {leak:g} L/min | {dof:g} ({w_f:.3f}) | {label} | {m['rmse']:.4f} | {m['sse']:.4f} | "
                  f"{m['overshoot']:.4f} | {m['jerk_rms']:.3f} | {m['u_rms']:.2f} |")
        if len(sse) == 2:
            print(f"| | | sse reduction | {100 * (1 - sse['arbiter'] / sse['alone']):.0f} % | | | | |")
    print()


def latch_bump(seed: int) -> None:
    print("### Latch switch (7 L/min from 36 s, DoF_set 0 -> 0.8 at 72 s, 367 kg): |U(72 s) - U(72 s - 1 ms)|\n")
    ref = np.tile(dig_and_dump().sample(1000.0)[1], 6)
    dof = np.where(np.arange(ref.size) >= 72000, 0.8, 0.0)
    for tracking in (True, False):
        pair = FaultTolerantPair(FOPID(preset("healthy"), 1000.0), FOPID(preset("faulty"), 1000.0), tracking=tracking)
        r = run_closed_loop(ref, PlantParams(m_load=367.0), controller=pair, seed=seed, dof_set=dof,
                            faults=[FaultEvent(36.0, "leakage_lpm", 7.0)])
        print(f"- tracking {tracking}: jump {abs(r.u[72000] - r.u[71999]):.4f} V "
              f"(U_H {r.u_h[71999]:.3f} V, U_F {r.u_f[71999]:.3f} V just before)")
    print()


def faulty_saturation(seed: int) -> None:
    print("### Faulty preset (Table 5.6) alone at 1 kHz, four pulses 0.05 m/s, 367 kg, 7 L/min\n")
    print("| band [rad/s] | Kd wh^mu V/(m/s) | RMSE | max abs u | saturated fraction | ripple p-p |")
    print("|---|---|---|---|---|---|")
    for band in ((0.01, 100.0), (0.01, 30.0), (0.01, 10.0)):
        c = FOPID(preset("faulty"), 1000.0, band=band)
        r = run_closed_loop(dig_and_dump(), PlantParams(m_load=367.0), controller=c, seed=seed,
                            faults=[FaultEvent(0.0, "leakage_lpm", 7.0)])
        m = r.metrics
        print(f"| {band} | {4.0 * band[1] ** 0.9:.0f} | {m['rmse_est']:.4f} | {m['max_abs_u']:.2f} | "
              f"{m['saturated_fraction']:.4f} | {m['ripple_pp']:.4f} |")
    print()


def derivative_on_measurement(seed: int, n_seeds: int = 5) -> None:
    """Faulty FOPID: derivative on the error (c = 1) vs on the measurement (c = 0).

    Same kernels, plant, noise and seed; only the setpoint weight of the
    derivative (``FOPID(derivative_weight=...)``) differs.  Alone (as the
    pair at DoF_set >= 0.8, w_F = 1, with tracking: identical samples) and as
    the faulty branch of the pair at DoF_set 0.15 (w_F = 0.5).
    """
    from eha.sim.scenario import segment_metrics

    seeds = list(range(seed, seed + n_seeds))
    print("### Faulty preset: derivative on the error (c = 1) vs on the measurement (c = 0), four pulses 0.05 m/s\n")
    print(f"Seed {seed}; the last two columns are mean +- sd over seeds {seeds[0]}..{seeds[-1]}.\n")
    print("| leak | load | controller | c | RMSE | saturated fraction | max abs u | jerk RMS true | "
          "jerk RMS encoder | overshoot | sse | RMSE (seeds) | saturated (seeds) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    prof = dig_and_dump()
    for leak in (7.0, 0.0):
        faults = [FaultEvent(0.0, "leakage_lpm", leak)] if leak else []
        for load in LOADS:
            for label, dof in (("faulty alone", None), ("FTC DoF_set 0.15", 0.15)):
                for c in (1.0, 0.0):
                    runs = []
                    for sd in seeds:
                        f = FOPID(preset("faulty"), 1000.0, derivative_weight=c)
                        ctrl = f if dof is None else FaultTolerantPair(FOPID(preset("healthy"), 1000.0), f)
                        runs.append(run_closed_loop(prof, PlantParams(m_load=load), controller=ctrl, seed=sd,
                                                    faults=faults, dof_set=0.0 if dof is None else dof))
                    r = runs[0]
                    m = segment_metrics(r, 0.0, prof.duration)
                    rm = np.array([x.rmse for x in runs])
                    sat = np.array([x.metrics["saturated_fraction"] for x in runs])
                    print(f"| {leak:g} L/min | {load:g} kg | {label} | {c:g} | {m['rmse']:.4f} | "
                          f"{r.metrics['saturated_fraction']:.4f} | {r.metrics['max_abs_u']:.2f} | "
                          f"{m['jerk_rms']:.3f} | {m['jerk_rms_meas']:.3f} | {m['overshoot']:.4f} | "
                          f"{m['sse']:.4f} | {rm.mean():.4f} +- {rm.std(ddof=1):.4f} | "
                          f"{sat.mean():.4f} +- {sat.std(ddof=1):.4f} |")
    print()


def speed(repeats: int = 3) -> None:
    """Fast-loop speed per controller kind (best of 5 per repeat, 18 s four-pulse profile, 367 kg)."""
    plant, prof = PlantParams(m_load=367.0), dig_and_dump()
    make = {"pid": lambda: None, "fopid": lambda: FOPID(preset("healthy"), 1000.0),
            "ftc": lambda: FaultTolerantPair(FOPID(preset("healthy"), 1000.0), FOPID(preset("faulty"), 1000.0))}

    def once(ctrl):
        t0 = time.perf_counter()
        run_closed_loop(prof, plant, controller=ctrl, dof_set=0.15)
        return time.perf_counter() - t0

    for kind in make:  # compile / load the cached kernels
        once(make[kind]())
    print("### Fast-loop speed (x real time; ratio to the PID loop of the same repeat)\n")
    for _ in range(repeats):
        row = [(kind, prof.duration / min(once(make[kind]()) for _ in range(5))) for kind in make]
        print("- " + ", ".join(f"{k} {x:.0f}x ({x / row[0][1]:.2f})" for k, x in row))
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bench", action="store_true", help="only the loop speed per controller kind")
    ap.add_argument("--dom", action="store_true", help="only the derivative on error vs on measurement table")
    args = ap.parse_args(argv)
    if args.bench:
        speed()
        return 0
    if args.dom:
        derivative_on_measurement(args.seed)
        return 0
    healthy_tables(args.seed)
    hysteresis_table(args.seed)
    ftc_table(args.seed)
    settled_ftc_table(args.seed)
    latch_bump(args.seed)
    faulty_saturation(args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
