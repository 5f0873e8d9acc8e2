"""Generate the message-contract section of docs/contract.md from the pydantic models.

    python tools/contract_table.py            # print the generated section
    python tools/contract_table.py --write    # rewrite it in docs/contract.md

``tests/test_docs.py`` fails when the committed file differs from what this
script generates, so a change of the contract changes the docs in the same commit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eha.keys import STREAM_QOS, Keys
from eha.messages import DERIVED_STREAMS, STREAMS, Ack, Request, ServiceStatus

BEGIN = "<!-- BEGIN GENERATED: tools/contract_table.py -->"
END = "<!-- END GENERATED -->"

#: key attribute -> (publisher, rate)
PUBLISHERS = {
    "sensor_raw": ("io-bridge or simulator", "loop rate (1 kHz sim default, 100 Hz on the ADS1115 rig)"),
    "sensor_block": ("io-bridge or simulator", "loop rate / `block_rows` (100 Hz at 1 kHz), the samples of "
                     "`sensor/raw` again, for the denoiser and the fault detector; not recorded"),
    "sensor_denoised": ("denoiser", "loop rate, `delay` samples late"),
    "actuator_command": ("controller", "one per sensor sample while engaged"),
    "actuator_state": ("io-bridge or simulator", "loop rate / `state_every` (100 Hz default)"),
    "control_status": ("controller", "loop rate while engaged (every status of a run is of its mode), else every "
                       "`status_every` samples"),
    "joystick": ("joystick (HSC) or a virtual joystick", "operator input rate"),
    "fault_dof": ("fault-detector", "flow balance (default): every 0.5 s block; fractal: every fractal point (512 samples) and d4 update (16)"),
    "sim_truth": ("simulator", "loop rate / `truth_every`"),
}


def _type_name(annotation) -> str:
    text = getattr(annotation, "__name__", None) or str(annotation)
    return text.replace("typing.", "").replace("Annotated[", "").split(",")[0].rstrip("]")


def fields_table(model) -> list[str]:
    rows = ["| field | type | description |", "|---|---|---|"]
    for name, info in model.model_fields.items():
        shown = info.alias or name
        default = "" if info.is_required() else f" (default `{info.get_default(call_default_factory=True)!r}`)"
        desc = (info.description or "").replace("|", "\\|")
        rows.append(f"| `{shown}` | `{_type_name(info.annotation)}` | {desc}{default} |")
    return rows


def generate() -> str:
    keys = Keys("RIG")
    out = [BEGIN, "", "### Streams", "",
           "QoS: the publishers' Zenoh priority and congestion control (`eha.keys.STREAM_QOS`; all express).", "",
           "| key | message | publisher | rate | QoS |", "|---|---|---|---|---|"]
    for attr, model in {**STREAMS, **DERIVED_STREAMS}.items():
        publisher, rate = PUBLISHERS[attr]
        key = getattr(keys, attr)
        priority, congestion = STREAM_QOS[key.removeprefix("eha/RIG/")]
        out.append(f"| `{key.replace('RIG', '<rig>')}` | `{model.__name__}` (`{model.SCHEMA}`) | {publisher} | {rate} "
                   f"| {priority}, {congestion} |")
    out += ["", "### Fields", ""]
    for model in (*STREAMS.values(), *DERIVED_STREAMS.values(), Request, Ack, ServiceStatus):
        out += [f"#### `{model.__name__}` — schema `{model.SCHEMA}`", "", (model.__doc__ or "").strip(), ""]
        out += fields_table(model) + [""]
    out.append(END)
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="rewrite the section in docs/contract.md")
    args = parser.parse_args(argv)
    text = generate()
    if not args.write:
        print(text)
        return 0
    path = Path(__file__).resolve().parent.parent / "docs" / "contract.md"
    doc = path.read_text()
    start, end = doc.index(BEGIN), doc.index(END) + len(END)
    path.write_text(doc[:start] + text + doc[end:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
