"""Fault-tolerant control with the live detector: arbiter vs the healthy FOPID alone (issue 5 figures).

In-process (``eha.sim.scenario``: plant, sensors, flow-balance detector, DoF_set
latch, controller; the same library code the services run).  Six dig-and-dump
cycles (108 s); internal leakage from 36 s.  Each case is run twice on the
same seed: with the fault-tolerant controller (the latch closes on the live
detector, then the arbiter blends the healthy and faulty FOPIDs) and with the
healthy FOPID alone.  Figures are over the same time span, from the latch to the
end, plus the healthy RMSE of the first two cycles (before the fault).

With ``--truth-rigs N`` the same comparison runs on the detection battery's truth
rigs 0 .. N-1 instead of the design model (``sample_truth(PLANT_SEED0 + i)`` at its
own load, clipped to the 367 kg the controller was tuned for), each with its flow
balance commissioned on the rig as the battery does (``commission_rig``): a plant
the controllers were not tuned on and a detector that learned the rig itself.

Usage: python tools/validate_ftc_live.py [--loads 163 367] [--seeds 0 1] (about 30 s)
       python tools/validate_ftc_live.py --truth-rigs 10 --seeds 0 1 (about 1 min)
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from eha.sim.scenario import ControllerSpec, DetectionSpec, FaultSpec, ScenarioSpec, run_scenario, segment_metrics

ONSET = 36.0


def case(load, seed, lpm, plant_seed=None, model_path=None):
    truth = {} if plant_seed is None else {"plant": "truth", "plant_seed": plant_seed}
    spec = ScenarioSpec(name="ftc-live", repeats=6, loads=(load,), seed=seed, faults=(FaultSpec(t=ONSET, value=lpm),),
                        detection=DetectionSpec(model_path=model_path), **truth)
    ftc = run_scenario(spec).runs[0]
    alone = run_scenario(spec.model_copy(update={"controller": ControllerSpec(kind="fopid")})).runs[0]
    t_latch = ftc.latch_t
    end = float(ftc.loop.t[-1])
    if not np.isfinite(t_latch):
        return None
    healthy = segment_metrics(ftc.loop, 0.0, ONSET)
    a, b = segment_metrics(alone.loop, t_latch, end), segment_metrics(ftc.loop, t_latch, end)
    return dict(latch=t_latch - ONSET, dof_set=float(ftc.loop.dof_set[-1]), rmse_h=healthy["rmse"],
                sse_h=healthy["sse"], sse_alone=a["sse"], sse_ftc=b["sse"], rmse_alone=a["rmse"], rmse_ftc=b["rmse"],
                u_alone=a["max_abs_u"], u_ftc=b["max_abs_u"], sat=b["saturated_fraction"],
                jerk_alone=a["jerk_rms"], jerk_ftc=b["jerk_rms"], over_alone=a["overshoot"], over_ftc=b["overshoot"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loads", nargs="+", type=float, default=[163.0, 367.0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--truth-rigs", type=int, default=0, help="battery truth rigs 0 .. N-1 instead of the design model")
    args = ap.parse_args(argv)
    if args.truth_rigs:
        return truth_rigs(args.truth_rigs, args.seeds)
    print("| load kg | leak L/min | seed | latch after onset s | DoF_set | SSE healthy ctrl / FTC mm/s | SSE reduction "
          "| SSE healthy rig mm/s | RMSE healthy ctrl / FTC m/s | RMSE FTC / healthy-rig RMSE | max|u| alone / FTC V | saturated | "
          "jerk RMS alone / FTC m/s^3 | overshoot alone / FTC mm/s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for load in args.loads:
        for lpm in (7.0, 3.2, 1.5):
            for seed in args.seeds:
                r = case(load, seed, lpm)
                if r is None:
                    print(f"| {load:g} | {lpm:g} | {seed} | never | | | | | | | | | | |")
                    continue
                red = 1.0 - r["sse_ftc"] / r["sse_alone"]
                print(f"| {load:g} | {lpm:g} | {seed} | {r['latch']:.1f} | {r['dof_set']:.3f} | "
                      f"{1e3 * r['sse_alone']:.2f} / {1e3 * r['sse_ftc']:.2f} | {100 * red:.0f} % | {1e3 * r['sse_h']:.2f} | "
                      f"{r['rmse_alone']:.4f} / {r['rmse_ftc']:.4f} | {r['rmse_ftc'] / r['rmse_h']:.2f} | "
                      f"{r['u_alone']:.2f} / {r['u_ftc']:.2f} | {100 * r['sat']:.1f} % | "
                      f"{r['jerk_alone']:.3f} / {r['jerk_ftc']:.3f} | {1e3 * r['over_alone']:.1f} / {1e3 * r['over_ftc']:.1f} |")
    return 0


def truth_rigs(n: int, seeds: list[int]) -> int:
    import tempfile
    from pathlib import Path

    from eha.detection.battery import PLANT_SEED0, commission_rig
    from eha.plant.truth import sample_truth

    print("| rig | load kg | leak L/min | seed | latch after onset s | DoF_set | SSE healthy ctrl / FTC mm/s "
          "| SSE reduction | RMSE healthy ctrl / FTC m/s | RMSE FTC / healthy-rig RMSE | max|u| alone / FTC V |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    reductions = []
    with tempfile.TemporaryDirectory() as tmp:
        for rig in range(n):
            model, note = commission_rig(rig)
            load = min(367.0, sample_truth(PLANT_SEED0 + rig).plant.m_load)
            if model is None:
                print(f"| {rig} | {load:.0f} | | | refused at commissioning: {note} | | | | | | |")
                continue
            path = Path(tmp) / f"rig{rig}.json"
            path.write_text(model.model_dump_json())
            for lpm in (7.0, 3.2):
                for seed in seeds:
                    r = case(load, seed, lpm, plant_seed=PLANT_SEED0 + rig, model_path=str(path))
                    if r is None:
                        print(f"| {rig} | {load:.0f} | {lpm:g} | {seed} | never | | | | | | |", flush=True)
                        continue
                    red = 1.0 - r["sse_ftc"] / r["sse_alone"]
                    reductions.append((lpm, red, r["rmse_ftc"] / r["rmse_h"]))
                    print(f"| {rig} | {load:.0f} | {lpm:g} | {seed} | {r['latch']:.1f} | {r['dof_set']:.3f} "
                          f"| {1e3 * r['sse_alone']:.2f} / {1e3 * r['sse_ftc']:.2f} | {100 * red:.0f} % "
                          f"| {r['rmse_alone']:.4f} / {r['rmse_ftc']:.4f} | {r['rmse_ftc'] / r['rmse_h']:.2f} "
                          f"| {r['u_alone']:.2f} / {r['u_ftc']:.2f} |", flush=True)
    for lpm in (7.0, 3.2):
        red = np.array([x for v, x, _ in reductions if v == lpm])
        ratio = np.array([q for v, _, q in reductions if v == lpm])
        if red.size:
            print(f"{lpm:g} L/min: latched in {red.size} runs; steady-state error reduction after the latch median "
                  f"{100 * np.median(red):.0f} % (range {100 * red.min():.0f} to {100 * red.max():.0f} %), "
                  f"worse than the healthy controller alone in {int(np.sum(red < 0))}; RMSE after the latch "
                  f"{ratio.min():.2f}-{ratio.max():.2f}x the healthy rig's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
