"""``eha replay``: publish a recording (CSV directory, .mcap or .npz) back onto a rig's keys."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from eha.cli.common import fail, target


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise typer.BadParameter(f"speed is a number > 0 or 'max', not {text!r}") from None
    if not value > 0:
        raise typer.BadParameter(f"speed must be > 0, got {text}")
    return value


def replay(
    ctx: typer.Context,
    recording: Path = typer.Argument(..., help="recording: CSV directory, .mcap or .npz"),
    speed: str = typer.Option("1", "--speed", help="1 = original timing, N = N times faster, max = no waiting "
                              "(lossless: the publishers block while a consumer's queue is full)"),
    streams: Optional[list[str]] = typer.Option(
        None, "--streams", "-s", help="streams to publish, comma-separated or repeated; default every recorded one"),
    start: Optional[float] = typer.Option(None, "--from", help="first sample time to publish [s]"),
    end: Optional[float] = typer.Option(None, "--to", help="last sample time to publish [s]"),
) -> None:
    """Publish a recording on the rig's keys (source 'replay:<recorded source>'), in sample-time order."""
    from eha.client import Unreachable, open_client
    from eha.messages import STREAMS
    from eha.recordings import iter_messages, manifest_of
    from eha.replay import replay as run_replay

    pace = _speed(speed)
    try:
        manifest = manifest_of(recording)
    except (OSError, ValueError) as exc:
        fail(f"cannot read {recording}: {exc}", code=2)
    wanted = [s for item in streams or [] for s in item.split(",") if s] or [s for s in manifest.streams if s in STREAMS]
    missing = [s for s in wanted if s not in manifest.streams]
    if missing:
        fail(f"not in {recording}: {missing}; recorded: {', '.join(manifest.streams)}", code=2)
    tgt = target(ctx)

    def progress(result) -> None:
        typer.echo(f"  {sum(result.published.values()):9d} messages, {result.span_s:8.2f} s of samples "
                   f"in {result.wall_s:7.2f} s", err=True)

    try:
        with open_client(tgt.zenoh()) as session:
            messages = ((n, m) for n, m in iter_messages(recording, wanted)
                        if (start is None or m.t >= start) and (end is None or m.t <= end))
            result = run_replay(session, tgt.keys, messages, pace, progress=progress)
    except Unreachable as exc:
        fail(str(exc))
    for name, n in result.published.items():
        typer.echo(f"  {name:18s} {n:9d}")
    typer.echo(f"replayed {sum(result.published.values())} messages ({result.span_s:.2f} s of samples) "
               f"in {result.wall_s:.2f} s onto rig {tgt.rig}")
