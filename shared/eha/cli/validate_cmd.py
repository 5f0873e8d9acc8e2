"""``eha validate``: validation batteries run in-process.

Examples::

    eha validate detection                      # the smallest configuration (seconds)
    eha validate detection --plants 50 --hours 10 --jobs 2
"""

from __future__ import annotations

import typer

app = typer.Typer(help="Validation batteries (in-process, no services).", no_args_is_help=True)


@app.command("detection")
def detection(
    plants: int = typer.Option(1, "--plants", min=1, help="truth-model rigs (the issue's battery: 50)"),
    hours: float = typer.Option(0.02, "--hours", min=0.001, help="healthy hours in total (the issue's battery: 10)"),
    jobs: int = typer.Option(1, "--jobs", min=1, max=2, help="worker processes (one per core)"),
    fractal_every: int = typer.Option(0, "--fractal-every", min=0,
                                      help="fractal DoF on the fault cases and the healthy cases of every n-th rig "
                                           "(0: off)"),
) -> None:
    """Leak and bulk-modulus detection on sampled truth-model rigs: false alarms, detection, decidability."""
    from eha.detection.battery import report, run_battery

    res, notes = run_battery(plants, hours, jobs, fractal_every,
                             progress=lambda k, n: typer.echo(f"rig {k}/{n}", err=True))
    typer.echo(report(res, notes, plants, hours))
