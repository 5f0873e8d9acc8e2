"""Publish a recording back onto the bus: original timing, faster, or as fast as the consumers take it.

:func:`replay` takes the messages of a recording in sample-time order
(:func:`eha.recordings.iter_messages`) and puts each on its stream's key of
the target rig, with ``seq`` and ``t`` unchanged and ``source`` prefixed by
``replay:`` so that every consumer (and a recorder) can tell replayed data
from live data. The samples of ``sensor_raw`` are also published again in
blocks on ``sensor/block``, as the actuator side does (:mod:`eha.blocks`): the
denoiser and the fault detector subscribe to those.

Timing: message ``i`` is published when the wall clock has advanced by
``(t_i - t_0) / speed`` since the first; ``speed=None`` (``--speed max``)
publishes without waiting. Samples are not lost at any speed because the
publishers use Zenoh's congestion control ``BLOCK`` (reliable, not express):
a put waits while the transport's queue towards a slow subscriber is full,
and a subscriber that drains a bounded FIFO channel (the fault detector,
the denoiser) blocks its transport when the FIFO is full, so the pressure
reaches the replay instead of dropping samples. A subscriber that drops on
its own (a ring channel, a counted backlog limit) is not slowed down; its
drop counters say so.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from .blocks import BlockBuilder
from .codec import encode
from .keys import Keys
from .messages import Sample

__all__ = ["REPLAY_PREFIX", "Pacer", "ReplayResult", "replay"]

REPLAY_PREFIX = "replay:"


@dataclass
class Pacer:
    """When to publish each message: wall seconds to wait, from sample times (pure; the clock is passed in).

    Parameters
    ----------
    speed : float or None
        Sample seconds per wall second; ``None`` is as fast as possible.
    """

    speed: float | None
    _t0: float | None = None
    _wall0: float = 0.0

    def __post_init__(self) -> None:
        if self.speed is not None and not self.speed > 0:
            raise ValueError(f"speed must be > 0 (or None for max), got {self.speed}")

    def delay(self, t: float, wall: float) -> float:
        """Seconds to wait at wall time ``wall`` before publishing the sample of time ``t`` (never negative).

        Examples
        --------
        >>> p = Pacer(speed=2.0)
        >>> p.delay(10.0, wall=100.0), p.delay(11.0, wall=100.25), p.delay(10.5, wall=101.0)
        (0.0, 0.25, 0.0)
        """
        if self._t0 is None:
            self._t0, self._wall0 = t, wall
        if self.speed is None:
            return 0.0
        return max(0.0, self._wall0 + (t - self._t0) / self.speed - wall)


@dataclass
class ReplayResult:
    published: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    span_s: float = 0.0


def replay(session: Any, keys: Keys, messages: Iterable[tuple[str, Sample]], speed: float | None,
           clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep,
           progress: Callable[[ReplayResult], None] | None = None, progress_every: int = 10_000,
           block_rows: int = 10) -> ReplayResult:
    """Publish ``(stream, message)`` pairs on ``keys``'s stream keys, paced by sample time.

    ``sensor_raw`` samples also go out as ``sensor_block`` s of ``block_rows``.
    Returns the messages published per stream, the wall time taken and the span of sample time.
    """
    import zenoh

    pacer = Pacer(speed)
    publishers: dict[str, Any] = {}
    result = ReplayResult()
    blocks = BlockBuilder(block_rows)

    def put(name: str, message: Sample) -> None:
        pub = publishers.get(name)
        if pub is None:
            pub = publishers[name] = session.declare_publisher(
                getattr(keys, name), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, express=False)
            result.published[name] = 0
        pub.put(encode(message))
        result.published[name] += 1

    start = clock()
    first_t: float | None = None
    n = 0
    try:
        for name, message in messages:
            wait = pacer.delay(message.t, clock())
            if wait > 0:
                sleep(wait)
            replayed = message.model_copy(update={"source": (REPLAY_PREFIX + message.source)[:64]})
            put(name, replayed)
            if name == "sensor_raw":
                for block in blocks.add(replayed):
                    put("sensor_block", block)
            first_t = message.t if first_t is None else first_t
            result.span_s = message.t - first_t
            n += 1
            if progress is not None and n % progress_every == 0:
                result.wall_s = clock() - start
                progress(result)
        last = blocks.flush()
        if last is not None:
            put("sensor_block", last)
    finally:
        for pub in publishers.values():
            pub.undeclare()
    result.wall_s = clock() - start
    return result
