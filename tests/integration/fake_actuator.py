"""A scripted actuator side on the test's own session: it samples, arms, disarms and misbehaves on demand.

The controller cannot tell it from the simulator (same keys, same messages),
so a test controls exactly what the controller sees: the rod position, a
spoofed sample, a trip, an outside disarm, a disarm that never answers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from eha.codec import encode
from eha.messages import Ack, ActuatorCommand, ActuatorState, SensorSample
from eha.service import publisher_options

DT = 1e-3


class FakeActuator:
    def __init__(self, session, keys, name: str = "fake-actuator", disarm: str = "answer") -> None:
        self.session, self.keys, self.name = session, keys, name
        self.disarm_mode = disarm  # "answer" or "hang" (never replies: the queries are kept)
        self.x = 0.0
        self.k = 0
        self.armed = False
        self.commands: list[ActuatorCommand] = []
        self.hung: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._paused = threading.Event()  # set: the stream holds (see held)
        self._stream_lock = threading.Lock()  # held by the stream thread while it publishes a sample
        self._entities = [
            session.declare_subscriber(keys.actuator_command, self._on_command),
            session.declare_queryable(keys.command("actuator", "arm"), self._on_arm),
            session.declare_queryable(keys.command("actuator", "disarm"), self._on_disarm),
        ]
        # The QoS of every sensor/raw publisher (REAL_TIME, BLOCK): a sample dropped on a busy machine
        # would never be answered, and a test waits for the answer to each one it sends.
        self._pub = session.declare_publisher(keys.sensor_raw, **publisher_options(keys, keys.sensor_raw))
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- the actuator's side of the contract ------------------------------------------------
    def _on_command(self, sample) -> None:
        from eha.codec import decode_strict

        cmd = decode_strict(ActuatorCommand, sample.payload.to_bytes())
        with self._lock:
            self.commands.append(cmd)

    def _on_arm(self, query) -> None:
        with self._lock:
            self.armed = True
            t, k = self.k * DT, self.k
        query.reply(query.key_expr, encode(Ack(ok=True, service=self.name, message="armed", state={"t": t, "seq": k})))

    def _on_disarm(self, query) -> None:
        if self.disarm_mode == "hang":
            self.hung.append(query)  # never replied while the test runs
            return
        with self._lock:
            self.armed = False
        query.reply(query.key_expr, encode(Ack(ok=True, service=self.name, message="disarmed")))

    def sample(self, seq: int | None = None, x: float | None = None, t: float | None = None) -> None:
        """Publish one sample (by default the next one of the stream, at the current position)."""
        with self._lock:
            k = self.k if seq is None else seq
            if seq is None:
                self.k += 1
            pos = self.x if x is None else x
        self._pub.put(encode(SensorSample(source=self.name, seq=k, t=k * DT if t is None else t, p_a=1.0e6,
                                          p_b=1.0e6, x=pos, dt=DT)))

    @contextmanager
    def held(self) -> Iterator[int]:
        """Hold the stream while inside: the test publishes the next samples itself.

        Yields the seq of the next sample. On entry no sample of the stream is still being
        published, so nothing the stream sent can arrive after the test's own samples.
        """
        with self._stream_lock:
            self._paused.set()
        try:
            yield self.now()
        finally:
            self._paused.clear()

    def state(self, armed: bool, tripped: bool, reason: str = "", source: str | None = None) -> None:
        with self._lock:
            t, k = self.k * DT, self.k
        self.session.put(self.keys.actuator_state, encode(ActuatorState(
            source=source or self.name, seq=k, t=t, u=0.0, sol_y=False, sol_z=False, armed=armed,
            tripped=tripped, reason=reason)))

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                with self._stream_lock:
                    if not self._paused.is_set():
                        self.sample()
            except Exception:  # the test's session closed under the thread: nothing left to drive
                return
            next_t += DT
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                next_t = time.perf_counter()

    # -- what the test reads ---------------------------------------------------------------
    def answered(self, since: int = 0) -> list[ActuatorCommand]:
        with self._lock:
            return [c for c in self.commands if c.reply_to is not None and c.reply_to >= since]

    def now(self) -> int:
        with self._lock:
            return self.k

    def wait_commands(self, predicate, timeout: float) -> list[ActuatorCommand]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                cmds = list(self.commands)
            if predicate(cmds):
                return cmds
            time.sleep(0.02)
        raise TimeoutError(f"commands: condition not met in {timeout} s ({len(self.commands)} received)")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for e in self._entities:
            e.undeclare()
        self._pub.undeclare()
        self.hung.clear()
