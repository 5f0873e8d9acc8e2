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
    first_plant: int = typer.Option(0, "--first-plant", min=0,
                                    help="index of the first rig (e.g. 1000: a development set that shares no rig "
                                         "or seed with the reported battery, rigs 0-49)"),
) -> None:
    """Leak and bulk-modulus detection on sampled truth-model rigs: false alarms, detection, decidability."""
    import sys

    from eha.detection.battery import report, run_battery

    # Progress on stderr in simulated seconds (after each commissioning and case): the full battery's
    # rigs are minutes each, so a bar per rig would stand still; stdout keeps only the report.
    label = f"battery on {plants} truth rig{'s' if plants > 1 else ''}, simulated s"
    with typer.progressbar(length=1, label=label, file=sys.stderr, show_eta=True, show_pos=True) as bar:

        def step(done: float, total: float) -> None:
            bar.length = round(total)
            bar.update(round(done) - bar.pos)

        res, notes = run_battery(plants, hours, jobs, fractal_every, progress=step, first_plant=first_plant)
    typer.echo(report(res, notes, plants, hours, first_plant))
