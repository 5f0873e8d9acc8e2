"""The terminal view of ``eha watch``: one rich renderable from a :class:`DashState` (pure)."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

from .state import DashState


def _fmt(value: float | None, fmt: str, scale: float = 1.0) -> str:
    return "–" if value is None else format(value * scale, fmt)


def _values(s: dict[str, Any]) -> Table:
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    c, p, f, g = s.get("control"), s.get("sensor"), s.get("fault"), s.get("guard")
    if c:
        table.add_row("t", f"{c['t']:.3f} s  (mode {c['mode']}{', ' + c['profile'] if c['profile'] else ''})")
        table.add_row("velocity / ref", f"{c['velocity']:+.4f} / {c['reference']:+.4f} m/s")
        table.add_row("motor u", f"{c['u']:+.2f} V   solenoids Y {'on' if c['sol_y'] else 'off'}, "
                      f"Z {'on' if c['sol_z'] else 'off'}")
        latch = Text(f"closed, DoF_set {c['dof_set']:.3f}", style="bold red") if c["latched"] else Text("open")
        table.add_row("latch", latch)
        table.add_row("arbiter w_F", f"{c['w_f']:.3f}")
    if p:
        table.add_row("rod position", f"{p['x'] * 1e3:.2f} mm")
        table.add_row("P_A / P_B", f"{p['p_a'] / 1e6:.3f} / {p['p_b'] / 1e6:.3f} MPa")
    if f:
        style = "bold red" if f["detected"] else ""
        table.add_row("Degree of Fault", Text(f"{f['dof']:.3f}  {'DETECTED ' if f['detected'] else ''}"
                                              f"{f['fault_type']}{' (dormant)' if f['dormant'] else ''}", style=style))
        table.add_row("decidable", Text(("yes" if f["decidable"] else f"undecidable: {f['reason']}")
                                        + f"  ({100 * f['decidable_fraction']:.1f} % of decisions)",
                                        style="" if f["decidable"] else "bold yellow"))
        table.add_row("leak estimate", f"{_fmt(f['leak_lpm'], '.2f')} L/min "
                      f"(threshold {_fmt(s.get('threshold_lpm'), '.2f')})")
        table.add_row("bulk modulus", f"{_fmt(f['bulk_modulus_mpa'], '.0f')} MPa")
    if g:
        text = (Text(f"TRIPPED: {g['reason']}", style="bold red") if g["tripped"]
                else Text("armed", style="green") if g["armed"] else Text(f"disarmed {g['reason']}".rstrip()))
        table.add_row("guard", text)
    late = s.get("late_rate")
    table.add_row("late commands", "–" if late is None else f"{100 * late:.3f} % of accepted")
    return table


def _services(s: dict[str, Any]) -> Table:
    table = Table(title="services", title_justify="left", box=None)
    for col in ("service", "state", "uptime", "counters"):
        table.add_column(col)
    for name, v in s["services"].items():
        state = Text("alive", style="green") if v["alive"] else Text("GONE", style="bold red")
        counters = ", ".join(f"{k}={n}" for k, n in sorted(v["counters"].items())
                             if not k.startswith(("received:", "commands_declared")))
        uptime = "" if v["uptime_s"] is None else f"{v['uptime_s']:.0f} s"
        table.add_row(name, state, uptime, counters[:120])
    return table


def render(state: DashState, wall: float, rig: str, hub: str, events: int = 8) -> Group:
    """Everything ``eha watch`` shows at wall time ``wall``: values, services, the last ``events`` events."""
    s = state.summary(wall)
    head = Text(f"eha watch  rig {rig}  hub {hub}", style="bold")
    parts: list[Any] = [head]
    if not s["running"]:
        parts.append(Text(f"No rig is running: no service of rig {rig!r} is alive and no sample has arrived.",
                          style="bold yellow"))
    parts += [_values(s), _services(s)]
    log = Table(title="events", title_justify="left", box=None, show_header=False)
    log.add_column()
    for e in state.events[-events:][::-1]:
        stamp = time.strftime("%H:%M:%S", time.localtime(e["wall"]))
        sample_t = "" if e["t"] is None else f" t={e['t']:.2f} s"
        log.add_row(f"{stamp}{sample_t}  {e['text']}")
    parts.append(log)
    return Group(*parts)
