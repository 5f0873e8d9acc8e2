"""The controller's operating modes, importable without the numerics (the CLI lists them in its help)."""

from __future__ import annotations

CLOSED_LOOP_MODES = ("reference", "joystick-reference")
MODES: tuple[str, ...] = ("idle", "input", "reference", "joystick-input", "joystick-reference")
