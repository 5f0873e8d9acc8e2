"""Operating the controller: ``eha mode``, ``eha profile``, ``eha gains``, ``eha maintenance``, ``eha joystick``.

Every command is a request to the controller service, printed with its
acknowledgement (exit code 1 if refused or unanswered).  The virtual joystick
publishes :class:`~eha.messages.JoystickSample` on ``operator/joystick``:

    eha mode joystick-reference
    eha joystick script trace.csv --rate 100     # time,value rows, value in [-1, 1]
    eha joystick keys                            # arrows / + - step, space centres, q quits

The key handling is the pure function :func:`apply_key`; the terminal loop
around it only reads keys and publishes the value at a fixed rate.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from eha.cli.commands import send
from eha.cli.common import fail, target
from eha.control.modes import MODES

__all__ = ["apply_key", "gains", "joystick_app", "maintenance", "mode", "profile", "read_trace"]


def mode(ctx: typer.Context, name: str = typer.Argument(..., metavar="MODE", help=" | ".join(MODES))) -> None:
    """Switch the controller's operating mode (bumpless mid-run; idle stops and disarms)."""
    if name not in MODES:
        raise typer.BadParameter(f"{name!r} is not one of {', '.join(MODES)}", param_hint="MODE")
    send(ctx, "control", "mode", {"mode": name})


def profile(ctx: typer.Context, name: str = typer.Argument(..., help="profile name or time,velocity CSV")) -> None:
    """Select the reference profile of the input/reference modes."""
    spec = name
    if name.lower().endswith(".csv"):
        path = Path(name)
        if not path.is_file():
            raise typer.BadParameter(f"no such file {name!r}", param_hint="NAME")
        spec = str(path.resolve())  # the service may run in another directory
    send(ctx, "control", "profile", {"profile": spec})


def gains(
    ctx: typer.Context,
    which: str | None = typer.Option(None, "--set", help="parameter set: pid | healthy | faulty"),
    controller: str | None = typer.Option(None, "--controller", help="controller kind: pid | fopid | ftc"),
    kp: float | None = typer.Option(None, "--kp", min=0.0),
    ki: float | None = typer.Option(None, "--ki", min=0.0),
    kd: float | None = typer.Option(None, "--kd", min=0.0),
    mu: float | None = typer.Option(None, "--mu", min=0.01, max=1.0, help="FOPID derivative order"),
    lam: float | None = typer.Option(None, "--lam", min=0.01, max=1.0, help="FOPID integral order"),
) -> None:
    """Change a parameter set (bumpless; unnamed values are kept) or the controller kind."""
    if (which is None) == (controller is None):
        raise typer.BadParameter("give exactly one of --set or --controller")
    if controller is not None:
        if controller not in ("pid", "fopid", "ftc"):
            raise typer.BadParameter(f"{controller!r} is not pid, fopid or ftc", param_hint="--controller")
        send(ctx, "control", "gains", {"set": "controller", "kind": controller})
        return
    if which not in ("pid", "healthy", "faulty"):
        raise typer.BadParameter(f"{which!r} is not pid, healthy or faulty", param_hint="--set")
    values = {k: v for k, v in (("kp", kp), ("ki", ki), ("kd", kd), ("mu", mu), ("lam", lam)) if v is not None}
    if which == "pid" and ({"mu", "lam"} & values.keys()):
        raise typer.BadParameter("the PID has no --mu/--lam", param_hint="--set")
    if not values:
        raise typer.BadParameter("give at least one of --kp --ki --kd --mu --lam")
    send(ctx, "control", "gains", {"set": which, **values})


def maintenance(ctx: typer.Context, what: str = typer.Argument(..., metavar="done", help="`done` after repair")) -> None:
    """After repair: clear the DoF_set latch and re-activate fault detection."""
    if what != "done":
        raise typer.BadParameter("the only maintenance action is `done`", param_hint="ACTION")
    send(ctx, "control", "maintenance")


# -- virtual joystick ------------------------------------------------------------

#: Keys understood by :func:`apply_key` (escape sequences of the arrow keys included).
KEY_UP = ("\x1b[A", "\x1b[C", "+", "=", "k", "l")
KEY_DOWN = ("\x1b[B", "\x1b[D", "-", "_", "j", "h")
KEY_CENTRE = (" ", "0")
KEY_QUIT = ("q", "Q", "\x03", "\x04")


def apply_key(value: float, key: str, step: float = 0.05) -> float | None:
    """Next joystick value after a key press; ``None`` means quit.

    Up/right arrow, ``+`` (``=``), ``k``/``l`` raise the axis by ``step``;
    down/left, ``-``, ``j``/``h`` lower it; space or ``0`` centres it; ``q``,
    Ctrl-C, Ctrl-D quit.  The value stays in ``[-1, 1]`` and lands exactly on
    multiples of ``step``; other keys leave it unchanged.

    Examples
    --------
    >>> v = apply_key(0.0, "+")
    >>> v, apply_key(v, "\\x1b[B"), apply_key(0.98, "+"), apply_key(0.4, " "), apply_key(0.4, "q")
    (0.05, 0.0, 1.0, 0.0, None)
    """
    if not 0.0 < step <= 1.0:
        raise ValueError(f"step must lie in (0, 1], got {step}")
    if key in KEY_QUIT:
        return None
    if key in KEY_CENTRE:
        return 0.0
    if key in KEY_UP:
        n = round(value / step) + 1
    elif key in KEY_DOWN:
        n = round(value / step) - 1
    else:
        return value
    return min(1.0, max(-1.0, round(n * step, 12)))


def read_trace(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``time,value`` rows (optional header) -> arrays; times start at 0 and increase, |value| <= 1."""
    import numpy as np

    from eha.control.profiles import read_two_columns

    data = np.array(read_two_columns(text, "joystick"), dtype=np.float64).reshape(-1, 2)
    if data.shape[0] < 2:
        raise ValueError("a joystick trace needs at least two rows")
    t, v = data[:, 0], data[:, 1]
    if not (np.all(np.isfinite(data)) and t[0] == 0.0 and np.all(np.diff(t) > 0)):
        raise ValueError("times must start at 0 and increase strictly; values must be finite")
    if np.max(np.abs(v)) > 1.0:
        raise ValueError("joystick values must lie in [-1, 1]")
    return t, v


joystick_app = typer.Typer(help="Virtual joystick: publish operator/joystick samples.", no_args_is_help=True)


class _Publisher:
    """Numbered JoystickSample puts on one session, with the stream's QoS (``eha.keys.STREAM_QOS``)."""

    def __init__(self, session, keys, source: str = "virtual-joystick") -> None:
        from eha.service import publisher_options

        self.pub = session.declare_publisher(keys.joystick, **publisher_options(keys, keys.joystick))
        self.source, self.seq = source, 0

    def put(self, t: float, value: float) -> None:
        from eha.codec import encode
        from eha.messages import JoystickSample

        self.pub.put(encode(JoystickSample(source=self.source, seq=self.seq, t=t, value=value)))
        self.seq += 1


@joystick_app.command("script")
def joystick_script(
    ctx: typer.Context,
    file: Path = typer.Argument(..., exists=True, dir_okay=False, help="CSV time,value (value in [-1, 1])"),
    rate: float = typer.Option(100.0, "--rate", min=1.0, max=2000.0, help="publish rate [Hz]"),
) -> None:
    """Publish a scripted trace, linearly interpolated, at a fixed rate; ends centred (0)."""
    import numpy as np

    from eha.client import Unreachable, open_client

    try:
        t, v = read_trace(file.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="FILE") from exc
    tgt = target(ctx)
    times = np.arange(0.0, t[-1] + 0.5 / rate, 1.0 / rate)
    values = np.interp(times, t, v)
    try:
        with open_client(tgt.zenoh()) as session:
            pub = _Publisher(session, tgt.keys)
            start = time.monotonic()
            for tk, vk in zip(times, values):
                delay = start + tk - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pub.put(float(tk), float(vk))
            pub.put(float(times[-1] + 1.0 / rate), 0.0)
    except Unreachable as exc:
        fail(str(exc))
    typer.echo(f"published {pub.seq} joystick samples over {times[-1]:.2f} s")


def _read_key(stream) -> str:
    ch = stream.read(1)
    if ch == "\x1b":
        ch += stream.read(2)
    return ch


@joystick_app.command("keys")
def joystick_keys(
    ctx: typer.Context,
    step: float = typer.Option(0.05, "--step", min=0.001, max=1.0, help="axis change per key press"),
    rate: float = typer.Option(50.0, "--rate", min=1.0, max=1000.0, help="publish rate [Hz]"),
) -> None:
    """Drive the axis from the keyboard (arrows or + -, space centres, q quits)."""
    import select
    import termios
    import tty

    from eha.client import Unreachable, open_client

    if not sys.stdin.isatty():
        fail("`eha joystick keys` needs a terminal")
    tgt = target(ctx)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    value = 0.0
    try:
        with open_client(tgt.zenoh()) as session:
            pub = _Publisher(session, tgt.keys)
            tty.setcbreak(fd)
            start = time.monotonic()
            typer.echo("arrows or + - move the axis, space centres, q quits")
            while True:
                ready, _, _ = select.select([sys.stdin], [], [], 1.0 / rate)
                if ready:
                    nxt = apply_key(value, _read_key(sys.stdin), step)
                    if nxt is None:
                        break
                    value = nxt
                    sys.stdout.write(f"\raxis {value:+.3f} ")
                    sys.stdout.flush()
                pub.put(time.monotonic() - start, value)
            pub.put(time.monotonic() - start, 0.0)  # leave the axis centred
    except Unreachable as exc:
        fail(str(exc))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
    typer.echo("\njoystick released (0)")
