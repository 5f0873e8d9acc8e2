"""``eha record``: start and stop the recorder service, inspect and export recordings.

``start`` and ``stop`` talk to a running recorder (``eha up`` starts one, idle);
``info`` and ``export`` work on a recording directory offline (format:
:mod:`eha.recording`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from eha.cli.commands import send
from eha.cli.common import fail
from eha.recording import export_stream, read_manifest

app = typer.Typer(help="Record rig streams (recorder service) and export recordings.", no_args_is_help=True)


@app.command("start")
def start(
    ctx: typer.Context,
    path: Path = typer.Argument(..., help="new or empty directory on the recorder's machine (made absolute here)"),
    stream: Optional[list[str]] = typer.Option(
        None, "--stream", "-s", help="stream to record (repeatable), e.g. sensor_raw; default: the recorder's list"),
) -> None:
    """Start recording into PATH."""
    args: dict = {"path": str(path.expanduser().absolute())}
    if stream:
        args["streams"] = list(stream)
    send(ctx, "recorder", "start", args)


@app.command("stop")
def stop(ctx: typer.Context) -> None:
    """Stop recording: flush, close, and print the counts per stream."""
    ack = send(ctx, "recorder", "stop", timeout=10.0)
    dropped = ack.state.get("dropped", {})
    for name, n in ack.state.get("counts", {}).items():
        typer.echo(f"  {name:18s} {n:9d}" + (f"  ({dropped[name]} dropped)" if dropped.get(name) else ""))


@app.command("info")
def info(path: Path = typer.Argument(..., help="recording directory")) -> None:
    """Print a recording's manifest: streams, counts, time spans, drops."""
    try:
        manifest = read_manifest(path)
    except (OSError, ValueError) as exc:
        fail(f"cannot read the manifest of {path}: {exc}", code=2)
    state = "complete" if manifest.complete else "INCOMPLETE (still recording, or the recorder died)"
    typer.echo(f"rig {manifest.rig}, {manifest.started} .. {manifest.ended or '?'}, {state}")
    for name, s in manifest.streams.items():
        span = f"t {s.first_t:.3f} .. {s.last_t:.3f} s" if s.count else "empty"
        typer.echo(f"  {name:18s} {s.count:9d} rows  {s.dropped:6d} dropped  {span}  ({s.schema_} v{s.version})")


@app.command("export")
def export(
    path: Path = typer.Argument(..., help="recording directory"),
    stream: str = typer.Argument(..., help="stream name, e.g. sensor_raw"),
    output: Path = typer.Option(..., "-o", "--output", help=".csv or .npy; time column t first"),
    column: Optional[list[str]] = typer.Option(
        None, "--column", "-c", help="numeric column (repeatable); default every float column"),
) -> None:
    """Export one stream in the layout `eha denoise` reads."""
    try:
        names = export_stream(path, stream, output, list(column) if column else None)
    except (OSError, KeyError, ValueError) as exc:
        fail(str(exc), code=2)
    typer.echo(f"{stream}: {', '.join(names)} -> {output}")
