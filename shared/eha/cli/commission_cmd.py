"""``eha commission``: self-calibrate the flow-balance leak detector on a lab's own rig.

Give it recordings of healthy commissioning runs and the rig's plate data; it
fits what plate data get wrong (each chamber's effective area, the drive's
dynamics, the healthy gap flows, the bulk modulus and the entrained air: see
:func:`eha.detection.flow_balance.commission`) and writes the flow-balance model
that the fault detector loads with ``--set fault-detector:flow_calibration=FILE``.

A recording is the recorder's ``sensor_raw`` stream (a CSV directory, ``.mcap`` or
``.npz``), or a CSV / ``.npy`` file with the columns ``seq, dt, x, p_a, p_b,
applied_u, applied_sol_y, applied_sol_z``.  Each sample reports the command applied
in the step before it, so row ``k`` of the balance takes sample ``k + 1``'s
``applied_*``; a hole in ``seq`` splits a recording into runs.

Examples::

    eha commission rec/dig rec/pulses rec/joystick -o flow.json --plate plate.json
    eha run fault-detector --set fault-detector:flow_calibration=flow.json
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import typer

__all__ = ["commission"]

NEEDED = ("seq", "dt", "x", "p_a", "p_b", "applied_u", "applied_sol_y", "applied_sol_z")
MIN_RUN_S = 20.0  # a shorter contiguous run holds less than two estimate windows


def healthy_records(cols: dict, name: str) -> tuple[list[dict], float]:
    """The balance's records (contiguous runs of ``MIN_RUN_S`` or more) of one recording, and its period."""
    import numpy as np

    from eha.services.fault_detector.flow import FlowRows, pair_applied

    missing = [c for c in NEEDED if c not in cols]
    if missing:
        raise typer.BadParameter(f"{name} has no column {', '.join(missing)} (columns: {', '.join(sorted(cols))})",
                                 param_hint="RECORDINGS")
    periods = np.unique(np.round(cols["dt"], 12))
    if periods.size != 1 or not periods[0] > 0:
        raise typer.BadParameter(f"{name}: need one sample period, found {periods[:5]}", param_hint="RECORDINGS")
    dt = float(periods[0])
    seq = cols["seq"].astype(np.int64)
    order = np.argsort(seq, kind="stable")
    samples = FlowRows(seq[order], np.zeros(seq.size), *(cols[c][order] for c in NEEDED[2:5]),
                       cols["applied_u"][order], cols["applied_sol_y"][order] > 0.5,
                       cols["applied_sol_z"][order] > 0.5)
    rows, _ = pair_applied(samples)
    breaks = np.flatnonzero(np.diff(rows.seq) != 1) + 1
    records = []
    for run in np.split(np.arange(len(rows)), breaks):
        if run.size * dt >= MIN_RUN_S:
            r = rows.take(run)
            records.append(dict(u=r.u, sol_y=r.sol_y, sol_z=r.sol_z, x=r.x, p_a=r.p_a, p_b=r.p_b))
    return records, dt


def commission(
    recordings: list[Path] = typer.Argument(..., help="Recordings of healthy commissioning runs."),
    output: Path = typer.Option(..., "-o", "--output", help="Flow-balance model JSON to write."),
    plate: Optional[Path] = typer.Option(
        None, "--plate", help="Plate data JSON (FlowBalanceSettings fields; default: the simulated rig's)."),
    max_threshold: float = typer.Option(
        0.5, "--max-threshold", min=0.0,
        help="Warn when the leak threshold comes out above this [L/min at dp_ref]: smaller leaks go undetected."),
) -> None:
    """Self-calibrate the flow-balance leak detector from healthy recordings of the rig."""
    from pydantic import ValidationError

    from eha.cli.analyze_cmd import read_recording
    from eha.detection.flow_balance import CommissioningError, FlowBalanceSettings
    from eha.detection.flow_balance import commission as commission_model

    try:
        settings = FlowBalanceSettings.model_validate_json(plate.read_text()) if plate else FlowBalanceSettings()
    except (OSError, ValidationError) as exc:
        raise typer.BadParameter(f"{plate}: {exc}", param_hint="--plate") from None
    records, periods = [], set()
    for path in recordings:
        recs, dt = healthy_records(read_recording(path), str(path))
        if not recs:
            raise typer.BadParameter(f"{path}: no contiguous run of {MIN_RUN_S:g} s or more", param_hint="RECORDINGS")
        records += recs
        periods.add(dt)
    if len(periods) > 1:
        raise typer.BadParameter(f"recordings have different sample periods {sorted(periods)}")
    seconds = sum(r["u"].size for r in records) * next(iter(periods))
    try:
        model = commission_model(records, periods.pop(), settings,
                                 source=f"eha commission of {', '.join(p.name for p in recordings)} ({seconds:.0f} s)",
                                 created=datetime.now(timezone.utc).isoformat())
    except CommissioningError as exc:
        typer.secho(f"commissioning refused: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(model.model_dump_json(indent=2) + "\n")
    lo, hi = model.beta_band
    band = (f"{lo / 1e6:.0f}-{hi / 1e6:.0f} MPa" if model.beta_identified else
            "not identifiable (bulk-modulus decision off: no healthy window moved the closed chamber's pressure "
            "enough; record motion with larger pressure swings, e.g. loaded starts and stops)")
    typer.echo(f"commissioned on {len(records)} runs, {seconds:.0f} s: leak threshold {model.threshold_lpm:.3f} L/min "
               f"at {model.settings.dp_ref / 1e6:g} MPa, bulk-modulus band {band} -> {output}")
    typer.echo(model.source)
    if model.threshold_lpm > max_threshold:
        # Written anyway: it is what the healthy runs support; the warning says what it cannot do.
        typer.secho(f"warning: the leak threshold {model.threshold_lpm:.3f} L/min is above --max-threshold "
                    f"{max_threshold:g} L/min: a smaller leak will not be detected on this rig. The healthy estimate "
                    "of some commissioning motion scatters that far; record more loaded motion (0.2 MPa or more "
                    "across the piston) and check the transducers.", fg=typer.colors.YELLOW, err=True)
