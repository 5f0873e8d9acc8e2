"""eha up's run summary: running aggregates equal the full-trace figures, and memory stays flat."""

from __future__ import annotations

import threading
import time
import tracemalloc

import numpy as np
import pytest

from eha.cli.up import StatusInbox, Trace, closing_lost_note
from eha.messages import ControlStatus


def status(k: int, rng) -> ControlStatus:
    return ControlStatus(source="c", seq=k, t=10.0 + k * 1e-3, mode="reference", reference=0.05,
                         velocity=float(0.05 + 0.01 * rng.standard_normal()), error=0.0, u=float(6 * np.sin(k / 50)),
                         weights=(1.0, 0.0), sol_y=False, sol_z=False, p_a=float(1e6 + k), p_b=float(2e6 - k), x=0.0,
                         dof_set=0.0, latched=k >= 700)


def test_summary_matches_the_full_trace():
    rng = np.random.default_rng(1)
    msgs = [status(k, rng) for k in range(1000)]
    trace = Trace(fault_at=0.4)
    for m in msgs:
        trace.add(m)
    err = np.array([m.reference - m.velocity for m in msgs])
    t = np.array([m.t for m in msgs]) - msgs[0].t
    s = trace.summary()
    assert s["samples"] == 1000 and s["duration_s"] == pytest.approx(0.999)
    assert s["rmse_m_s"] == pytest.approx(np.sqrt(np.mean(err**2)))
    assert s["rmse_before_fault"] == pytest.approx(np.sqrt(np.mean(err[t < 0.4] ** 2)))
    assert s["rmse_after_fault"] == pytest.approx(np.sqrt(np.mean(err[t >= 0.4] ** 2)))
    assert s["max_abs_u_V"] == pytest.approx(max(abs(m.u) for m in msgs))
    assert s["p_a_MPa_max"] == pytest.approx(1.000999) and s["p_b_MPa_min"] == pytest.approx(1.999001)
    assert s["latched_at_s"] == pytest.approx(0.7)


def test_an_idle_status_after_the_whole_run_ends_it_when_the_closing_status_was_lost():
    rng = np.random.default_rng(3)
    trace = Trace(duration_s=0.05)
    idle = status(0, rng).model_copy(update={"mode": "idle"})
    trace.add(idle)  # idle before the run: not its end
    assert not trace.done.is_set()
    for k in range(1, 51):
        trace.add(status(k, rng))
    assert not trace.done.is_set()
    trace.add(idle.model_copy(update={"seq": 60, "t": 10.06}))  # the done status (seq 51) never arrived
    assert trace.done.is_set() and trace.closing_lost and trace.note == ""
    assert trace.summary()["samples"] == 50


def test_a_short_idle_stretch_inside_the_run_does_not_end_it():
    # a controller that engaged provisionally before the arm acknowledgement (a secure link)
    rng = np.random.default_rng(5)
    trace = Trace(duration_s=6.0)
    for k in range(1, 6):
        trace.add(status(k, rng))
    for k in range(6, 300):  # 0.3 s idle
        trace.add(status(k, rng).model_copy(update={"mode": "idle"}))
    for k in range(300, 400):
        trace.add(status(k, rng))
    assert not trace.done.is_set()


def test_a_second_of_idle_after_a_run_cut_short_ends_it():
    rng = np.random.default_rng(6)
    trace = Trace(duration_s=90.0)  # the run ends after 0.1 s; its closing status is lost
    for k in range(1, 100):
        trace.add(status(k, rng))
    for k in range(100, 1099):
        trace.add(status(k, rng).model_copy(update={"mode": "idle"}))
    assert not trace.done.is_set()
    trace.add(status(1110, rng).model_copy(update={"mode": "idle"}))
    assert trace.done.is_set() and trace.closing_lost


def test_a_closing_status_that_arrives_is_not_lost():
    rng = np.random.default_rng(4)
    trace = Trace()
    trace.add(status(1, rng))
    trace.add(status(2, rng).model_copy(update={"mode": "idle", "done": True, "note": "guard tripped"}))
    trace.add(status(3, rng).model_copy(update={"mode": "idle"}))
    assert trace.done.is_set() and not trace.closing_lost and trace.note == "guard tripped"


def test_how_a_run_ended_is_read_from_the_controller_counters_when_its_closing_status_was_lost():
    assert closing_lost_note({"runs_ended_by_guard_trip": 0, "samples": 9}) == ""
    note = closing_lost_note({"runs_ended_by_guard_trip": 1})
    assert note.startswith("the actuator's guard tripped") and "log" in note


def test_memory_is_flat_however_long_the_run():
    rng = np.random.default_rng(2)
    msg = status(1, rng)
    trace = Trace()
    for _ in range(1000):
        trace.add(msg)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(50_000):  # 50 s at 1 kHz
        trace.add(msg)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 10_000, grown  # a list per column would hold ~10 MB by now


def _put_all(session, key: str, n: int, width: int = 4) -> None:
    pub = session.declare_publisher(key)
    for k in range(n):
        pub.put(k.to_bytes(width, "big"))
    pub.undeclare()


def _take_until(inbox: StatusInbox, n: int, timeout_s: float = 5.0) -> list[int]:
    taken: list[int] = []
    deadline = time.monotonic() + timeout_s
    while len(taken) < n and time.monotonic() < deadline:
        taken += [int.from_bytes(p, "big") for p in inbox.take()]
        time.sleep(0.01)
    return taken


def test_status_inbox_keeps_the_newest_and_counts_an_overflow(isolated_session):
    inbox = StatusInbox(capacity=100)
    inbox.subscribe(isolated_session, "test/status")
    _put_all(isolated_session, "test/status", 250)  # local delivery: in the ring when put returns
    taken = [int.from_bytes(p, "big") for p in inbox.take()]
    assert taken == list(range(150, 250)) and inbox.overflows == 1
    assert inbox.take() == [] and inbox.overflows == 1


def test_status_inbox_loses_nothing_while_the_loop_drains(isolated_session):
    inbox = StatusInbox(capacity=20_000)
    assert inbox.take() == []  # before the subscription: nothing, no error
    inbox.subscribe(isolated_session, "test/status")
    n = 5_000
    producer = threading.Thread(target=_put_all, args=(isolated_session, "test/status", n))
    producer.start()
    taken = _take_until(inbox, n)
    producer.join()
    assert taken == list(range(n)) and inbox.overflows == 0
