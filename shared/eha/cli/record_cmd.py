"""``eha record``: start and stop the recorder service, inspect and export recordings.

``start`` and ``stop`` talk to a running recorder (``eha up`` starts one, idle);
``info`` and ``export`` work on a recording offline: a CSV directory
(:mod:`eha.recording`), an MCAP file (:mod:`eha.recording_mcap`) or an NPZ
file (:mod:`eha.recordings`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from eha.cli.commands import send
from eha.cli.common import fail

app = typer.Typer(help="Record rig streams (recorder service) and export recordings.", no_args_is_help=True)


@app.command("start")
def start(
    ctx: typer.Context,
    path: Path = typer.Argument(..., help="new or empty directory on the recorder's machine (made absolute here)"),
    stream: Optional[list[str]] = typer.Option(
        None, "--stream", "-s", help="stream to record (repeatable), e.g. sensor_raw; default: the recorder's list"),
    format: Optional[str] = typer.Option(
        None, "--format", "-f", help="csv (a directory) or mcap (one PATH.mcap file); default: the recorder's"),
) -> None:
    """Start recording into PATH."""
    args: dict = {"path": str(path.expanduser().absolute())}
    if stream:
        args["streams"] = list(stream)
    if format:
        args["format"] = format
    send(ctx, "recorder", "start", args)


@app.command("stop")
def stop(ctx: typer.Context) -> None:
    """Stop recording: flush, close, and print the counts per stream."""
    ack = send(ctx, "recorder", "stop", timeout=10.0)
    dropped = ack.state.get("dropped", {})
    for name, n in ack.state.get("counts", {}).items():
        typer.echo(f"  {name:18s} {n:9d}" + (f"  ({dropped[name]} dropped)" if dropped.get(name) else ""))


@app.command("info")
def info(path: Path = typer.Argument(..., help="recording: CSV directory, .mcap or .npz")) -> None:
    """Print a recording's manifest: streams, counts, time spans, drops."""
    from eha.recordings import detect_format, manifest_of

    try:
        fmt = detect_format(path)
        manifest = manifest_of(path)
    except (OSError, ValueError) as exc:
        fail(f"cannot read the manifest of {path}: {exc}", code=2)
    state = "complete" if manifest.complete else "INCOMPLETE (still recording, or the recorder died)"
    typer.echo(f"{fmt} recording of rig {manifest.rig}, {manifest.started} .. {manifest.ended or '?'}, {state}")
    for name, s in manifest.streams.items():
        span = f"t {s.first_t:.3f} .. {s.last_t:.3f} s" if s.count else "empty"
        typer.echo(f"  {name:18s} {s.count:9d} rows  {s.dropped:6d} dropped  {span}  ({s.schema_} v{s.version})")


@app.command("export")
def export(
    path: Path = typer.Argument(..., help="recording: CSV directory, .mcap or .npz"),
    stream: Optional[str] = typer.Argument(
        None, help="one stream (e.g. sensor_raw) in the layout `eha denoise` reads; omit to convert the recording"),
    output: Path = typer.Option(
        ..., "-o", "--output",
        help="with STREAM: .csv or .npy, time column t first; without: .mcap, .npz or a new CSV directory"),
    column: Optional[list[str]] = typer.Option(
        None, "--column", "-c", help="with STREAM: numeric column (repeatable); default every float column"),
) -> None:
    """Convert a recording between CSV directory, MCAP and NPZ (losslessly), or export one stream for `eha denoise`."""
    if stream is None:
        from eha.recordings import convert, detect_format, target_format

        if column:
            fail("--column needs a STREAM", code=2)
        try:
            manifest = convert(path, output)
            src = detect_format(path)
        except (OSError, KeyError, ValueError) as exc:
            fail(f"cannot convert {path} to {output}: {exc}", code=2)
        total = sum(s.count for s in manifest.streams.values())
        typer.echo(f"{src} -> {target_format(output)}: {total} messages of {len(manifest.streams)} streams -> {output}")
        return
    from eha.recording import export_stream

    try:
        names = export_stream(path, stream, output, list(column) if column else None)
    except (OSError, KeyError, ValueError) as exc:
        fail(str(exc), code=2)
    typer.echo(f"{stream}: {', '.join(names)} -> {output}")
