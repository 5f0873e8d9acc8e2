"""Fault-tolerant control with the live detector: arbiter vs the healthy FOPID alone (issue 5 figures).

In-process (``eha.sim.scenario``: plant, sensors, flow-balance detector, DoF_set
latch, controller; the same library code the services run).  Six dig-and-dump
cycles (108 s); internal leakage from 36 s.  Each case is run twice on the
same seed: with the fault-tolerant controller (the latch closes on the live
detector, then the arbiter blends the healthy and faulty FOPIDs) and with the
healthy FOPID alone.  Figures are over the same time span, from the latch to the
end, plus the healthy RMSE of the first two cycles (before the fault).

Usage: python tools/validate_ftc_live.py [--loads 163 367] [--seeds 0 1] (about 30 s)
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from eha.sim.scenario import ControllerSpec, FaultSpec, ScenarioSpec, run_scenario, segment_metrics

ONSET = 36.0


def case(load, seed, lpm):
    spec = ScenarioSpec(name="ftc-live", repeats=6, loads=(load,), seed=seed, faults=(FaultSpec(t=ONSET, value=lpm),))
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
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
