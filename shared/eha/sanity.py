"""Sanity of incoming samples, per source: sequence, time and physics (pure, time passed in).

Every consumer of a sample stream (controller, denoiser, fault detector) asks
the same questions before it lets a sample into its state:

* :class:`SourceSequence` -- is this sample the next one of its source? A
  repeated ``seq`` is a duplicate; a ``seq`` going backwards, or jumping
  forward by more than ``max_gap`` samples, or a sample time that does not fit
  its ``seq`` (going backwards, or off by more than ``max_time_jump_s``) is a **restart** of the source: the consumer resets its windows
  and carries on from this sample. It never waits for the sequence to "catch
  up" (one sample with ``seq = 2**62`` must not blind a consumer to the real
  stream that follows).
* :func:`implausible_reason` -- can the measured actuator have produced this
  sample? A pressure outside the transducer range, or a position step larger
  than the actuator can move in the elapsed periods, is a fault of the source:
  the sample is rejected and counted, and the reference stays the last
  plausible sample.
* :class:`FreshStatus` -- a fault status counts only while its producer is
  alive and its last message is younger than ``max_age_s`` (in the consumer's
  sample clock); a dead or silent detector never feeds a latch.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Verdict = Literal["first", "next", "gap", "duplicate", "restart"]

__all__ = ["SampleLimits", "SequenceSettings", "SourceSequence", "Plausibility", "FreshStatus",
           "bad_sample_reason", "implausible_reason", "plausible_samples", "Verdict"]


class SampleLimits(BaseModel):
    """Physical range of a raw sample; anything outside (or non-finite) is a bad sample."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    p_min: float = Field(-1.0e6, description="lowest plausible pressure [Pa]")
    p_max: float = Field(25.0e6, description="highest plausible pressure [Pa] (the transducer's range through "
                                             "the ADC: 3000 psi full scale reads up to about 25 MPa)")
    x_max: float = Field(1.0, gt=0, description="largest plausible |x| [m]")
    v_max: float = Field(0.5, gt=0, description="fastest plausible rod speed [m/s] (five times the profiles' "
                                                "0.1 m/s): a larger position step per period is a sensor fault")


class SequenceSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    max_gap: int = Field(1000, ge=1, description="a forward seq jump beyond this many samples is a restart")
    max_time_jump_s: float = Field(1.0, gt=0, description="a sample time off its seq by more than this "
                                                          "(or going backwards) is a restart of the source [s]; "
                                                          "generous, since a rig stamps samples with its clock")


def bad_sample_reason(p_a: float, p_b: float, x: float, limits: SampleLimits) -> str | None:
    """Why a raw sample is unusable (``"non_finite"`` or ``"out_of_range"``), or None if it is fine.

    Examples
    --------
    >>> lim = SampleLimits()
    >>> bad_sample_reason(0.55e6, 0.55e6, 0.1, lim) is None
    True
    >>> bad_sample_reason(float("nan"), 0.0, 0.0, lim), bad_sample_reason(30e6, 0.0, 0.0, lim)
    ('non_finite', 'out_of_range')
    """
    if not (math.isfinite(p_a) and math.isfinite(p_b) and math.isfinite(x)):
        return "non_finite"
    if not (limits.p_min <= p_a <= limits.p_max and limits.p_min <= p_b <= limits.p_max
            and abs(x) <= limits.x_max):
        return "out_of_range"
    return None


def plausible_samples(samples: Iterable, limits: SampleLimits, count: Callable[[str], None]) -> list:
    """The samples (anything with ``p_a``, ``p_b``, ``x``) that :func:`bad_sample_reason` finds fine, in order;
    each other one is counted, ``count("bad_samples")`` and ``count("bad:<reason>")``.

    Examples
    --------
    >>> from types import SimpleNamespace as S
    >>> events = []
    >>> good = plausible_samples([S(p_a=1e6, p_b=1e6, x=0.1), S(p_a=30e6, p_b=1e6, x=0.1)], SampleLimits(),
    ...                          events.append)
    >>> len(good), events
    (1, ['bad_samples', 'bad:out_of_range'])
    """
    good = []
    for s in samples:
        reason = bad_sample_reason(s.p_a, s.p_b, s.x, limits)
        if reason is None:
            good.append(s)
        else:
            count("bad_samples")
            count(f"bad:{reason}")
    return good


def implausible_reason(x: float, x_ref: float | None, periods: int, dt: float, limits: SampleLimits) -> str | None:
    """``"position_step"`` if the rod cannot have moved from ``x_ref`` to ``x`` in ``periods`` samples.

    Examples
    --------
    >>> lim = SampleLimits(v_max=0.5)
    >>> implausible_reason(0.1004, 0.1, 1, 1e-3, lim) is None   # 0.4 mm in 1 ms: 0.4 m/s
    True
    >>> implausible_reason(0.6, 0.1, 1, 1e-3, lim)              # the issue's x + 0.5 m
    'position_step'
    """
    if x_ref is None:
        return None
    # One encoder count of slack: quantisation alone must never look like a fault.
    if abs(x - x_ref) > limits.v_max * max(periods, 1) * dt + 1e-4:
        return "position_step"
    return None


@dataclass
class SourceSequence:
    """Sequence and time sanity of the streams of several sources.

    :meth:`check` returns a :data:`Verdict` for each sample; ``restart`` and
    ``gap`` are counted in :attr:`counters` (``restarts``, ``gaps``,
    ``duplicates``). The caller resets its windows on ``restart`` (and on
    ``gap`` if it needs uniform sampling) and drops a ``duplicate``.
    """

    settings: SequenceSettings = field(default_factory=SequenceSettings)
    counters: Counter = field(default_factory=Counter)
    _last: dict[str, tuple[int, float]] = field(default_factory=dict)

    def check(self, source: str, seq: int, t: float, dt: float) -> Verdict:
        last = self._last.get(source)
        if last is None:
            self._last[source] = (seq, t)
            return "first"
        last_seq, last_t = last
        if seq == last_seq:
            self.counters["duplicates"] += 1
            return "duplicate"
        step = seq - last_seq
        s = self.settings
        if (step < 0 or step > s.max_gap or not math.isfinite(t) or t < last_t
                or abs((t - last_t) - step * dt) > s.max_time_jump_s):
            self._last[source] = (seq, t)
            self.counters["restarts"] += 1
            return "restart"
        self._last[source] = (seq, t)
        if step > 1:
            self.counters["gaps"] += 1
            return "gap"
        return "next"

    def last(self, source: str) -> tuple[int, float] | None:
        """``(seq, t)`` of the last sample accepted from ``source``."""
        return self._last.get(source)

    def forget(self, source: str) -> None:
        self._last.pop(source, None)


@dataclass
class Plausibility:
    """Range and rate check of one actuator's samples against the last plausible one.

    A position step the rod cannot make is rejected; if it persists (``confirm``
    consecutive samples consistent with each other, e.g. a re-homed encoder or a
    reset simulator), the new position is accepted as a new start (``rebased``):
    the caller resets its velocity window. A one-sample spike never gets in.
    """

    limits: SampleLimits = field(default_factory=SampleLimits)
    confirm: int = 3
    counters: Counter = field(default_factory=Counter)
    _ref: tuple[int, float] | None = None  # (seq, x) of the last plausible sample
    _candidate: tuple[int, float, int] | None = None  # (seq, x, consistent samples) off the reference

    def check(self, seq: int, dt: float, p_a: float, p_b: float, x: float) -> tuple[bool, str]:
        """``(accepted, reason)``: reason "" (plausible), "rebased" (accepted, a new start) or why rejected."""
        reason = bad_sample_reason(p_a, p_b, x, self.limits)
        if reason is None and self._ref is not None:
            reason = implausible_reason(x, self._ref[1], seq - self._ref[0], dt, self.limits)
            if reason is not None:
                cand = self._candidate
                if cand is not None and implausible_reason(x, cand[1], seq - cand[0], dt, self.limits) is None:
                    self._candidate = cand = (seq, x, cand[2] + 1)
                else:
                    self._candidate = cand = (seq, x, 1)
                if cand[2] >= self.confirm:
                    self.counters["rebased"] += 1
                    self._ref, self._candidate = (seq, x), None
                    return True, "rebased"
        if reason is not None:
            self.counters[reason] += 1
            return False, reason
        self._ref, self._candidate = (seq, x), None
        return True, ""

    def restart(self) -> None:
        """Forget the reference (the source restarted: its next sample is a new start)."""
        self._ref = self._candidate = None


@dataclass
class FreshStatus:
    """The latest status of a producer, usable only while the producer is alive and recent.

    Times are the consumer's sample clock: :meth:`update` records when (in
    that clock) the status arrived, :meth:`get` asks at time ``t``.
    """

    max_age_s: float = 2.0
    counters: Counter = field(default_factory=Counter)
    alive: bool = False
    value: object | None = None
    _arrived: float = -math.inf

    def update(self, t: float, value: object) -> None:
        self.value, self._arrived = value, t

    def set_alive(self, alive: bool) -> None:
        if self.alive and not alive:
            self.counters["producer_lost"] += 1
        self.alive = alive

    def reason(self, t: float) -> str:
        """Why the status is unusable at ``t`` ("" if it is usable)."""
        if not self.alive:
            return "fault detector not alive"
        if self.value is None:
            return "no fault status yet"
        age = t - self._arrived
        if not 0.0 <= age <= self.max_age_s:
            return f"fault status {age:.1f} s old" if age > 0 else "fault status from before a clock restart"
        return ""

    def get(self, t: float) -> object | None:
        """The status if usable at ``t``, else None."""
        return self.value if not self.reason(t) else None

    def clear(self) -> None:
        self.value, self._arrived = None, -math.inf


#: Largest payload accepted per kind of message [bytes]. A larger one is refused before it is
#: copied out of the transport or decoded, counted as ``oversize:<key>`` (docs/robustness.md).
#: The largest sample in normal operation is a FaultStatus with its indicators (under 1 kB).
SAMPLE_PAYLOAD_LIMIT = 16 * 1024
#: Command requests carry a few arguments (a gain set, a profile path): under 2 kB in practice.
REQUEST_PAYLOAD_LIMIT = 64 * 1024
