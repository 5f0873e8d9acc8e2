"""The command guard between the network and anything that moves the machine.

The actuator side (the Raspberry Pi I/O bridge, or the simulator standing in
for it) passes every received command through a :class:`CommandGuard`:

* it starts **disarmed**: outputs are motor 0 V, both solenoids off;
* :meth:`CommandGuard.arm` is an explicit act (``eha arm``, or the controller
  starting a run);
* a command with both solenoids energised is rejected; a motor voltage beyond
  the limit is clamped; both are counted;
* freshness: a command names the sample it answers (its ``reply_to``), and
  the actuator side passes that sample's time ``sample_t``. A command that
  answers a sample older than ``timeout_s`` when it arrives is **stale**: it
  is rejected (``rejected_stale``), neither applied nor renewing the watchdog;
  so is a command that names no sample (``rejected_undated``: its age cannot
  be known) and one answering an older sample than the command it would
  replace (``rejected_superseded``: a reordered answer must not undo a newer
  one). The watchdog counts from the newest accepted command's *sample* time
  (or from the arm), not from its arrival;
* if no fresh valid command has been accepted for ``timeout_s``, the guard **trips**:
  outputs go to the safe state and stay there (latched) until re-armed. So
  whatever the guard outputs at ``t`` is either the safe state or a command
  computed from a sample taken no earlier than ``t - timeout_s``;
* lifecycle: disarmed -> :meth:`~CommandGuard.arm` -> armed -> (watchdog,
  :meth:`~CommandGuard.trip`) -> tripped. Tripped is latched: commands are
  ignored until the guard is armed again. :meth:`~CommandGuard.disarm` from
  any state is the acknowledgement: the guard reports disarmed and *not*
  tripped, so a stale trip cannot be mistaken for one of the next run; the
  reason of the last trip stays readable as history (``last_trip``). An arm,
  after a trip or not, starts clean: no command held, the watchdog counting
  from the arm;
* it belongs to whoever armed it: the arming request may carry a ``nonce``
  (the controller instance's), and from then on only commands echoing that
  nonce are accepted; any other is rejected and counted (``rejected_foreign``).
  While armed and not tripped, an arm with a different nonce is refused, so a
  second controller started by mistake cannot take over or fight the first.
  Disarming is always allowed: it is the safe direction.

Time is passed in (the actuator side's sample clock); the guard never reads a clock.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from pydantic import BaseModel, ConfigDict, Field


class GuardSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    u_limit: float = Field(default=6.4, gt=0, le=10.0, description="motor command bound [V]")
    timeout_s: float = Field(default=0.05, gt=0, description="freshness budget: a command answering an older "
                             "sample is rejected; trip when the newest accepted one answers an older sample [s]")


@dataclass(frozen=True)
class GuardOutput:
    u: float
    sol_y: bool
    sol_z: bool
    armed: bool
    tripped: bool
    reason: str
    last_trip: str = ""


SAFE = (0.0, False, False)


@dataclass
class CommandGuard:
    settings: GuardSettings = field(default_factory=GuardSettings)
    armed: bool = False
    tripped: bool = False
    reason: str = "not armed"
    counters: Counter = field(default_factory=Counter)
    _fresh_t: float = -math.inf  # the arm, or the sample time of the newest accepted command
    _command: tuple[float, bool, bool] = SAFE
    _command_sample_t: float = -math.inf
    owner: str | None = None
    #: Reason of the most recent trip (history: kept through disarm and re-arm until the next trip).
    last_trip: str = ""

    def arm(self, t: float, nonce: str | None = None) -> bool:
        """Clear a trip and accept commands echoing ``nonce``; the first must arrive within the timeout.

        Returns False (and changes nothing) if the guard is armed, not tripped,
        and owned by a different nonce.
        """
        if self.armed and not self.tripped and nonce != self.owner:
            self.counters["arm_refused_owned"] += 1
            return False
        self.armed, self.tripped, self.reason, self.owner = True, False, "", nonce
        self._fresh_t = t
        self._command, self._command_sample_t = SAFE, -math.inf
        self.counters["armed"] += 1
        return True

    def trip(self, reason: str) -> None:
        """Force the safe state now (latched), e.g. when a lock-step command never came."""
        if self.armed and not self.tripped:
            self.tripped, self.reason, self.last_trip, self._command = True, reason, reason, SAFE
            self.counters["trips"] += 1

    def disarm(self, reason: str = "disarmed") -> None:
        """Go to the safe state, not armed; from a trip this acknowledges it (``last_trip`` keeps why)."""
        if self.tripped:
            self.counters["trips_acknowledged"] += 1
        self.armed, self.tripped, self.reason, self._command, self.owner = False, False, reason, SAFE, None

    def foreign(self, nonce: str | None) -> bool:
        """Whether a command with ``nonce`` is from someone other than the armer (counted if so)."""
        if self.armed and nonce != self.owner:
            self.counters["rejected_foreign"] += 1
            return True
        return False

    def accept(self, t: float, u: float, sol_y: bool, sol_z: bool, nonce: str | None = None,
               sample_t: float | None = None) -> bool:
        """Offer a command received at time ``t`` carrying ``nonce``; return whether it was accepted.

        ``sample_t`` is the time (on the same clock as ``t``) of the sample the
        command answers; None when the command names none or the actuator side
        no longer knows that sample.
        """
        if not math.isfinite(u):
            self.counters["rejected_nonfinite"] += 1
            return False
        if sol_y and sol_z:
            self.counters["rejected_both_solenoids"] += 1
            return False
        if not self.armed or self.tripped:
            self.counters["ignored_not_armed"] += 1
            return False
        if nonce != self.owner:
            # Not from the instance that armed the guard: it neither moves the machine nor feeds the watchdog.
            self.counters["rejected_foreign"] += 1
            return False
        if sample_t is None or math.isnan(sample_t):
            self.counters["rejected_undated"] += 1
            return False
        if t - sample_t > self.settings.timeout_s:
            # Computed from a state of the machine older than the budget: not a fresh command.
            self.counters["rejected_stale"] += 1
            return False
        if sample_t < self._command_sample_t:
            self.counters["rejected_superseded"] += 1
            return False
        limit = self.settings.u_limit
        if abs(u) > limit:
            self.counters["clamped"] += 1
            u = math.copysign(limit, u)
        self._command, self._command_sample_t = (u, bool(sol_y), bool(sol_z)), sample_t
        # An answer to a sample from before the arm is fresh, but the watchdog never runs backwards.
        self._fresh_t = max(self._fresh_t, sample_t)
        self.counters["accepted"] += 1
        return True

    def output(self, t: float) -> GuardOutput:
        """What to apply at time ``t``: the last accepted command, or the safe state."""
        if self.armed and not self.tripped and t - self._fresh_t > self.settings.timeout_s:
            self.trip(f"no valid command for {t - self._fresh_t:.3f} s")
        if not self.armed or self.tripped:
            return GuardOutput(*SAFE, armed=self.armed, tripped=self.tripped, reason=self.reason,
                               last_trip=self.last_trip)
        return GuardOutput(*self._command, armed=True, tripped=False, reason="", last_trip=self.last_trip)
