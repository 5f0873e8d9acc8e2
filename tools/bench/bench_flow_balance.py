"""Benchmark: the flow-balance leak estimate against the fractal DoF, same data, same run.

One simulated record (repeated dig-and-dump, 163 kg, 7 L/min from the middle;
``--seconds`` of 1 kHz data) is processed by

* the batch form (``flow_blocks`` + ``flow_estimates`` + ``FlowDecision``): real-time factor;
* the streaming form (``FlowBalance.push`` + ``FlowDecision.update``) in pushes of 1 / 16 / 100
  samples: cost per sample and share of one core at 1 kHz;
* the baseline: the fractal online decision (``FaultDecision.step``, packaged calibration, on
  the same record's P_B in MPa) with the same pushes;
* the streaming form in pushes of 16 with the change-point fit on (``onset_min_rows = 4``, as
  commissioning sets it), as a ratio to the same pushes without it.

Usage: python tools/bench/bench_flow_balance.py [--seconds 600] [--repeat 3]
Best of ``--repeat`` runs (the machine is shared and noisy).
"""

import argparse

from eha.detection.dof import DegreeOfFault, FaultDecision
from eha.detection.flow_balance import FlowBalance, FlowDecision, default_model, flow_blocks, flow_estimates
from eha.detection.simrig import flow_record, simulate

from bench_closed_loop import best  # sibling script (tools/bench is on sys.path when run)

FS = 1000.0
COLS = ("u", "sol_y", "sol_z", "x", "p_a", "p_b")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rec = flow_record(simulate(163.0, 7, args.seconds, [(args.seconds / 2, "leakage_lpm", 7.0)]))
    n = rec["u"].size
    model = default_model()
    st = model.settings
    from importlib.resources import files
    fractal = DegreeOfFault.model_validate_json(files("eha.detection").joinpath("data/sim_rig_calibration.json").read_text())
    p_b = rec["p_b"] * 1e-6

    def batch():
        FlowDecision(model).run(flow_estimates(flow_blocks(*(rec[k] for k in COLS), 1 / FS, st), st))

    tb = best(batch, args.repeat)
    print(f"{args.seconds:g} s at 1 kHz ({n} samples)")
    print(f"batch flow balance: {tb:.3f} s = {args.seconds / tb:.0f}x real time")
    print("\n| push (samples) | flow balance us/sample | % of a core at 1 kHz | fractal DoF (baseline) us/sample "
          "| ratio fractal / flow |")
    print("|---|---|---|---|---|")
    m = min(n, 120_000)  # the streaming runs use the first 120 s

    def stream_flow(settings, size):
        def run():
            fb, dec = FlowBalance(settings), FlowDecision(model)
            for i in range(0, m, size):
                for e in fb.push(i / FS, 1 / FS, *(rec[k][i:i + size] for k in COLS)):
                    dec.update(e)
        return run

    for size in (1, 16, 100):
        def stream_fractal():
            fd = FaultDecision(fractal)
            for i in range(0, m, size):
                fd.step(i / FS, 1 / FS, p_b[i:i + size])

        tf, tr = best(stream_flow(st, size), args.repeat), best(stream_fractal, args.repeat)
        print(f"| {size} | {1e6 * tf / m:.1f} | {100 * tf / m * FS:.1f} | {1e6 * tr / m:.1f} | {tr / tf:.2f} |")

    # alternated, so that a noisy moment of the machine does not fall on one side only
    without, with_onset = stream_flow(st, 16), stream_flow(st.model_copy(update={"onset_min_rows": 4}), 16)
    off = on = float("inf")
    for _ in range(args.repeat):
        off, on = min(off, best(without, 1)), min(on, best(with_onset, 1))
    print(f"\nstreaming, pushes of 16, change point on (onset_min_rows = 4): {1e6 * on / m:.1f} us/sample "
          f"({100 * on / m * FS:.2f} % of a core at 1 kHz), {on / off:.2f}x the same pushes without it "
          f"({1e6 * off / m:.1f} us/sample)")


if __name__ == "__main__":
    main()
