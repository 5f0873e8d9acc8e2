"""The one exception family of the hardware layer: anything that makes a reading or an output untrustworthy."""

from __future__ import annotations


class HardwareError(RuntimeError):
    """A device failed or returned a value that must not be used; the bridge trips to its safe state."""
