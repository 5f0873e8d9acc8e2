"""Real service processes on loopback: a hub session here, services as subprocesses.

Zenoh runs in peer mode with explicit loopback endpoints and multicast
scouting off; each test module gets its own free hub port and rig name, so
modules cannot hear each other.
"""

from __future__ import annotations

import collections
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import pytest

from eha.client import alive_services
from eha.codec import Decoder
from eha.keys import Keys
from eha.processes import spawn, stop_processes
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

pytestmark = pytest.mark.integration


def wait_until(read: Callable[[], object], done: Callable[[object], bool], timeout: float, what: str):
    """Poll ``read()`` until ``done(value)``; the value, or TimeoutError naming ``what`` and the last value.

    The measured wait of every check on counters that services update asynchronously:
    a fixed sleep is too short on a busy machine and too long on an idle one.
    """
    deadline = time.monotonic() + timeout
    while not done(value := read()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not reached in {timeout:g} s; last: {value}")
        time.sleep(0.05)
    return value


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_over(items, mode: str | None = None) -> bool:
    """The run ended: its done status, or an idle status after its last engaged one.

    ``control/status`` is a DROP stream: on a loaded machine this process's subscriber can lose
    the done status itself. ``mode``: only statuses of that mode count as the run's (a module
    that runs several profiles would otherwise take the previous run's tail for this one's).
    """
    engaged = [x.t for x in items if (x.mode == mode if mode else x.mode != "idle")]
    return bool(engaged) and any((x.done or x.mode == "idle") and x.t >= engaged[-1] for x in items)


@dataclass
class Rig:
    """A hub session plus the service processes of one test rig."""

    hub_endpoint: str
    keys: Keys
    session: object
    log_dir: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    @property
    def zenoh(self) -> ZenohSettings:
        return ZenohSettings(rig=self.keys.rig, connect=[self.hub_endpoint])

    def cli_args(self) -> list[str]:
        return ["--hub", self.hub_endpoint, "--rig", self.keys.rig]

    def start(self, name: str, *overrides: str, wait: bool = True, service: str | None = None,
              nice: int = 0) -> subprocess.Popen:
        """Start ``service`` (default: ``name``) as ``name``, its log in ``<name>.log``.

        A ``name`` like ``simulator+controller`` composes the services in one process
        (``eha.compose``, as ``eha up`` runs its fast loop); give their settings scoped,
        ``simulator:timing=lockstep``. ``nice`` > 0 lowers its CPU priority (``nice -n``),
        for a service that only feeds what a test judges: on a loaded machine the judged
        process then gets the CPU first.
        """
        if "+" in name:
            args = [sys.executable, "-m", "eha.compose", name]
        else:
            module = (service or name).replace("-", "_")  # service name -> package (fault-detector, io-bridge)
            args = [sys.executable, "-m", f"eha.services.{module}"]
        args += ["--connect", self.hub_endpoint, "--rig", self.keys.rig]
        if nice:
            args = ["nice", "-n", str(nice), *args]
        for item in overrides:
            args += ["--set", item]
        with open(self.log_dir / f"{name}.log", "ab") as log:  # the child keeps its own descriptor
            proc = spawn(args, stdout=log)  # dies with this test process, however it ends
        self.procs[name] = proc
        if wait:
            for part in name.split("+"):
                self.wait_alive(part, proc, log=name)
        return proc

    def start_together(self, *specs: tuple[str, ...]) -> None:
        """Start services ``(name, *overrides)`` at once, then wait until all are alive.

        Their start-ups (interpreter, imports, Zenoh session) overlap instead of adding up.
        """
        for name, *overrides in specs:
            self.start(name, *overrides, wait=False)
        for name, *_ in specs:
            for part in name.split("+"):
                self.wait_alive(part, self.procs[name], log=name)

    def wait_alive(self, name: str, proc: subprocess.Popen | None = None, timeout: float = 300.0,
                   log: str | None = None) -> None:
        """Wait until service ``name`` is alive; ``log``: its process's log name if not ``name``."""
        deadline = time.monotonic() + timeout
        while name not in alive_services(self.session, self.keys, timeout=0.3):
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(f"{name} exited: {(self.log_dir / f'{log or name}.log').read_text()[-2000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{name} not alive after {timeout} s")
            time.sleep(0.1)

    def alive(self) -> list[str]:
        return alive_services(self.session, self.keys, timeout=0.3)

    def stop(self, name: str, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        proc = self.procs.pop(name)
        proc.send_signal(sig)
        return proc.wait(timeout)

    def collect(self, key: str, model) -> "Collector":
        return Collector(self.session, key, model)

    def recent(self, key: str, model, keep: int = 30_000) -> "Recent":
        return Recent(self.session, key, model, keep)


class Collector:
    """Subscribe ``key`` and keep every message.

    The callback only appends the payload bytes (about a microsecond), so this
    subscriber never slows the transport down enough for Zenoh to drop samples
    for it; decoding happens when the test looks.
    """

    def __init__(self, session, key: str, model) -> None:
        self._payloads: list[bytes] = []
        self._items: list = []
        self._bad = 0
        self.decoder = Decoder()
        self._lock = threading.Lock()
        self._key, self._model = key, model
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        self._payloads.append(sample.payload.to_bytes())  # list.append is atomic under the GIL

    def snapshot(self) -> list:
        with self._lock:
            n = len(self._payloads)
            for payload in self._payloads[len(self._items) + self._bad:n]:
                msg = self.decoder.decode(self._key, self._model, payload)
                if msg is None:
                    self._bad += 1
                else:
                    self._items.append(msg)
            return list(self._items)

    def find(self, seq: int, source: str | None = None):
        """The message with this ``seq`` (and ``source``), newest first; AssertionError if none."""
        for m in reversed(self.snapshot()):
            if m.seq == seq and (source is None or m.source == source):
                return m
        raise AssertionError(f"no message with seq {seq} on {self._key}")

    def wait_for(self, predicate: Callable[[list], bool], timeout: float) -> list:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            items = self.snapshot()
            if predicate(items):
                return items
            time.sleep(0.02)
        raise TimeoutError(f"condition on {self._key} not met in {timeout} s ({len(self.snapshot())} messages)")

    def close(self) -> None:
        self._sub.undeclare()


class Recent:
    """Subscribe ``key`` and keep the newest ``keep`` payloads, decoded only when a test looks one up.

    For a 1 kHz stream that a test compares message by message: a :class:`Collector` keeps and
    decodes every message, which on a loaded machine costs the test process the CPU (and the
    GIL) that its subscriber callbacks need. A subscriber that falls behind holds up the hub's
    blocking streams for every other subscriber, so a slow test slows the rig it watches.
    """

    def __init__(self, session, key: str, model, keep: int = 30_000) -> None:
        self._payloads: collections.deque[bytes] = collections.deque(maxlen=keep)
        self.decoder = Decoder()
        self._key, self._model = key, model
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        self._payloads.append(sample.payload.to_bytes())  # deque.append is atomic under the GIL

    def newest(self):
        """The newest valid message, or None."""
        for payload in reversed(list(self._payloads)):
            msg = self.decoder.decode(self._key, self._model, payload)
            if msg is not None:
                return msg
        return None

    def find(self, seq: int, source: str | None = None):
        """The kept message with this ``seq`` (and ``source``), newest first; AssertionError if none."""
        msg = self.get(seq, source)
        if msg is None:
            raise AssertionError(f"no message with seq {seq} among the last {len(self._payloads)} on {self._key}")
        return msg

    def get(self, seq: int, source: str | None = None):
        """The kept message with this ``seq`` (and ``source``), newest first; None if none."""
        for payload in reversed(list(self._payloads)):
            try:
                head = msgpack.unpackb(payload)  # the seq without a validation of every message passed
            except ValueError:  # not msgpack: the decoder counts it if it is ever the one looked for
                head = {}
            if isinstance(head, dict) and head.get("seq") == seq and (source is None or head.get("source") == source):
                msg = self.decoder.decode(self._key, self._model, payload)
                if msg is not None:
                    return msg
        return None

    def wait_newest(self, predicate: Callable[[Any], bool], timeout: float):
        """Wait until the newest message satisfies ``predicate``; return it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.newest()
            if msg is not None and predicate(msg):
                return msg
            time.sleep(0.05)
        raise TimeoutError(f"condition on the newest {self._key} not met in {timeout} s (newest: {self.newest()})")

    def close(self) -> None:
        self._sub.undeclare()


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Iterator[Rig]:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(f"test{uuid.uuid4().hex[:8]}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    r = Rig(endpoint, keys, session, tmp_path_factory.mktemp("logs"))
    try:
        yield r
    finally:
        stop_processes(r.procs.values())
        session.close()
