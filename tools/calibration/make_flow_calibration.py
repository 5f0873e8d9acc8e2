"""Regenerate the packaged flow-balance calibration of the simulated rig.

Healthy runs at 0 / 163 / 367 kg, seeds 0 1 2, 300 s each (about 10 s).  Writes
``tools/calibration/sim_rig_flow_balance.json`` and the packaged copy that the
fault-detector service loads by default (``docs/fault_detection.md``).
"""

import shutil
import sys
from datetime import datetime, timezone
from pathlib import Path

from eha.detection.simrig import calibrate_flow_simulated

HERE = Path(__file__).resolve().parent
PACKAGED = HERE.parent.parent / "shared" / "detection" / "data" / "sim_rig_flow_balance.json"


def main() -> int:
    model = calibrate_flow_simulated(created=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    out = HERE / "sim_rig_flow_balance.json"
    out.write_text(model.model_dump_json(indent=2) + "\n")
    shutil.copyfile(out, PACKAGED)
    print(f"threshold {model.threshold_lpm:.3f} L/min, bulk-modulus band "
          f"{model.beta_band[0] / 1e6:.0f}-{model.beta_band[1] / 1e6:.0f} MPa\n{model.source}\nwrote {out} and {PACKAGED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
