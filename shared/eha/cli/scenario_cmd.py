"""``eha scenario``: run closed-loop scenarios in-process (no services, no Zenoh).

Examples::

    eha scenario list
    eha scenario run ftc-leak-7 --out results/
    eha scenario run ftc-leak-7 --live --detector calib.json   # latch from the detector
    eha scenario run my_spec.json                             # a ScenarioSpec as JSON
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from eha.cli.common import fail

if TYPE_CHECKING:
    from eha.sim.scenario import ScenarioSpec

app = typer.Typer(help="Closed-loop scenarios in-process: plant, denoiser, fault detector, controller.",
                  no_args_is_help=True)


def load_spec(name: str) -> ScenarioSpec:
    """A named scenario, or a ScenarioSpec read from a ``.json`` file."""
    from eha.sim.scenario import ScenarioSpec, named_scenario

    if name.lower().endswith(".json"):
        path = Path(name)
        if not path.is_file():
            raise typer.BadParameter(f"no such file {name!r}", param_hint="NAME")
        try:
            return ScenarioSpec.model_validate_json(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="NAME") from exc
    try:
        return named_scenario(name)
    except KeyError as exc:
        raise typer.BadParameter(exc.args[0], param_hint="NAME") from exc


@app.command("list")
def list_scenarios() -> None:
    """List the named scenarios."""
    from eha.sim.scenario import SCENARIOS

    width = max(map(len, SCENARIOS))
    for name, (_spec, text) in SCENARIOS.items():
        typer.echo(f"{name:{width}s}  {text}")


@app.command("run")
def run(
    name: str = typer.Argument(..., help="scenario name (see `eha scenario list`) or a spec .json"),
    out: Path = typer.Option(Path("results"), "--out", "-o", help="output directory"),
    live: bool = typer.Option(False, "--live", help="DoF_set from the detector's latch, not the fixed value"),
    detector: Path | None = typer.Option(None, "--detector", help="detector calibration JSON of --method (default: packaged simulated-rig calibration)"),
    method: str | None = typer.Option(None, "--method", help="detector: flow_balance (default) | fractal (thesis eqs 38-41)"),
    seed: int | None = typer.Option(None, "--seed", min=0, help="override the noise seed"),
    repeats: int | None = typer.Option(None, "--repeats", min=1, help="override the profile repetitions"),
    plant: str | None = typer.Option(None, "--plant", help="design (identified model) | truth (truth-model rig)"),
    plant_seed: int | None = typer.Option(None, "--plant-seed", min=0, help="seed of the truth-model rig"),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="write PNG plots (matplotlib)"),
    show_json: bool = typer.Option(False, "--json", help="print the summary as JSON"),
) -> None:
    """Run a scenario and write NPZ traces, a JSON summary and plots."""
    from eha.sim.scenario import ScenarioSpec, run_scenario, write_results

    spec = load_spec(name)
    update: dict = {}
    if live:
        update["dof_set"] = None
    if seed is not None:
        update["seed"] = seed
    if repeats is not None:
        update["repeats"] = repeats
    if plant is not None:
        if plant not in ("design", "truth"):
            raise typer.BadParameter("--plant must be design or truth")
        update["plant"] = plant
    if plant_seed is not None:
        update["plant_seed"] = plant_seed
    detection: dict = {}
    if method is not None:
        if method not in ("flow_balance", "fractal"):
            raise typer.BadParameter("--method must be flow_balance or fractal")
        detection.update(method=method, enabled=True)
    if detector is not None:
        if not detector.is_file():
            fail(f"detector model {str(detector)!r} does not exist")
        detection.update(model_path=str(detector), enabled=True)
    if detection:
        update["detection"] = {**spec.detection.model_dump(), **detection}
    if update:
        spec = ScenarioSpec.model_validate({**spec.model_dump(), **update})
    import sys

    # Progress on stderr, one step per load (each is a whole closed-loop run): the ETA is the mean run's.
    with typer.progressbar(length=len(spec.loads), label=f"{spec.name}: {len(spec.loads)} loads",
                           file=sys.stderr, show_eta=True, show_pos=True) as bar:
        result = run_scenario(spec, on_run=lambda done, total: bar.update(1))
    paths = write_results(result, out, plots=plots)
    summary = result.summary()
    if show_json:
        typer.echo(json.dumps(summary))
    else:
        for r in summary["runs"]:
            w = r["metrics"]["whole"]
            latch = "never" if r["latch_t"] is None else f"{r['latch_t']:.2f} s"
            typer.echo(f"{spec.name} {r['load']:g} kg: RMSE {w['rmse']:.4f} m/s, max|u| {w['max_abs_u']:.2f} V, "
                       f"jerk RMS {w['jerk_rms']:.3f} m/s^3, latch {latch}")
            for s in r["metrics"]["segments"]:
                typer.echo(f"  [{s['t0']:6.1f}, {s['t1']:6.1f}) s: RMSE {s['rmse']:.4f}, "
                           f"steady-state error {s['sse']:.4f} m/s, max|u| {s['max_abs_u']:.2f} V")
    typer.echo("wrote " + ", ".join(str(p) for p in paths))
