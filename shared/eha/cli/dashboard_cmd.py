"""``eha dashboard`` (the live web page) and ``eha watch`` (the same essentials in a terminal)."""

from __future__ import annotations

import threading
import time

import typer

from eha.cli.common import fail, target


def _http_address(listen: str) -> str:
    address = listen.removeprefix("http://").rstrip("/")
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise typer.BadParameter(f"{listen!r} must look like 127.0.0.1:8050", param_hint="--listen")
    return address


def dashboard(
    ctx: typer.Context,
    listen: str = typer.Option("127.0.0.1:8050", "--listen", help="HOST:PORT to serve the page on "
                               "(loopback by default; 0.0.0.0:8050 shows it to the lab network)"),
    operator: bool = typer.Option(False, "--operator", help="offer operator actions (inject a fault, set the "
                                  "load, maintenance done, arm/disarm, recording), each behind a confirmation"),
    overrides: list[str] = typer.Option([], "--set", metavar="KEY=VALUE", help="dashboard setting, e.g. frame_hz=10"),
) -> None:
    """Serve a live web page of the rig: signals, fault detection, guard, services, events.

    Read-only unless started with --operator. Stop it with Ctrl-C; the rig keeps running.
    On a secure hub (--secure-dir) it authenticates as viewer, or as operator with --operator,
    unless --user names another role.
    """
    from eha.services.dashboard.service import main

    tgt = target(ctx)
    address = _http_address(listen)
    argv = ["--connect", tgt.hub, "--rig", tgt.rig, "--set", f"http={address}",
            "--set", f"operator={'true' if operator else 'false'}"]
    if tgt.secure_dir is not None:
        from eha.security import session_overrides

        if not tgt.secure_host:
            raise typer.BadParameter("--secure-dir needs --secure-host (this machine's certificate name)")
        # The CLI's default user is operator: a dashboard takes its role from --operator instead.
        # (typer vendors click: its ParameterSource is compared by name.)
        source = ctx.find_root().get_parameter_source("user")
        explicit = source is not None and source.name != "DEFAULT"
        argv += session_overrides(tgt.secure_dir, tgt.secure_host, tgt.user if explicit else None)
    for item in overrides:
        argv += ["--set", item]
    typer.echo(f"dashboard of rig {tgt.rig!r} ({'operator' if operator else 'read-only'}): http://{address}/")
    raise typer.Exit(main(argv))


def watch(
    ctx: typer.Context,
    rate: float = typer.Option(4.0, min=0.5, max=10.0, help="screen refreshes per second"),
    once: float = typer.Option(None, "--once", min=0.1, help="gather for this many seconds, print one frame, exit"),
) -> None:
    """The dashboard's essentials in the terminal (for an SSH session on the Pi); Ctrl-C quits."""
    from rich.console import Console
    from rich.live import Live

    from eha.client import Unreachable, open_client
    from eha.services.dashboard.ingest import Ingest
    from eha.services.dashboard.state import DashState
    from eha.services.dashboard.terminal import render

    tgt = target(ctx)
    state, lock, stop = DashState(span_s=60.0), threading.Lock(), threading.Event()
    console = Console()
    try:
        with open_client(tgt.zenoh()) as session:
            ingest = Ingest(session, tgt.keys, state, lock, ingest_hz=20.0)
            declared = ingest.declare()
            workers = [threading.Thread(target=fn, args=(stop,), daemon=True)
                       for fn in (ingest.decode_loop, ingest.status_loop)]
            for w in workers:
                w.start()

            def frame():
                with lock:
                    return render(state, time.time(), rig=tgt.rig, hub=tgt.hub)

            try:
                if once is not None:
                    stop.wait(once)
                    console.print(frame())
                else:
                    with Live(frame(), console=console, refresh_per_second=rate, screen=False) as live:
                        while not stop.wait(1.0 / rate):
                            live.update(frame())
            except KeyboardInterrupt:
                pass
            finally:
                stop.set()
                for w in workers:
                    w.join(timeout=2.0)
                for entity in declared:
                    entity.undeclare()
    except Unreachable as exc:
        fail(str(exc))
