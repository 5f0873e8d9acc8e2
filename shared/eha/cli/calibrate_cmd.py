"""``eha calibrate``: derive a Degree-of-Fault calibration from healthy data.

Without RECORDINGS it runs healthy simulator runs (repeated dig-and-dump
under the eq-34 PID) at every ``--load`` and ``--seed`` and a stated
reference fault (``--fault-lpm`` L/min at 163 and 367 kg) for ``C_DoF``
(:func:`eha.detection.simrig.calibrate_simulated`).  With RECORDINGS (CSV
with a header / ``.npy``, or recordings of the recorder: CSV directory,
``.mcap``, ``.npz``; the same reader as ``eha analyze``) it calibrates
a lab's own rig: every recording must be healthy and contain the column the
monitored signal is conditioned from (``p_b`` / ``p_a`` in Pa, ``x`` in m);
``--fault FILE`` recordings of a known fault set ``C_DoF`` so that their
median DoF is ``--target-dof``.  The result is a versioned JSON
(:class:`eha.detection.dof.DegreeOfFault`) that the fault-detector service
and ``eha analyze`` load with ``--calibration``.
"""

from __future__ import annotations

from datetime import datetime, timezone
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from eha.cli.analyze_cmd import read_recording, sample_rate

__all__ = ["calibrate"]


class Signal(str, Enum):
    p_b = "p_b"
    p_a = "p_a"
    jerk = "jerk"


def _signals(paths, signal, rate):
    from eha.detection.signals import SIGNALS, monitored_signal

    need = SIGNALS[signal][0]
    out, rates = [], set()
    for p in paths:
        cols = read_recording(p)
        if need not in cols:
            raise typer.BadParameter(f"{p} has no {need!r} column (columns {sorted(cols)})",
                                     param_hint="RECORDINGS")
        hz = sample_rate(cols, rate)
        rates.add(round(hz, 6))
        out.append(monitored_signal(signal, 1.0 / hz, **{need: cols[need]}))
    if len(rates) > 1:
        raise typer.BadParameter(f"recordings have different sample rates {sorted(rates)}")
    return out, rates.pop()


def calibrate(
    recordings: Optional[list[Path]] = typer.Argument(None, help="Healthy recordings (default: simulate)."),
    output: Path = typer.Option(..., "-o", "--output", help="Calibration JSON to write."),
    signal: Signal = typer.Option(Signal.p_b, help="Monitored signal."),
    load: Optional[list[float]] = typer.Option(None, "--load", help="Simulated load, kg (repeatable)."),
    seed: Optional[list[int]] = typer.Option(None, "--seed", help="Simulated noise seed (repeatable)."),
    duration: float = typer.Option(300.0, min=40.0, help="Length of each simulated run, s."),
    fault_lpm: float = typer.Option(7.0, min=0.0, help="Simulated reference leakage, L/min; 0: none."),
    fault: Optional[list[Path]] = typer.Option(None, "--fault", help="Reference-fault recording (repeatable)."),
    target_dof: float = typer.Option(0.8, min=0.0, help="DoF of the reference fault (thesis 5.4.3)."),
    quantile: float = typer.Option(0.99, min=0.5, max=1.0, help="Healthy quantile of each threshold."),
    margin: float = typer.Option(0.1, min=0.0, max=1.0, help="Relative margin beyond the quantile."),
    rate: Optional[float] = typer.Option(None, "--rate", min=0.001, help="Sample rate of the recordings, Hz."),
) -> None:
    """Calibrate the Degree of Fault from healthy data (thesis Table 4.4, 5.4.3)."""
    from eha.detection.calibration import calibrate as calibrate_model
    from eha.detection.dof import thesis_lab_rig
    from eha.detection.simrig import LOADS, calibrate_simulated

    created = datetime.now(timezone.utc)
    if recordings:
        healthy, hz = _signals(recordings, signal.value, rate)
        ref, ref_hz = _signals(fault, signal.value, rate) if fault else (None, hz)
        if ref_hz != hz:
            raise typer.BadParameter("fault recordings have another sample rate than the healthy ones")
        src = (f"recordings {', '.join(p.name for p in recordings)} (signal {signal.value}, sampled at {hz:g} Hz)"
               + (f"; reference fault {', '.join(p.name for p in fault)} -> DoF {target_dof:g}" if fault else ""))
        try:
            model = calibrate_model(healthy, 1.0 / hz, ref, target_dof,
                                    settings=thesis_lab_rig().model_copy(update={"signal": signal.value}),
                                    quantile=quantile, margin=margin, source=src, created=created)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None
        note = "from recordings"
    else:
        if fault:
            raise typer.BadParameter("--fault recordings need healthy RECORDINGS of the same rig")
        import sys

        loads, seeds = tuple(load or LOADS), tuple(seed or (0, 1, 2))
        with typer.progressbar(length=len(loads) * len(seeds), label=f"simulated runs of {duration:g} s",
                               file=sys.stderr, show_eta=True, show_pos=True) as bar:

            def step(done: int, total: int) -> None:
                bar.length = total  # the healthy runs plus the reference-fault runs
                bar.update(1)

            model, note = calibrate_simulated(signal.value, seeds, duration, loads, fault_lpm,
                                              target_dof=target_dof, quantile=quantile, margin=margin,
                                              created=created, on_run=step)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(model.model_dump_json(indent=2) + "\n")
    typer.echo(f"calibration ({note}) -> {output}")
