"""Pacing of the actuator side's loop: no method wakes before its deadline, a passed deadline costs nothing."""

from __future__ import annotations

import os
import sys
import time

import pytest

from eha.pacing import MAX_SPIN_TAIL_S, Pacer
from fakes import RecordingSession

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux-only")
REAL = [("sleep", 1e-4), ("spin", 0.0), ("spin", 1e-4), ("spin", MAX_SPIN_TAIL_S),
        pytest.param("timerfd", 1e-4, marks=linux_only)]


class FakeClock:
    """A clock that only the recorded sleeps move (spinning reads advance it by 1 µs)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []
        self.reads = 0

    def __call__(self) -> float:
        self.reads += 1
        self.t += 1e-6
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds


@pytest.mark.parametrize(("method", "tail"), REAL)
def test_no_method_returns_before_its_deadline(method, tail):
    with Pacer(method, tail) as pacer:
        for i in range(40):
            deadline = time.perf_counter() + 2e-4 + 3e-5 * i  # 0.2 to 1.4 ms ahead, crossing the tails
            pacer.wait_until(deadline)
            assert time.perf_counter() >= deadline, f"{pacer} woke before deadline {i}"


@pytest.mark.parametrize(("method", "tail"), REAL)
def test_a_deadline_in_the_past_returns_at_once(method, tail):
    with Pacer(method, tail) as pacer:
        started = time.perf_counter()
        for _ in range(100):
            pacer.wait_until(time.perf_counter() - 0.5)
            pacer.wait_until(time.perf_counter())  # now is not in the future either
        # 200 waits that should not wait at all; one real 1 ms sleep would already exceed 0.1 ms each.
        assert time.perf_counter() - started < 0.05


def test_sleep_is_one_sleep_of_the_remaining_time_as_the_loops_did():
    clock = FakeClock()
    pacer = Pacer("sleep", sleep=clock.sleep, clock=clock)
    pacer.wait_until(100.5, now=100.25)
    pacer.wait_until(100.0, now=100.25)  # already late: no sleep at all
    assert clock.sleeps == [0.25]


def test_spin_with_no_tail_makes_the_same_sleep_as_sleep():
    for now, deadline in [(100.0, 100.001), (100.0, 100.0000005), (5.0, 4.0)]:
        plain, spun = FakeClock(now), FakeClock(now)
        Pacer("sleep", sleep=plain.sleep, clock=plain).wait_until(deadline, now=now)
        Pacer("spin", 0.0, sleep=spun.sleep, clock=spun).wait_until(deadline, now=now)
        assert spun.sleeps == plain.sleeps


def test_spin_sleeps_to_the_tail_then_busy_waits_to_the_deadline():
    clock = FakeClock(100.0)
    Pacer("spin", 2e-4, sleep=clock.sleep, clock=clock).wait_until(100.001, now=100.0)
    assert clock.sleeps == [pytest.approx(8e-4)]
    assert clock.t >= 100.001 and clock.reads >= 150  # ~200 µs of 1 µs reads after the sleep
    # Inside the tail already: no sleep, only the busy wait.
    clock = FakeClock(100.0)
    Pacer("spin", 2e-4, sleep=clock.sleep, clock=clock).wait_until(100.0001, now=100.0)
    assert clock.sleeps == [] and clock.t >= 100.0001


def test_spin_makes_up_for_a_sleep_that_returned_early():
    clock = FakeClock(100.0)
    woken_early = []  # a stop event's wait returns at once once the event is set
    Pacer("spin", 1e-4, sleep=woken_early.append, clock=clock).wait_until(100.0005, now=100.0)
    assert woken_early == [pytest.approx(4e-4)] and clock.t >= 100.0005


@linux_only
def test_perf_counter_is_the_timerfd_clock():
    assert time.get_clock_info("perf_counter").implementation == "clock_gettime(CLOCK_MONOTONIC)"
    assert abs(time.perf_counter() - time.clock_gettime(time.CLOCK_MONOTONIC)) < 0.01


@linux_only
def test_timerfd_fd_is_closed_by_close_and_by_the_context():
    pacer = Pacer("timerfd")
    fd = pacer.fd
    os.fstat(fd)  # open
    assert os.readlink(f"/proc/self/fd/{fd}") == "anon_inode:[timerfd]"
    pacer.close()
    pacer.close()  # idempotent
    with pytest.raises(OSError):
        os.fstat(fd)
    with pytest.raises(ValueError, match="closed"):
        pacer.wait_until(time.perf_counter() + 1e-3)
    with Pacer("timerfd") as pacer:
        fd = pacer.fd
        pacer.wait_until(time.perf_counter() + 1e-4)
    with pytest.raises(OSError):
        os.fstat(fd)


def test_sleep_and_spin_hold_no_descriptor():
    assert Pacer("sleep").fd is None and Pacer("spin").fd is None


@linux_only
def test_timerfd_refuses_another_clock():
    with pytest.raises(RuntimeError, match="perf_counter"):
        Pacer("timerfd", clock=time.monotonic)


def test_timerfd_off_linux_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(sys, "platform", "darwin")
    with pytest.raises(RuntimeError, match="needs Linux"):
        Pacer("timerfd")


@pytest.mark.parametrize("method", ["busy", "", "SLEEP", None])
def test_an_unknown_method_is_rejected(method):
    with pytest.raises(ValueError, match="unknown pacing method"):
        Pacer(method)


@pytest.mark.parametrize("tail", [-1e-6, MAX_SPIN_TAIL_S * 1.01, float("nan"), float("inf")])
def test_a_tail_outside_its_bounds_is_rejected(tail):
    with pytest.raises(ValueError, match="spin_tail_s"):
        Pacer("spin", tail)


def test_a_sleep_that_reports_a_stop_ends_a_spin_at_once():
    import threading

    stop = threading.Event()
    stop.set()
    started = time.perf_counter()
    Pacer("spin", 1e-4, sleep=stop.wait).wait_until(started + 0.2)
    assert time.perf_counter() - started < 0.05


# -- the actuator side's loops, paced by their settings ----------------------------------------

def _timerfds() -> int:
    return sum(os.readlink(f"/proc/self/fd/{fd}") == "anon_inode:[timerfd]" for fd in os.listdir("/proc/self/fd")
               if os.path.exists(f"/proc/self/fd/{fd}"))


class _Recording(Pacer):
    made: list[tuple[str, float]] = []

    def __init__(self, method, spin_tail_s, **kw):
        super().__init__(method, spin_tail_s, **kw)
        self.made.append((method, spin_tail_s))


def _run_for(service, bus: RecordingSession, seconds: float) -> tuple[int, float, int, float]:
    """Run ``service.run`` in a thread for ``seconds`` from its second sample (the first step compiled).

    Returns the samples published in that window, its wall time, the timerfds open
    during it, and how long the loop took to end once stopped.
    """
    import threading

    def published() -> int:
        return sum(key == service.keys.sensor_raw for key, _ in list(bus.sent))

    thread = threading.Thread(target=service.run, daemon=True)
    thread.start()
    give_up = time.monotonic() + 60
    while published() < 2 and time.monotonic() < give_up:
        time.sleep(0.005)
    first, started = published(), time.perf_counter()
    time.sleep(seconds)
    during = _timerfds() if sys.platform.startswith("linux") else 0
    samples, wall = published() - first, time.perf_counter() - started
    stopped = time.perf_counter()
    service.stop_event.set()
    thread.join(5.0)
    assert not thread.is_alive()
    return samples, wall, during, time.perf_counter() - stopped


PACINGS = [("sleep", 1e-4), ("spin", 2e-4), pytest.param("timerfd", 1e-4, marks=linux_only)]


def _record_pacers(monkeypatch, module) -> int:
    """Make ``module`` build :class:`_Recording` pacers; returns the timerfds open before its loop runs."""
    monkeypatch.setattr(module, "Pacer", _Recording)
    _Recording.made = []
    return _timerfds() if sys.platform.startswith("linux") else 0


@pytest.mark.parametrize(("pacing", "tail"), PACINGS)
def test_the_simulator_keeps_real_time_with_each_pacing(monkeypatch, pacing, tail):
    from eha.services.simulator import service as simulator
    from eha.services.simulator.service import SimulatorService, SimulatorSettings

    before = _record_pacers(monkeypatch, simulator)
    bus = RecordingSession()
    sim = SimulatorService(SimulatorSettings(timing="realtime", rate_hz=1000.0, pacing=pacing, spin_tail_s=tail), bus)
    samples, wall, during, _ = _run_for(sim, bus, 0.3)
    assert _Recording.made == [(pacing, tail)]
    # Running, and never ahead of the wall clock by more than the catch-up the overrun slack allows
    # (50 samples; a pacer that did not wait would publish thousands).
    assert 30 <= samples <= wall * 1000 + 0.05 * 1000 + 2
    if sys.platform.startswith("linux"):
        assert during == before + (pacing == "timerfd")  # the loop's own timerfd, only for timerfd
        assert _timerfds() == before  # closed when the loop ended


@pytest.mark.parametrize(("pacing", "tail"), PACINGS)
def test_the_io_bridge_keeps_its_rate_with_each_pacing(monkeypatch, pacing, tail):
    from eha.services.io_bridge import service as io_bridge
    from eha.services.io_bridge.service import IoBridgeService, IoBridgeSettings

    before = _record_pacers(monkeypatch, io_bridge)
    bus = RecordingSession()
    bridge = IoBridgeService(IoBridgeSettings(fake={"source": "static", "realtime": False}, rate_hz=200.0,
                                              pacing=pacing, spin_tail_s=tail), bus)
    bridge.hw.configure()
    bridge.hw.activate()
    try:
        samples, wall, during, _ = _run_for(bridge, bus, 0.3)
    finally:
        bridge.hw.deactivate()
        bridge.hw.close()
    assert _Recording.made == [(pacing, tail)]
    assert 10 <= samples <= wall * 200 + 0.05 * 200 + 2
    if sys.platform.startswith("linux"):
        assert during == before + (pacing == "timerfd")
        assert _timerfds() == before


@pytest.mark.parametrize("pacing", ["sleep", "spin"])
def test_a_stop_ends_the_io_bridges_wait_as_before(pacing):
    """sleep (and spin's coarse part) wait on the stop event: a 1 Hz bridge stops at once, not at its deadline."""
    from eha.services.io_bridge.service import IoBridgeService, IoBridgeSettings

    bus = RecordingSession()
    bridge = IoBridgeService(IoBridgeSettings(fake={"source": "static", "realtime": False}, rate_hz=1.0,
                                              pacing=pacing), bus)
    bridge.hw.configure()
    bridge.hw.activate()
    try:
        *_, to_stop = _run_for(bridge, bus, 0.1)  # stopped 0.1 s into a 1 s wait
    finally:
        bridge.hw.deactivate()
        bridge.hw.close()
    assert to_stop < 0.4


@pytest.mark.parametrize("settings", ["simulator", "io_bridge"])
def test_pacing_settings_default_to_sleep_and_reject_bad_values(settings):
    from pydantic import ValidationError

    if settings == "simulator":
        from eha.services.simulator.service import SimulatorSettings as cls
    else:
        from eha.services.io_bridge.service import IoBridgeSettings as cls
    default = cls()
    assert (default.pacing, default.spin_tail_s) == ("sleep", 1e-4)
    assert cls(pacing="timerfd", spin_tail_s=0.0).pacing == "timerfd"
    assert cls(pacing="spin", spin_tail_s=MAX_SPIN_TAIL_S).spin_tail_s == MAX_SPIN_TAIL_S
    for bad in ({"pacing": "busy"}, {"pacing": "Sleep"}, {"spin_tail_s": -1e-6}, {"spin_tail_s": 6e-4},
                {"spin_tail_s": float("nan")}, {"pacer": "spin"}):
        with pytest.raises(ValidationError):
            cls(**bad)

