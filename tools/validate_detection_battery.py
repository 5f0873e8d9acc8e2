"""Validation battery of the leak detectors on sampled truth-model rigs (issue 13).

    python tools/validate_detection_battery.py --plants 50 --hours 10 --jobs 2 [--write-docs]

Prints the tables; with ``--write-docs`` replaces the block between the
``battery:begin`` / ``battery:end`` markers of docs/fault_detection.md.
Same figures as ``eha validate detection``.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

from eha.detection.battery import report, run_battery

DOC = Path(__file__).resolve().parents[1] / "docs" / "fault_detection.md"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=50)
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--fractal-every", type=int, default=5,
                    help="fractal DoF on every fault case and the healthy cases of every n-th rig (0: off)")
    ap.add_argument("--first-plant", type=int, default=0,
                    help="index of the first rig (1000: a development set disjoint from the reported rigs 0-49)")
    ap.add_argument("--write-docs", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res, notes = run_battery(a.plants, a.hours, a.jobs, a.fractal_every,
                             progress=lambda done, total: print(f"{done:.0f} of {total:.0f} simulated s",
                                                               file=sys.stderr, flush=True),
                             first_plant=a.first_plant)
    cmd = (f"python tools/validate_detection_battery.py --plants {a.plants} --hours {a.hours:g} --jobs {a.jobs} "
           f"--fractal-every {a.fractal_every}" + (f" --first-plant {a.first_plant}" if a.first_plant else ""))
    text = f"Command: `{cmd}` ({time.perf_counter() - t0:.0f} s wall).\n\n" + report(
        res, notes, a.plants, a.hours, a.first_plant)
    print(text)
    if a.write_docs:
        doc = DOC.read_text(encoding="utf-8")
        block = f"<!-- battery:begin -->\n{text}\n<!-- battery:end -->"
        doc, n = re.subn(r"<!-- battery:begin -->.*?<!-- battery:end -->", lambda _: block, doc, flags=re.S)
        if n != 1:
            print("docs/fault_detection.md has no battery markers", file=sys.stderr)
            return 1
        DOC.write_text(doc, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
