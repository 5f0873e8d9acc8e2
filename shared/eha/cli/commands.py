"""``eha status``, ``eha inject``, ``eha load``, ``eha arm``: talk to running services."""

from __future__ import annotations

from typing import Any

import typer

from eha.cli.common import NUMBER_ARGUMENT, fail, target


def send(ctx: typer.Context, domain: str, verb: str, args: dict[str, Any] | None = None, timeout: float = 3.0):
    """Send one command and print its acknowledgement; exit non-zero if refused or unanswered."""
    from eha.client import Unreachable, open_client, request

    tgt = target(ctx)
    try:
        with open_client(tgt.zenoh()) as session:
            ack = request(session, tgt.keys.command(domain, verb), args, timeout=timeout)
    except (Unreachable, TimeoutError) as exc:
        fail(str(exc))
    if not ack.ok:
        fail(f"{ack.service}: refused: {ack.message}")
    typer.echo(f"{ack.service}: {ack.message}")
    return ack


def status(ctx: typer.Context, timeout: float = typer.Option(1.0, min=0.1, help="seconds to wait for replies")) -> None:
    """List the live services of the rig (liveliness tokens) with their counters."""
    from eha.client import Unreachable, open_client, rig_overview

    tgt = target(ctx)
    try:
        with open_client(tgt.zenoh()) as session:
            alive, replies = rig_overview(session, tgt.keys, timeout)
    except Unreachable as exc:
        fail(str(exc))
    statuses = {s.instance: s for s in replies}
    if not alive:
        fail(f"no live services on rig {tgt.rig!r}")
    for name in alive:
        st = statuses.get(name)
        if st is None:
            typer.echo(f"{name:16s} alive (no status reply)")
            continue
        counters = ", ".join(f"{k}={v}" for k, v in sorted(st.counters.items()))
        typer.echo(f"{name:16s} alive  v{st.package_version}  up {st.uptime_s:8.1f} s  {counters}")


inject_app = typer.Typer(help="Inject plant faults into the simulator (acknowledged by it).", no_args_is_help=True)


@inject_app.command("leakage", context_settings=NUMBER_ARGUMENT)
def inject_leakage(
    ctx: typer.Context,
    lpm: float = typer.Argument(..., min=0.0, max=60.0, help="internal leakage flow [L/min]"),
    dp: float = typer.Option(3.0e6, "--dp", min=1.0e4, help="pressure difference at which that flow leaks [Pa]"),
) -> None:
    """Internal leakage, given as L/min at a stated pressure difference."""
    send(ctx, "sim", "fault", {"kind": "leakage", "lpm": lpm, "dp_pa": dp})


@inject_app.command("leakage-coeff", context_settings=NUMBER_ARGUMENT)
def inject_leakage_coeff(
    ctx: typer.Context, coeff: float = typer.Argument(..., min=0.0, max=1e-5, help="K_l [m^3/(s sqrt(Pa))]")
) -> None:
    """Internal leakage, given as the turbulent coefficient K_l of eq 14."""
    send(ctx, "sim", "fault", {"kind": "leakage", "coeff": coeff})


@inject_app.command("bulk-modulus", context_settings=NUMBER_ARGUMENT)
def inject_bulk_modulus(
    ctx: typer.Context, value: float = typer.Argument(..., min=1.0e7, max=1.0e10, help="effective bulk modulus [Pa]")
) -> None:
    """Change the effective bulk modulus (healthy 689e6 Pa)."""
    send(ctx, "sim", "fault", {"kind": "bulk_modulus", "value": value})


@inject_app.command("clear")
def inject_clear(ctx: typer.Context) -> None:
    """Remove leakage and restore the configured bulk modulus."""
    send(ctx, "sim", "fault", {"kind": "clear"})


def load(ctx: typer.Context, mass: float = typer.Argument(..., min=0.0, max=367.0, help="load mass [kg]")) -> None:
    """Set the simulator's load mass (0-367 kg)."""
    send(ctx, "sim", "load", {"mass": mass})


def arm(ctx: typer.Context) -> None:
    """Arm the actuator side's command guard (clears a latched trip)."""
    send(ctx, "actuator", "arm")


def disarm(ctx: typer.Context) -> None:
    """Disarm the actuator side: motor 0 V, solenoids off."""
    send(ctx, "actuator", "disarm")
