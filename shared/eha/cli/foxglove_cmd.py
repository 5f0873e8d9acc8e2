"""``eha foxglove``: run the Foxglove bridge (service ``foxglove``) in the foreground."""

from __future__ import annotations

import json
from typing import Optional

import typer

from eha.cli.common import target


def foxglove(
    ctx: typer.Context,
    port: int = typer.Option(8765, min=0, max=65535, help="WebSocket port (Foxglove: ws://HOST:PORT)"),
    host: str = typer.Option("127.0.0.1", help="address to bind (0.0.0.0: reachable from other machines)"),
    every: Optional[list[str]] = typer.Option(
        None, "--every", help="downsample STREAM=N: forward only seq multiples of N (repeatable)"),
) -> None:
    """Serve the rig's streams, statuses and liveliness to Foxglove over WebSocket until interrupted."""
    from eha.services.foxglove.service import main

    tgt = target(ctx)
    ratios: dict[str, int] = {}
    for item in every or []:
        name, sep, n = item.partition("=")
        if not sep or not n.isdigit():
            raise typer.BadParameter(f"{item!r}: use STREAM=N, e.g. sensor_raw=10", param_hint="--every")
        ratios[name] = int(n)
    argv = ["--connect", tgt.hub, "--rig", tgt.rig, "--set", f"port={port}", "--set", f"host={host}"]
    if ratios:
        argv += ["--set", f"every={json.dumps(ratios)}"]
    raise typer.Exit(main(argv))
