"""Output ramp after arming: the first commands of a run start at 0 V (pure, time passed in).

Re-arming after a trip or an outside disarm must not apply what a loop had
wound up before (issue 11: 6.4 V at once). The controller starts every run
from the measured state with its integrators reset, and bounds the motor
command by ``u_limit * (t - t0) / ramp_s`` until the ramp is over.
"""

from __future__ import annotations

import math


class OutputRamp:
    """Bound ``|u|`` by a limit rising linearly from 0 at :meth:`start` to ``u_limit`` after ``ramp_s``.

    Examples
    --------
    >>> r = OutputRamp(ramp_s=0.25, u_limit=6.4)
    >>> r.start(1.0)
    >>> r.limit(1.0, 5.0), r.limit(1.125, 5.0), r.limit(1.125, -5.0), r.limit(2.0, 5.0)
    (0.0, 3.2, -3.2, 5.0)
    """

    def __init__(self, ramp_s: float, u_limit: float) -> None:
        self.ramp_s, self.u_limit = float(ramp_s), float(u_limit)
        self._t0: float | None = None

    def start(self, t: float) -> None:
        self._t0 = t

    def limit(self, t: float, u: float) -> float:
        if self._t0 is None or self.ramp_s <= 0.0:
            return u
        frac = (t - self._t0) / self.ramp_s
        if frac >= 1.0:
            self._t0 = None  # ramp over: no further cost per sample
            return u
        bound = self.u_limit * max(frac, 0.0)
        return math.copysign(min(abs(u), bound), u) if bound > 0.0 else 0.0
