"""The ``eha`` command line.

Importing this module (and so ``eha --version``, ``eha --help``) loads no
numerics and no transport: every sub-command imports what it needs when it
runs (tests/test_cli.py guards the import set).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import typer
from typer.core import TyperArgument, TyperOption

from eha import __version__
from eha.cli import commands, control_cmd, denoise_cmd, operate_cmd, scenario_cmd, up as up_cmd
from eha.cli import analyze_cmd, calibrate_cmd, tune_cmd
from eha.cli.common import NUMBER_ARGUMENT, Target
from eha.keys import DEFAULT_HUB

app = typer.Typer(
    name="eha",
    help="Fault detection and fault-tolerant control for single-rod electrohydrostatic actuators.",
    no_args_is_help=True,
    add_completion=False,
    # Plain help: rich's boxes cost a quarter of a second of CPU and label every option <str>/<bool>.
    rich_markup_mode=None,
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
    secure_dir: Path = typer.Option(None, envvar="EHA_SECURE_DIR",
                                    help="join a secure hub with this `eha secure init` directory (tls/ hub)"),
    secure_host: str = typer.Option(None, envvar="EHA_SECURE_HOST", help="this machine's certificate name"),
    user: str = typer.Option("operator", envvar="EHA_USER", help="role to authenticate as (secure hub)"),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="print version"),
) -> None:
    ctx.obj = Target(rig=rig, hub=hub, secure_dir=secure_dir, secure_host=secure_host, user=user)


app.command()(up_cmd.up)
app.command()(up_cmd.hub)
app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(up_cmd.run)
app.command()(commands.status)
app.add_typer(commands.inject_app, name="inject")
app.command(context_settings=NUMBER_ARGUMENT)(commands.load)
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
from eha.cli import commission_cmd  # noqa: E402
app.command("commission")(commission_cmd.commission)
from eha.cli import record_cmd  # noqa: E402  (appended registration)
app.add_typer(record_cmd.app, name="record")
from eha.cli import replay_cmd  # noqa: E402
app.command("replay")(replay_cmd.replay)
from eha.cli import report_cmd  # noqa: E402
app.command("report")(report_cmd.report)
from eha.cli import foxglove_cmd  # noqa: E402
app.command("foxglove")(foxglove_cmd.foxglove)
app.add_typer(tune_cmd.app, name="tune")
from eha.cli import secure_cmd  # noqa: E402
app.add_typer(secure_cmd.app, name="secure")
from eha.cli import dashboard_cmd  # noqa: E402
app.command()(dashboard_cmd.dashboard)
app.command()(dashboard_cmd.watch)
from eha.cli import validate_cmd  # noqa: E402
app.add_typer(validate_cmd.app, name="validate")


def _placeholders(command) -> None:
    """One placeholder style in every help text: upper-case names, no ``<str>``-style type labels."""
    for param in command.params:
        if isinstance(param, TyperOption) and not param.is_flag and param.metavar is None:
            param.metavar = param.name.upper()
        elif isinstance(param, TyperArgument):
            param.metavar = (param.metavar or param.name).upper()
            param.display_type_rich = lambda ctx: None  # the range and the help say it
    for sub in getattr(command, "commands", {}).values():
        _placeholders(sub)


@lru_cache(maxsize=1)
def cli():
    """The ``eha`` command (what the ``eha`` script runs)."""
    command = typer.main.get_command(app)
    _placeholders(command)
    return command


def run() -> None:
    """Entry point of the ``eha`` script."""
    cli()(prog_name="eha")


if __name__ == "__main__":
    run()
