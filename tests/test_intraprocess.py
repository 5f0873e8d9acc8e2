"""Intra-process delivery between composed services: once, as the object, never blocking the publisher."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import zenoh

from eha.intraprocess import LocalBus, LocalInbox
from eha.messages import ActuatorCommand, SensorSample
from eha.service import LOCAL_INBOX_CAPACITY, Service, ServiceHost
from eha.settings import ServiceSettings


class FakeSession:
    """Records what the services declare; a put goes nowhere (there is no other session)."""

    def __init__(self) -> None:
        self.subscribers: list[tuple[str, dict]] = []
        self.puts: list[tuple[str, bytes]] = []

    def declare_subscriber(self, key, callback, **options):
        self.subscribers.append((key, options))
        return SimpleNamespace(undeclare=lambda: None)

    def declare_publisher(self, key, **_options):
        return SimpleNamespace(put=lambda payload: self.puts.append((key, payload)), undeclare=lambda: None)


class Talker(Service):
    name = "simulator"


class Listener(Service):
    name = "controller"

    def __init__(self, settings, session) -> None:
        super().__init__(settings, session)
        self.got: list = []
        self.threads: list[str] = []
        self.hold = threading.Lock()
        self.entered = threading.Event()

    def on(self, message) -> None:
        self.entered.set()
        with self.hold:  # a test holds it to hang this service's handler
            self.got.append(message)
            self.threads.append(threading.current_thread().name)


def sample(seq: int) -> SensorSample:
    return SensorSample(source="simulator", seq=seq, t=seq * 1e-3, p_a=1e6, p_b=1e6, x=0.1, dt=1e-3)


def host(intra_process: bool = True):
    session = FakeSession()
    h = ServiceHost([(Talker, ServiceSettings()), (Listener, ServiceSettings())], session,
                    intra_process=intra_process)
    return h, session, *h.services


def test_a_composed_subscriber_gets_the_published_object_once_and_zenoh_still_gets_the_bytes():
    h, session, talker, listener = host()
    key = talker.keys.sensor_raw
    listener.subscribe_latest(key, SensorSample, listener.on)
    message = sample(7)
    talker.publish(key, message)
    deadline = time.monotonic() + 5
    while not listener.got and time.monotonic() < deadline:
        time.sleep(0.001)
    assert listener.got == [message] and listener.got[0] is message  # not a decoded copy
    assert [k for k, _ in session.puts] == [key]  # everyone outside the process gets it too
    # The Zenoh subscription takes other sessions' samples only: this one arrives once.
    assert session.subscribers == [(key, {"allowed_origin": zenoh.Locality.REMOTE})]
    assert listener.decoder.counters()[f"received:{key}"] == 1
    h.close()


def test_inline_runs_in_the_publishers_thread_and_queued_on_the_subscribers_worker():
    h, _, talker, listener = host()
    key = talker.keys.actuator_command
    listener.subscribe(key, ActuatorCommand, listener.on, inline=True)
    command = ActuatorCommand(source="controller", seq=0, t=0.0, u=1.0, sol_y=True, sol_z=False, reply_to=0)
    talker.publish(key, command)
    assert listener.got == [command] and listener.threads == [threading.current_thread().name]
    state_key = talker.keys.actuator_state
    queued = []
    listener.subscribe(state_key, SensorSample, queued.append)
    talker.publish(state_key, sample(1))
    deadline = time.monotonic() + 5
    while not queued and time.monotonic() < deadline:
        time.sleep(0.001)
    assert queued == [sample(1)]
    h.close()


def test_a_hung_subscriber_never_blocks_the_publisher_and_its_overflow_is_counted():
    h, _, talker, listener = host()
    key = talker.keys.sensor_raw
    listener.subscribe(key, SensorSample, listener.on)
    listener.hold.acquire()  # the listener hangs in its handler, as in a deadlock
    try:
        talker.publish(key, sample(0))
        assert listener.entered.wait(5)
        started = time.monotonic()
        for seq in range(1, LOCAL_INBOX_CAPACITY + 101):
            talker.publish(key, sample(seq))
        assert time.monotonic() - started < 5.0
        assert listener.counted(f"local_overflow:{key}") == 100
    finally:
        listener.hold.release()
    deadline = time.monotonic() + 5
    while len(listener.got) < LOCAL_INBOX_CAPACITY + 1 and time.monotonic() < deadline:
        time.sleep(0.001)
    # The hung one, then the newest that fitted, in order.
    assert [m.seq for m in listener.got] == [0, *range(101, LOCAL_INBOX_CAPACITY + 101)]
    h.close()


def test_without_intra_process_the_session_delivers_as_across_processes():
    h, session, talker, listener = host(intra_process=False)
    listener.subscribe(talker.keys.sensor_raw, SensorSample, listener.on)
    talker.publish(talker.keys.sensor_raw, sample(0))
    assert session.subscribers == [(talker.keys.sensor_raw, {})] and listener.got == []
    h.close()


def test_a_single_service_has_no_bus_and_wildcards_stay_on_zenoh():
    alone = Listener(ServiceSettings(), FakeSession())
    assert alone.local_bus is None
    h, session, talker, listener = host()
    listener.subscribe(f"eha/{talker.keys.rig}/**", SensorSample, listener.on)
    assert session.subscribers[-1][1] == {}
    h.close()


def test_the_bus_detaches_and_the_inbox_drops_the_oldest():
    bus, got = LocalBus(), []
    route = bus.attach("k", lambda m, ns: got.append(m))
    assert bus.deliver("k", 1) == 1 and bus.deliver("other", 2) == 0
    route.undeclare()
    assert bus.deliver("k", 3) == 0 and got == [1]
    drops = []
    inbox = LocalInbox(2, lambda: drops.append(1))
    for m in "abc":
        inbox.put(m, 0)
    assert [m for m, _ in inbox.take(0.0)] == ["b", "c"] and drops == [1]
    assert inbox.take(0.0) == []


def test_yield_after_loop_message_yields_once_after_each_loop_put_and_never_before_it(monkeypatch):
    session = FakeSession()
    events: list[str] = []
    monkeypatch.setattr("eha.service.os.sched_yield", lambda: events.append("yield"))
    real_put = session.declare_publisher

    def declare_publisher(key, **options):
        pub = real_put(key, **options)
        put = pub.put
        pub.put = lambda payload: (events.append(key), put(payload))
        return pub

    session.declare_publisher = declare_publisher
    talker = Talker(ServiceSettings(yield_after_loop_message=True), session)
    command = ActuatorCommand(source="controller", seq=1, t=0.001, u=1.0, sol_y=False, sol_z=False, reply_to=1,
                              nonce="n")
    raw, other, cmd = talker.keys.sensor_raw, talker.keys.sensor_block, talker.keys.actuator_command
    talker.publish(raw, sample(1))
    talker.publish(other, sample(1))  # not a loop message: no yield
    talker.publish(cmd, command)
    assert events == [raw, "yield", other, cmd, "yield"]

    events.clear()
    quiet = Talker(ServiceSettings(), session)  # the default: no yield
    quiet.publish(quiet.keys.sensor_raw, sample(2))
    quiet.publish(quiet.keys.actuator_command, command)
    assert events == [raw, cmd]
