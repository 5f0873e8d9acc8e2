"""Operator actions of the dashboard: a closed table from action name to the command it sends.

Only these requests can leave the dashboard, and only when it runs with
``--operator``.  Arguments are checked against the same bounds as the
``eha`` command line before anything is sent; what the service then answers
(acknowledgement or refusal) is shown verbatim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


class BadAction(ValueError):
    """An unknown action, or arguments outside its bounds (nothing was sent)."""


@dataclass(frozen=True)
class Action:
    label: str
    domain: str
    verb: str


ACTIONS: dict[str, Action] = {
    "inject_leakage": Action("inject internal leakage", "sim", "fault"),
    "inject_bulk_modulus": Action("change the bulk modulus", "sim", "fault"),
    "clear_fault": Action("clear the injected fault", "sim", "fault"),
    "set_load": Action("set the load mass", "sim", "load"),
    "maintenance_done": Action("maintenance done (clear the DoF_set latch)", "control", "maintenance"),
    "arm": Action("arm the actuator guard", "actuator", "arm"),
    "disarm": Action("disarm the actuator (motor 0 V, solenoids off)", "actuator", "disarm"),
    "record_start": Action("start recording", "recorder", "start"),
    "record_stop": Action("stop recording", "recorder", "stop"),
}


def _number(args: dict[str, Any], name: str, lo: float, hi: float, default: float | None = None) -> float:
    raw = args.get(name, default)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise BadAction(f"{name} must be a number, got {raw!r}") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise BadAction(f"{name} must lie in [{lo:g}, {hi:g}], got {value:g}")
    return value


def build_request(name: str, args: dict[str, Any]) -> tuple[str, str, dict[str, Any]]:
    """``(domain, verb, request args)`` for action ``name``; :class:`BadAction` if it cannot be sent."""
    if name not in ACTIONS:
        raise BadAction(f"unknown action {name!r}; one of {', '.join(ACTIONS)}")
    action = ACTIONS[name]
    if name == "inject_leakage":
        out = {"kind": "leakage", "lpm": _number(args, "lpm", 0.0, 60.0),
               "dp_pa": _number(args, "dp_pa", 1.0e4, 1.0e8, 3.0e6)}
    elif name == "inject_bulk_modulus":
        out = {"kind": "bulk_modulus", "value": _number(args, "value", 1.0e7, 1.0e10)}
    elif name == "clear_fault":
        out = {"kind": "clear"}
    elif name == "set_load":
        out = {"mass": _number(args, "mass", 0.0, 367.0)}
    elif name == "disarm":
        out = {"reason": "disarmed from the dashboard"}
    elif name == "record_start":
        path = args.get("path")
        if not isinstance(path, str) or not path.strip():
            raise BadAction("start recording needs a directory")
        out = {"path": path.strip()}
    else:
        out = {}
    return action.domain, action.verb, out
