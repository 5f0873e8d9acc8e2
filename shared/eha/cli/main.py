"""The ``eha`` command line."""

from __future__ import annotations

import typer

from eha import __version__
from eha.cli import commands, control_cmd, denoise_cmd, operate_cmd, scenario_cmd, up as up_cmd
from eha.cli import analyze_cmd, calibrate_cmd, tune_cmd
from eha.cli.common import Target
from eha.zenoh_config import DEFAULT_HUB

app = typer.Typer(
    name="eha",
    help="Fault detection and fault-tolerant control for single-rod electrohydrostatic actuators.",
    no_args_is_help=True,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    rig: str = typer.Option("sim", envvar="EHA_RIG", help="rig name (second chunk of every key)"),
    hub: str = typer.Option(DEFAULT_HUB, envvar="EHA_HUB", help="Zenoh endpoint of the hub/router"),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="print version"),
) -> None:
    ctx.obj = Target(rig=rig, hub=hub)


app.command()(up_cmd.up)
app.command()(up_cmd.hub)
app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(up_cmd.run)
app.command()(commands.status)
app.add_typer(commands.inject_app, name="inject")
app.command()(commands.load)
app.command()(commands.arm)
app.command()(commands.disarm)
app.command("denoise")(denoise_cmd.denoise)
app.add_typer(control_cmd.app, name="control")
app.add_typer(scenario_cmd.app, name="scenario")
app.command()(operate_cmd.mode)
app.command()(operate_cmd.profile)
app.command()(operate_cmd.gains)
app.command()(operate_cmd.maintenance)
app.add_typer(operate_cmd.joystick_app, name="joystick")
app.command("analyze")(analyze_cmd.analyze)
app.command("calibrate")(calibrate_cmd.calibrate)
from eha.cli import record_cmd  # noqa: E402  (appended registration)
app.add_typer(record_cmd.app, name="record")
from eha.cli import replay_cmd  # noqa: E402
app.command("replay")(replay_cmd.replay)
from eha.cli import report_cmd  # noqa: E402
app.command("report")(report_cmd.report)
app.add_typer(tune_cmd.app, name="tune")


if __name__ == "__main__":
    app()
