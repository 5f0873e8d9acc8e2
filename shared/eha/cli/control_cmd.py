"""``eha control``: inspect the Oustaloup approximation used by the FOPID.

Example::

    eha control oustaloup --alpha 0.5 --wb 0.01 --wh 100 --order 2 --json
"""

from __future__ import annotations

import json
from typing import Optional

import typer

app = typer.Typer(help="Control-design utilities (Oustaloup approximation of s^alpha).")


@app.callback()
def _group() -> None:
    """Control-design utilities."""


@app.command()
def oustaloup(
    alpha: float = typer.Option(..., help="Fractional order in [-1, 1] (negative: integrator)."),
    wb: Optional[float] = typer.Option(None, help="Lower band edge in rad/s (default: the FOPID's)."),
    wh: Optional[float] = typer.Option(None, help="Upper band edge in rad/s (default: the 1 kHz loop's band)."),
    order: int = typer.Option(2, help="Order M (2-4): 2M+1 zero/pole pairs."),
    margin: float = typer.Option(1.0, help="Decades excluded at each band edge for the error."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Print gain, zeros, poles and the error against exact (j w)^alpha."""
    from eha.control.oustaloup import DEFAULT_WB, approximation_error, default_band, oustaloup_zpk

    wb = DEFAULT_WB if wb is None else wb
    wh = default_band(1000.0).wh if wh is None else wh
    if not -1.0 <= alpha <= 1.0:
        raise typer.BadParameter(f"must lie in [-1, 1], got {alpha}", param_hint="--alpha")
    if not wb > 0.0:
        raise typer.BadParameter(f"must be positive, got {wb}", param_hint="--wb")
    if not wh > wb:
        raise typer.BadParameter(f"must exceed --wb ({wb}), got {wh}", param_hint="--wh")
    if not 2 <= order <= 4:
        raise typer.BadParameter(f"must be 2, 3 or 4, got {order}", param_hint="--order")
    try:
        err = approximation_error(alpha, wb, wh, order, margin_decades=margin)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--margin") from exc
    zeros, poles, gain = oustaloup_zpk(alpha, wb, wh, order)
    result = {
        "alpha": alpha,
        "wb": wb,
        "wh": wh,
        "order": order,
        "gain": gain,
        "zeros": zeros.tolist(),
        "poles": poles.tolist(),
        "error": {
            "band": [err.w_lo, err.w_hi],
            "max_mag_db": err.mag_db,
            "max_phase_deg": err.phase_deg,
        },
    }
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"s^{alpha} on [{wb:g}, {wh:g}] rad/s, M = {order} ({2 * order + 1} pairs)")
    typer.echo(f"gain   {gain:.6g}")
    typer.echo("zeros  " + " ".join(f"{z:.6g}" for z in zeros))
    typer.echo("poles  " + " ".join(f"{p:.6g}" for p in poles))
    typer.echo(
        f"error over [{err.w_lo:.4g}, {err.w_hi:.4g}] rad/s: "
        f"max |mag| {err.mag_db:.4f} dB, max |phase| {err.phase_deg:.3f} deg"
    )
