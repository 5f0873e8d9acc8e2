"""From the bus into a :class:`~eha.services.dashboard.state.DashState`, never blocking Zenoh.

No Python runs per 1 kHz sample: each stream is subscribed into a Zenoh ring
channel (kept in Zenoh's own memory; a newer sample replaces the oldest, the
publisher never waits).  ``control/status``, ``sensor/raw`` and
``actuator/state`` have a ring of one, so the worker that wakes ``ingest_hz``
times a second takes the newest sample of each: the decimation happens
inside Zenoh, and the ``seq`` numbers passed over are counted
(``skipped:<key>``; ``actuator/state`` is published every 10th ``seq``).  ``fault/dof`` (2 Hz) has a ring of ``fault_ring``
and is taken in full; a ring overrun shows as a gap in its ``seq``
(``lost:<key>``).  Liveliness changes (rare) arrive by callback into a
bounded queue (a full queue is counted, ``queue_full:alive``).  The worker
decodes and validates (bad payloads are counted by the
:class:`~eha.codec.Decoder`) and updates the state under its lock; another
worker polls the status queryables.  The web side only reads the state.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from eha.codec import Decoder, decode_strict
from eha.keys import Keys
from eha.messages import ActuatorState, ControlStatus, FaultStatus, SensorSample, ServiceStatus

from .state import DashState

log = logging.getLogger(__name__)


class Ingest:
    """Subscriptions and the workers that feed ``state``.

    Parameters
    ----------
    session
        An open Zenoh session.
    keys : Keys
        Keys of the rig to watch.
    state : DashState
        Updated under ``lock``.
    lock : threading.Lock
        Guards ``state`` (readers take it too).
    ingest_hz : float
        How often the worker takes the newest sample of each 1 kHz stream.
    fault_ring : int
        Capacity of the ``fault/dof`` ring (taken in full).
    status_period_s : float
        How often the status queryables are asked (also their reply timeout).
    clock : callable
        Wall clock for the state (``time.time``).
    """

    def __init__(self, session: Any, keys: Keys, state: DashState, lock: threading.Lock,
                 ingest_hz: float = 50.0, fault_ring: int = 64, status_period_s: float = 1.0,
                 clock: Callable[[], float] = time.time) -> None:
        self.session, self.keys, self.state, self.lock = session, keys, state, lock
        self.period = 1.0 / ingest_hz
        self.fault_ring = fault_ring
        self.status_period_s = status_period_s
        self.clock = clock
        self.alive_events: queue.Queue[tuple[str, bool, float]] = queue.Queue(maxsize=1024)
        self.decoder = Decoder()
        self.counters: Counter[str] = Counter()
        self._count_lock = threading.Lock()
        self._last_seq: dict[tuple[str, str], int] = {}
        self._handlers: dict[str, tuple[type, Callable[[Any, float], None]]] = {
            keys.control_status: (ControlStatus, state.on_control),
            keys.sensor_raw: (SensorSample, state.on_sensor),
            keys.actuator_state: (ActuatorState, state.on_actuator),
            keys.fault_dof: (FaultStatus, state.on_fault),
        }
        self.subscribers: dict[str, Any] = {}
        self._flow_thresholds: dict[str, float | None] = {}

    def _count(self, name: str, n: int = 1) -> None:
        with self._count_lock:
            self.counters[name] += n

    # -- Zenoh side ---------------------------------------------------------------------
    def _on_token(self, sample: Any) -> None:
        import zenoh

        try:
            name = self.keys.service_of_alive_key(str(sample.key_expr))
        except ValueError:
            return
        try:
            self.alive_events.put_nowait((name, sample.kind != zenoh.SampleKind.DELETE, self.clock()))
        except queue.Full:
            self._count("queue_full:alive")

    def declare(self) -> list[Any]:
        """Declare the subscribers; returns them (the caller undeclares them on close)."""
        from zenoh.handlers import RingChannel

        for key in self._handlers:
            ring = self.fault_ring if key == self.keys.fault_dof else 1
            self.subscribers[key] = self.session.declare_subscriber(key, RingChannel(ring))
        token_sub = self.session.liveliness().declare_subscriber(self.keys.alive_all, self._on_token, history=True)
        return [*self.subscribers.values(), token_sub]

    # -- workers ------------------------------------------------------------------------------
    def take(self, key: str, payload: bytes, wall: float) -> None:
        """Decode one payload of ``key`` and apply it; samples skipped since the last are counted."""
        model, handler = self._handlers[key]
        message = self.decoder.decode(key, model, payload)
        if message is None:
            return
        last = self._last_seq.get((key, message.source))
        self._last_seq[(key, message.source)] = message.seq
        if last is not None and message.seq > last + 1:
            self._count(f"{'lost' if key == self.keys.fault_dof else 'skipped'}:{key}", message.seq - last - 1)
        with self.lock:
            handler(message, wall)

    def poll(self) -> None:
        """One round: liveliness changes, the newest sample of each stream, every pending fault status."""
        while True:
            try:
                name, alive, wall = self.alive_events.get_nowait()
            except queue.Empty:
                break
            with self.lock:
                self.state.on_alive(name, alive, wall)
        wall = self.clock()
        for key, sub in self.subscribers.items():
            for sample in iter(sub.try_recv, None):
                self.take(key, sample.payload.to_bytes(), wall)
        counters = self.snapshot_counters()
        with self.lock:
            self.state.ingest = counters

    def decode_loop(self, stop: threading.Event) -> None:
        """:meth:`poll` every ``1/ingest_hz`` until ``stop`` is set."""
        while not stop.wait(self.period):
            self.poll()

    def status_loop(self, stop: threading.Event) -> None:
        """Ask every service's status queryable each ``status_period_s`` until ``stop`` is set."""
        while not stop.wait(self.status_period_s):
            try:
                replies = list(self.session.get(self.keys.status_all, timeout=self.status_period_s))
            except Exception as exc:  # a closing session: the loop ends with the stop event
                log.debug("status query failed: %s", exc)
                continue
            wall = self.clock()
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    st = decode_strict(ServiceStatus, reply.ok.payload.to_bytes())
                except ValueError as exc:
                    self.decoder.reject(self.keys.status_all, str(exc))
                    continue
                threshold = self._threshold(st) if st.service == "fault-detector" else None
                with self.lock:
                    self.state.on_status(st, wall)
                    if threshold is not None:
                        self.state.threshold_lpm = threshold

    def _threshold(self, st: ServiceStatus) -> float | None:
        """The leak threshold of a flow-balance detector, from the calibration its config names."""
        if st.config.get("method") != "flow_balance":
            return None
        path = str(st.config.get("flow_calibration", ""))
        if path not in self._flow_thresholds:
            from eha.services.fault_detector.service import load_flow_model

            try:
                self._flow_thresholds[path] = float(load_flow_model(path).threshold_lpm)
            except (OSError, ValueError) as exc:  # a file only the detector's machine has
                log.info("leak threshold unknown (calibration %r: %s)", path, exc)
                self._flow_thresholds[path] = None
        return self._flow_thresholds[path]

    def snapshot_counters(self) -> dict[str, int]:
        with self._count_lock:
            out = dict(self.counters)
        out.update(self.decoder.counters())
        return out
