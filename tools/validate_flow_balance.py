"""Issue-4 figures of the flow-balance leak detector on the simulator.

The thesis experiments (section 4.3) on ``eha.sim.run_closed_loop``: repeated
dig-and-dump under the eq-34 PID, measured signals through the identified
sensor chain (ADS1015 codes, white + pink pressure noise, 0.03 mm encoder).
Calibration: the packaged one (healthy runs at 0/163/367 kg, seeds 0-2,
``tools/calibration/make_flow_calibration.py``); everything below is on other
seeds.

* healthy: ``--healthy-hours`` of 600 s runs, seeds 100.., loads cycled;
* thesis experiment: healthy for 210 s, then the fault for 390 s, at 163 and
  367 kg, seeds 10 and 11, for leakage 1.2 / 1.5 / 3.2 / 7 L/min and bulk
  modulus 344.5 / 1033.5 / 1378 MPa (healthy 689 MPa);
* ``--mismatch``: the detector's plate data off by the stated amount (the lab
  calibrates with the same wrong data), 1.2 and 7 L/min at 163 kg.

Usage: ``python tools/validate_flow_balance.py [--healthy-hours 1] [--mismatch] [--loads 163 367]``
(about 1 min).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from eha.detection.flow_balance import (FlowBalanceSettings, FlowDecision, calibrate_flow_balance, default_model,
                                        flow_blocks, flow_estimates)
from eha.detection.simrig import LOADS, flow_record, simulate
from eha.plant import PlantParams

DT = 1e-3
ONSET, FAULT_S = 210.0, 390.0
CASES = [("leakage", "leakage_lpm", v) for v in (1.2, 1.5, 3.2, 7.0)] + \
        [("bulk modulus", "bulk_modulus", v) for v in (344.5e6, 1033.5e6, 1378e6)]


def run(model, load, seed, duration, faults=()):
    rec = flow_record(simulate(load, seed, duration, faults))
    return FlowDecision(model).run(flow_estimates(flow_blocks(**rec, dt=DT, settings=model.settings),
                                                  model.settings))


def healthy(model, hours):
    n = max(1, int(round(hours * 3600 / 600)))
    ready = det = 0
    worst = 0.0
    for i in range(n):
        d = run(model, LOADS[i % 3], 100 + i, 600.0)
        ready += sum(x.ready for x in d)
        det += sum(x.detected for x in d)
        worst = max(worst, max(abs(x.leak_lpm) for x in d if x.ready))
    print(f"healthy: {n} x 600 s (seeds 100-{99 + n}, loads cycled 0/163/367 kg): "
          f"{det} detections of {ready} ready decisions; largest |leak estimate| {worst:.3f} L/min "
          f"(threshold {model.threshold_lpm:.3f})")
    return det


def experiment(model, loads=(163.0, 367.0)):
    print(f"\nthesis experiment: healthy {ONSET:g} s, then the fault for {FAULT_S:g} s; seeds 10, 11 "
          "(medians over the fault window, mean of the seeds)\n")
    print("| load kg | fault | detected (right type) | first detection s | leak estimate L/min | DoF | "
          "bulk modulus MPa | false before onset |")
    print("|---|---|---|---|---|---|---|---|")
    for load in loads:
        for label, kind, value in CASES:
            right = "internal_leakage" if kind == "leakage_lpm" else "bulk_modulus"
            share, first, leak, dof, beta, before = [], [], [], [], [], 0
            for seed in (10, 11):
                d = run(model, load, seed, ONSET + FAULT_S, [(ONSET, kind, value)])
                win = [x for x in d if x.t > ONSET and x.ready]
                before += sum(x.detected for x in d if x.t <= ONSET)
                share.append(np.mean([x.detected and x.fault_type == right for x in win]))
                hit = [x.t - ONSET for x in win if x.detected and x.fault_type == right]
                first.append(hit[0] if hit else np.nan)
                leak.append(np.median([x.leak_lpm for x in win]))
                dof.append(np.median([x.dof for x in win]))
                beta.append(np.nanmedian([x.beta for x in win]) / 1e6)
            name = f"{label} {value:g} L/min" if kind == "leakage_lpm" else f"{label} {value / 1e6:g} MPa"
            print(f"| {load:g} | {name} | {100 * np.mean(share):.1f} % | {np.nanmax(first):.1f} | "
                  f"{np.mean(leak):.3f} | {np.mean(dof):.3f} | {np.mean(beta):.0f} | {before} |")


def mismatch():
    print("\nplate data off (calibrated with the same wrong data, healthy seeds 0-1 at 0/163/367 kg, 300 s; "
          "validated at 163 kg, seed 20: healthy 300 s, leak from t = 0 over 200 s)\n")
    print("| plate data | fitted pump gain | threshold L/min | healthy detections | 1.2 L/min estimate | 7 L/min estimate |")
    print("|---|---|---|---|---|---|")
    plant = PlantParams()
    calib = [flow_record(simulate(load, s, 300.0)) for load in LOADS for s in (0, 1)]
    val_h = flow_record(simulate(163.0, 20, 300.0))
    val_f = {lpm: flow_record(simulate(163.0, 20, 200.0, [(0.0, "leakage_lpm", lpm)])) for lpm in (1.2, 7.0)}
    for name, change in [("exact", {}), ("K_m -5 %", {"K_m": 0.95 * plant.K_m}), ("K_m +5 %", {"K_m": 1.05 * plant.K_m}),
                         ("V_d -2 %", {"V_d": 0.98 * plant.V_d}), ("A_a +2 %", {"A_a": 1.02 * plant.A_a}),
                         ("tau_m +30 %", {"tau_m": 1.3 * plant.tau_m}), ("V_oa, V_ob +30 %", {"V_oa": 1.3 * plant.V_oa,
                                                                                               "V_ob": 1.3 * plant.V_ob})]:
        st = st0 = FlowBalanceSettings.from_plant(plant, **change)
        m = calibrate_flow_balance(calib, DT, st)
        dec, st = FlowDecision(m), m.settings  # with the fitted pump gain
        fa = sum(x.detected for x in dec.run(flow_estimates(flow_blocks(**val_h, dt=DT, settings=st), st)))
        est = {}
        for lpm, rec in val_f.items():
            d = [x for x in dec.run(flow_estimates(flow_blocks(**rec, dt=DT, settings=st), st)) if x.ready]
            est[lpm] = (np.median([x.leak_lpm for x in d]), np.mean([x.detected for x in d]))
        print(f"| {name} | x{m.settings.K_m / st0.K_m:.4f} | {m.threshold_lpm:.3f} | {fa} | {est[1.2][0]:.2f} (detected {100 * est[1.2][1]:.0f} %) | "
              f"{est[7.0][0]:.2f} (detected {100 * est[7.0][1]:.0f} %) |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--healthy-hours", type=float, default=1.0)
    ap.add_argument("--mismatch", action="store_true", help="also the plate-data sensitivity table")
    ap.add_argument("--loads", nargs="+", type=float, default=[163.0, 367.0],
                    help="loads of the thesis experiment, kg (the thesis: 163 and 367)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    model = default_model()
    print(f"calibration: {model.source}\nthreshold {model.threshold_lpm:.3f} L/min, bulk-modulus band "
          f"{model.beta_band[0] / 1e6:.0f}-{model.beta_band[1] / 1e6:.0f} MPa\n")
    healthy(model, args.healthy_hours)
    experiment(model, args.loads)
    if args.mismatch:
        mismatch()
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
