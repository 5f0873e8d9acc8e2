"""The closed loop's DoF_set latch with a commissioned detector, with and without the change point.

For each truth rig of the detection battery (``sample_truth(PLANT_SEED0 + i)``), the
flow balance is commissioned as the battery does (:func:`eha.detection.battery.commission_rig`),
then the scenario runner closes the loop on that rig (fault-tolerant controller, the
thesis's latch, dig-and-dump at ``--load``, a leak from ``--onset``) twice: with the
commissioned model as it is (``onset_min_rows = 4``) and with its change point off. Prints,
per rig and leak, the first leak detection and the latch time after the onset, and a
summary line per leak.

    python tools/validate_latch_onset.py --rigs 12 --leaks 0.5 1.2     # ~8 min
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from eha.detection.battery import PLANT_SEED0, commission_rig
from eha.sim.scenario import DetectionSpec, FaultSpec, ScenarioSpec, run_scenario


def latch_and_first(model_path: Path, rig: int, lpm: float, load: float, onset: float, repeats: int):
    """(latch time, first detection) after the onset [s] (NaN: never) of one closed-loop run."""
    spec = ScenarioSpec(profile="dig-and-dump", repeats=repeats, loads=(load,), plant="truth",
                        plant_seed=PLANT_SEED0 + rig, seed=7, faults=(FaultSpec(t=onset, value=lpm),),
                        detection=DetectionSpec(model_path=str(model_path)))
    run = run_scenario(spec).runs[0]
    hits = run.dof_t[(run.dof_t >= onset) & run.detected]
    return run.latch_t - onset, (hits[0] - onset) if hits.size else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=12, help="battery rigs 0 .. rigs-1")
    ap.add_argument("--leaks", type=float, nargs="+", default=[0.5, 1.2], help="leak at 3 MPa [L/min]")
    ap.add_argument("--load", type=float, default=200.0, help="payload [kg]")
    ap.add_argument("--onset", type=float, default=30.0, help="leak onset [s]")
    ap.add_argument("--repeats", type=int, default=12, help="dig-and-dump cycles (18 s each)")
    args = ap.parse_args(argv)
    print("| rig | leak L/min | first detection s, change point off / on | latched after onset s, off / on |")
    print("|---|---|---|---|")
    latched = {lpm: {"off": [], "on": []} for lpm in args.leaks}
    with tempfile.TemporaryDirectory() as tmp:
        for rig in range(args.rigs):
            model, note = commission_rig(rig)
            if model is None:
                print(f"| {rig} | refused at commissioning: {note} | | |")
                continue
            paths = {}
            for name, rows in (("off", 0), ("on", model.settings.onset_min_rows)):
                variant = model.model_copy(update={"settings": model.settings.model_copy(
                    update={"onset_min_rows": rows})})
                paths[name] = Path(tmp) / f"rig{rig}_{name}.json"
                paths[name].write_text(variant.model_dump_json())
            for lpm in args.leaks:
                res = {k: latch_and_first(p, rig, lpm, args.load, args.onset, args.repeats) for k, p in paths.items()}
                for k in res:
                    latched[lpm][k].append(res[k][0])

                def fmt(v):
                    return "never" if math.isnan(v) else f"{v:.1f}"

                print(f"| {rig} | {lpm:g} | {fmt(res['off'][1])} / {fmt(res['on'][1])} "
                      f"| {fmt(res['off'][0])} / {fmt(res['on'][0])} |", flush=True)
    for lpm, by in latched.items():
        off, on = np.asarray(by["off"]), np.asarray(by["on"])
        sooner = int(np.sum(np.isfinite(on) & (~np.isfinite(off) | (on < off - 1e-9))))
        later = int(np.sum(np.isfinite(off) & (~np.isfinite(on) | (on > off + 1e-9))))
        print(f"{lpm:g} L/min: latched on {int(np.isfinite(off).sum())} of {off.size} rigs without the change "
              f"point, {int(np.isfinite(on).sum())} with it; sooner with it on {sooner}, later on {later}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
