"""Validate the Degree of Fault on the plant simulator (thesis chapter 4 experiments).

Calibration and validation use disjoint noise seeds:

* calibration: healthy runs at loads 0 / 163 / 367 kg, seeds ``--cal-seeds``
  (default 0 1 2), ``--cal-duration`` s each; for ``C_DoF`` a stated
  reference fault (7 L/min at 3 MPa from t = 0 at 163 and 367 kg, seed 3)
  mapped to DoF 0.8 (thesis 5.4.3).  If that fault does not raise all three
  components the calibration is healthy-only (``C_DoF = 1``, all directions
  "above") and the script says so.
* validation (seeds from 10): healthy runs at the three loads totalling
  ``--healthy-hours`` h; the thesis experiment (210 s healthy, then the
  fault for 390 s) at 163 and 367 kg for leakage 1.2 / 1.5 / 3.2 / 7 L/min
  and bulk modulus 344.5 / 1033.5 / 1378 MPa (healthy 689 MPa).

The reference is the repeated dig-and-dump profile under the eq-34 PID
(reference mode); the monitored signal comes from the measured traces
(``eha.detection.signals``).  Prints Markdown tables (the figures of
``docs/fault_detection.md``).

Usage::

    python tools/validate_detection.py                 # P_B, jerk and P_A
    python tools/validate_detection.py --signal p_b --healthy-hours 0.25
    python tools/validate_detection.py --effect        # per-load effect size of 7 L/min
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from eha.detection.dof import INDICATOR_NAMES, degree_of_fault_trajectory
from eha.detection.simrig import LOADS, calibrate_simulated, scenario_signal
from eha.plant import SensorConfig

DT = 1e-3
ONSET, FAULT_S = 210.0, 390.0
LEAKS = (1.2, 1.5, 3.2, 7.0)
BULK = (344.5e6, 1033.5e6, 1378e6)


def experiment(model, load, seed, fault, sensors=None):
    """Thesis experiment: healthy to ONSET, then ``fault`` = (kind, value)."""
    faults = [(ONSET, *fault)] if fault else []
    x = scenario_signal(model.signal, load, seed, ONSET + FAULT_S, faults, sensors=sensors)
    tr = degree_of_fault_trajectory(x, DT, model)
    post = tr.t > ONSET
    det = tr.dof > 0
    hit = post & det
    return {
        "pre_fp": float(det[~post].mean()),
        "detect": float(det[post].mean()),
        "first": float(tr.t[hit][0] - ONSET) if hit.any() else float("nan"),
        "dof": float(np.median(tr.dof[post])),
        "comp": np.median(tr.components[post], axis=0),
        # Indicators of the windows wholly inside the fault period.
        "ind": np.nanmedian(tr.indicators[tr.t > ONSET + 31.3], axis=0),
    }


def healthy_check(model, hours, seed0=100, duration=600.0, sensors=None):
    """False detections over ``hours`` of healthy operation (loads cycled)."""
    n = max(1, int(round(hours * 3600 / duration)))
    points = detected = 0
    for i in range(n):
        x = scenario_signal(model.signal, LOADS[i % 3], seed0 + i, duration, sensors=sensors)
        tr = degree_of_fault_trajectory(x, DT, model)
        points += int(tr.ready.sum())
        detected += int((tr.dof > 0).sum())
    return n * duration / 3600, points, detected


CASES = ([("healthy", None)] + [(f"leak {q:g} L/min", ("leakage_lpm", q)) for q in LEAKS]
         + [(f"beta {b / 1e6:g} MPa", ("bulk_modulus", b)) for b in BULK])


def _orderings(rows):
    """Which orderings of Tables 4.1 / 4.3 and of the severity claim reproduce."""
    d = {label: (r["ind"][0], r["ind"][3], r["dof"]) for label, r in rows.items()}
    h = d["healthy"]
    leak = [d[f"leak {q:g} L/min"] for q in LEAKS]
    beta = [d["beta 344.5 MPa"], h, d["beta 1033.5 MPa"], d["beta 1378 MPa"]]
    mono = lambda v: all(a < b for a, b in zip(v, v[1:]))  # noqa: E731
    return {
        "Table 4.1: leak raises D_s and D_l more than a bulk-modulus change":
            all(leak[-1][k] - h[k] > max(abs(b[k] - h[k]) for b in beta) for k in (0, 1)),
        "Table 4.1/4.3: D_l > D_s": all(v[1] > v[0] for v in d.values()),
        "Table 4.3: D_s and D_l increase with beta 344.5 < 689 < 1033.5 < 1378":
            mono([b[0] for b in beta]) and mono([b[1] for b in beta]),
        "severity: mean D_s increases 1.2 < 1.5 < 3.2 < 7 L/min": mono([v[0] for v in leak]),
        "severity: median DoF increases 1.2 < 1.5 < 3.2 < 7 L/min": mono([v[2] for v in leak]),
    }


def effect_sizes(model, seeds=(30, 31), duration=400.0):
    """Per-load shift of the window indicators at 7 L/min, in healthy window sd."""
    print(f"\nEffect of 7 L/min on the {model.signal} indicators (same load, seeds {seeds}, {duration:g} s, "
          "fault from t = 0):\n")
    print("| load kg | indicator | healthy mean (sd) | 7 L/min mean | d' | faulty windows > healthy max |")
    print("|---|---|---|---|---|---|")
    for load in (163.0, 367.0):
        ind = {}
        for case, faults in (("h", []), ("f", [(0.0, "leakage_lpm", 7.0)])):
            rows = []
            for s in seeds:
                tr = degree_of_fault_trajectory(scenario_signal(model.signal, load, s, duration, faults), DT, model)
                rows.append(tr.indicators[tr.ready])
            ind[case] = np.concatenate(rows)
        for name in ("mean_sigma", "mean_l", "amax_4"):
            j = INDICATOR_NAMES.index(name)
            h, f = ind["h"][:, j], ind["f"][:, j]
            print(f"| {load:g} | {name} | {h.mean():.4f} ({h.std():.4f}) | {f.mean():.4f} "
                  f"| {(f.mean() - h.mean()) / h.std():.2f} | {(f > h.max()).mean():.3f} |")


def isolation_check(seeds=(10, 11), duration=300.0):
    """Operating-mode isolation (section 4.2.2, jerk levels 1 and 4) on the simulator."""
    from eha.detection.isolation import isolate_operating, operating_reference

    print(f"\nOperating-mode isolation (jerk, db4 levels 1 / 4, reference: healthy seeds 0-2, {duration:g} s; "
          f"faults from t = 0, seeds {seeds}): type (confidence) [evidence leak / bulk]\n")
    print("| load kg | case | result per seed |\n|---|---|---|")
    cases = [("healthy", [])] + [(f"leak {v:g} L/min", [(0.0, "leakage_lpm", v)]) for v in (3.2, 7.0)] + \
            [(f"bulk modulus {v / 1e6:g} MPa", [(0.0, "bulk_modulus", v)]) for v in (344.5e6, 1378e6)]
    for load in (163.0, 367.0):
        ref = operating_reference([scenario_signal("jerk", load, s, duration) for s in (0, 1, 2)])
        for label, faults in cases:
            res = [isolate_operating(scenario_signal("jerk", load, s, duration, faults), ref) for s in seeds]
            cells = "; ".join(f"{r.fault_type} ({r.confidence:.2f}) [{r.evidence['internal_leakage']:.2f} / "
                              f"{r.evidence['bulk_modulus']:.2f}]" for r in res)
            print(f"| {load:g} | {label} | {cells} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--signal", nargs="+", default=["p_b", "jerk", "p_a"])
    ap.add_argument("--cal-seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--cal-duration", type=float, default=300.0)
    ap.add_argument("--healthy-hours", type=float, default=1.0)
    ap.add_argument("--val-seeds", nargs="+", type=int, default=[10, 11])
    ap.add_argument("--effect", action="store_true",
                    help="only the per-load effect size of 7 L/min with the packaged calibration")
    ap.add_argument("--ideal-sensors", action="store_true",
                    help="sensitivity check: 16-bit ADC, no pressure noise (not the identified chain)")
    ap.add_argument("--isolation", action="store_true", help="only the operating-mode isolation table")
    args = ap.parse_args(argv)
    if args.isolation:
        isolation_check()
        return
    if args.effect:
        from importlib.resources import files

        from eha.detection.dof import DegreeOfFault

        effect_sizes(DegreeOfFault.model_validate_json(
            files("eha.detection").joinpath("data/sim_rig_calibration.json").read_text()))
        return
    sensors = SensorConfig(adc="ADS1115", white_std=0.0, pink_std=0.0) if args.ideal_sensors else None
    for signal in args.signal:
        t0 = time.perf_counter()
        model, how = calibrate_simulated(signal, args.cal_seeds, args.cal_duration, sensors=sensors)
        print(f"\n### signal {signal}{' (ideal sensors)' if sensors else ''}: calibration {how}\n")
        print("| measure | direction | M | A | V |\n|---|---|---|---|---|")
        for name, m in (("D_sigma", model.sigma), ("D_l", model.length), ("d_4", model.d4)):
            print(f"| {name} | {m.direction} | {m.mean:.4g} | {m.amax:.4g} | {m.var:.4g} |")
        print(f"\nC_DoF = {model.c_dof:.4g}")
        h, pts, det = healthy_check(model, args.healthy_hours, sensors=sensors)
        print(f"\nhealthy validation (seeds 100+, loads 0/163/367 kg cycled): {h:.2f} h, "
              f"{pts} ready points, {det} with DoF > 0\n")
        print(f"Experiments, mean over seeds {args.val_seeds}; indicators are medians over the "
              "windows inside the fault period.\n")
        print("| load kg | case | false before onset | detected over fault | first s | median DoF "
              "| DoF_s / DoF_l / DoF_4 | mean D_s | mean D_l | amax d4 | var d4 |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for load in (163.0, 367.0):
            rows = {}
            for label, fault in CASES:
                rs = [experiment(model, load, s, fault, sensors) for s in args.val_seeds]
                r = {k: (np.nanmean([x[k] for x in rs], axis=0) if not all(np.isnan(x[k]).all() for x in rs) else np.nan)
                     if k in ("first",) else np.mean([x[k] for x in rs], axis=0) for k in rs[0]}
                rows[label] = r
                ind = dict(zip(INDICATOR_NAMES, r["ind"]))
                c = r["comp"]
                print(f"| {load:g} | {label} | {r['pre_fp']:.3f} | {r['detect']:.3f} | {r['first']:.1f} "
                      f"| {r['dof']:.3g} | {c[0]:.3g} / {c[1]:.3g} / {c[2]:.3g} | {ind['mean_sigma']:.4f} "
                      f"| {ind['mean_l']:.4f} | {ind['amax_4']:.4g} | {ind['var_4']:.4g} |")
            print()
            for claim, ok in _orderings(rows).items():
                print(f"- {load:g} kg, {claim}: {'reproduces' if ok else 'does not reproduce'}")
            print()
        print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
