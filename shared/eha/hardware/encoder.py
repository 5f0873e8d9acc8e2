"""x4 quadrature decoding of the arm encoder (Bourns EN, 256 cycles/rev, section 3.3).

Every edge of A or B is one count (4 per cycle). The decoder keeps the 2-bit
state ``(A << 1) | B`` and looks the transition up in a 16-entry table:
+1 / -1 for the four Gray-code neighbours in each direction, 0 for no change,
and *illegal* for a jump over one state (both lines changed between two
looks: an edge was missed). An illegal transition cannot be given a direction,
so it is counted as an error and the count is left alone; the position is
then off by two counts, which the error counter makes visible.

Counts become rod position through the linkage resolution at the piston,
0.03 mm per count (Table 3.3), the value the simulator quantises to.

References
----------
.. [1] Bourns, "EN Series Rotary Optical Encoder" datasheet: two channels in
   quadrature, 256 cycles per revolution.
.. [2] Thesis, Table 3.3: "4 x 256 or 0.03 mm".
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

ILLEGAL = 2
"""Table value of a transition that skips a state."""

# Forward (A leads B): 00 -> 10 -> 11 -> 01 -> 00. Index: (old << 2) | new.
_FORWARD = {(0b00, 0b10), (0b10, 0b11), (0b11, 0b01), (0b01, 0b00)}
TRANSITIONS: tuple[int, ...] = tuple(
    0 if old == new
    else 1 if (old, new) in _FORWARD
    else -1 if (new, old) in _FORWARD
    else ILLEGAL
    for old in range(4)
    for new in range(4)
)
"""Count change for each ``(old << 2) | new`` state pair (``ILLEGAL`` for a skipped state)."""


class EncoderSettings(BaseModel):
    """Encoder wiring and scale."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pin_a: int = Field(
        17, ge=0, le=53,
        description="BCM GPIO of channel A (header pin 11: the thesis's 'GPIO 11', docs/io_bridge.md)",
    )
    pin_b: int = Field(27, ge=0, le=53, description="BCM GPIO of channel B (header pin 13)")
    resolution: float = Field(0.03e-3, gt=0, description="rod travel per count, m (Table 3.3)")
    invert: bool = Field(False, description="count the other way (A and B swapped in the wiring)")


class QuadratureDecoder:
    """State-table x4 decoder.

    Feed it the levels of both lines whenever either changes
    (:meth:`update`), or each line's edges with their new level
    (:meth:`edge`); read :attr:`count` and :attr:`errors` from any thread
    (each is one integer, replaced atomically).

    Examples
    --------
    >>> d = QuadratureDecoder()
    >>> for a, b in [(1, 0), (1, 1), (0, 1), (0, 0), (0, 1)]:
    ...     d.update(a, b)
    >>> d.count, d.errors
    (3, 0)
    >>> d.update(1, 0)  # 01 -> 10 skips a state
    >>> d.count, d.errors
    (3, 1)
    """

    def __init__(self, a: int = 0, b: int = 0, invert: bool = False) -> None:
        self.state = (int(bool(a)) << 1) | int(bool(b))
        self.count = 0
        self.errors = 0
        self._sign = -1 if invert else 1

    def update(self, a: int, b: int) -> None:
        """The lines now read ``a``, ``b``."""
        new = (int(bool(a)) << 1) | int(bool(b))
        step = TRANSITIONS[(self.state << 2) | new]
        self.state = new
        if step == ILLEGAL:
            self.errors += 1
        elif step:
            self.count += self._sign * step

    def edge(self, line: int, level: int) -> None:
        """Line ``line`` (0: A, 1: B) changed to ``level``; the other line is as last seen.

        This is the form for edge callbacks that report the new level of one
        line: reading the other line in the callback would race with its own
        pending edge. An edge to the level the line already has means the
        opposite edge was missed (a pair collapsed; the count is unaffected)
        and is counted as an error.
        """
        bit = 1 if line == 0 else 0
        new = (self.state & ~(1 << bit)) | (int(bool(level)) << bit)
        if new == self.state:
            self.errors += 1
            return
        self.update(new >> 1, new & 1)

    def reset(self, count: int = 0) -> None:
        """Set the count (homing); the error counter is kept."""
        self.count = count

