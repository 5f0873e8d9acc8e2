"""Pacing of the actuator side's loop: no method wakes before its deadline, a passed deadline costs nothing."""

from __future__ import annotations

import os
import sys
import time

import pytest

from eha.pacing import MAX_SPIN_TAIL_S, Pacer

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
