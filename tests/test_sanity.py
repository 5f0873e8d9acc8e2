"""Per-source sanity (eha.sanity), the request outbox (eha.outbox) and the re-arm ramp."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.control.ramp import OutputRamp
from eha.outbox import Outbox
from eha.sanity import FreshStatus, Plausibility, SampleLimits, SequenceSettings, SourceSequence

DT = 1e-3


def feed(seqs, source="sim"):
    chk = SourceSequence(SequenceSettings(max_gap=1000))
    return chk, [chk.check(source, s, s * DT, DT) for s in seqs]


def test_one_wild_seq_is_two_restarts_not_a_blackout():
    # The seq = 2**62: the real stream after it is accepted at once.
    chk, verdicts = feed([1, 2, 3, 2**62, 4, 5, 6])
    assert verdicts == ["first", "next", "next", "restart", "restart", "next", "next"]
    assert chk.counters["restarts"] == 2


def test_duplicates_gaps_and_backwards():
    chk, verdicts = feed([10, 10, 12, 1500, 1499])
    assert verdicts == ["first", "duplicate", "gap", "restart", "restart"]
    assert chk.counters == {"duplicates": 1, "gaps": 1, "restarts": 2}


def test_sample_time_that_does_not_fit_its_seq_is_a_restart():
    chk = SourceSequence(SequenceSettings(max_time_jump_s=1.0))
    assert chk.check("sim", 0, 0.0, DT) == "first"
    assert chk.check("sim", 1, 0.001, DT) == "next"
    assert chk.check("sim", 2, 7.0, DT) == "restart"  # the clock jumped by 7 s
    assert chk.check("sim", 3, 7.001, DT) == "next"
    assert chk.check("sim", 4, 7.0015, DT) == "next"  # a rig's timestamp jitter is not a restart
    assert chk.check("sim", 5, 7.0005, DT) == "restart"  # but its clock going backwards is


def test_sources_are_independent():
    chk = SourceSequence()
    assert [chk.check("a", 5, 5 * DT, DT), chk.check("b", 900, 0.9, DT), chk.check("a", 6, 6 * DT, DT)] == [
        "first", "first", "next"]


@settings(deadline=None, max_examples=50)
@given(st.lists(st.integers(min_value=0, max_value=2**63 - 1), min_size=1, max_size=40))
def test_any_garbage_is_followed_by_acceptance_of_a_consistent_stream(garbage):
    chk = SourceSequence()
    for s in garbage:
        chk.check("sim", s, s * DT, DT)
    # Whatever came before, a consistent stream is in after at most one restart.
    verdicts = [chk.check("sim", s, s * DT, DT) for s in range(100, 110)]
    assert all(v in ("next",) for v in verdicts[1:])


def test_impossible_position_step_is_rejected_and_a_spike_never_gets_in():
    p = Plausibility(SampleLimits(v_max=0.5))
    assert p.check(0, DT, 1e6, 1e6, 0.100) == (True, "")
    assert p.check(1, DT, 1e6, 1e6, 0.600) == (False, "position_step")  # x + 0.5 m in 1 ms
    assert p.check(2, DT, 1e6, 1e6, 0.1003) == (True, "")
    assert p.check(3, DT, 40e6, 1e6, 0.1003) == (False, "out_of_range")  # beyond the transducer
    assert p.counters == {"position_step": 1, "out_of_range": 1}


def test_a_persistent_position_step_is_rebased_after_confirmation():
    # A reset simulator or a re-homed encoder: three consistent samples make a new start.
    p = Plausibility(SampleLimits(v_max=0.5), confirm=3)
    assert p.check(0, DT, 1e6, 1e6, 0.2)[0]
    assert [p.check(k, DT, 1e6, 1e6, 0.0) for k in (1, 2, 3)] == [
        (False, "position_step"), (False, "position_step"), (True, "rebased")]
    assert p.check(4, DT, 1e6, 1e6, 0.0) == (True, "")


def test_fault_status_is_used_only_while_alive_and_recent():
    f = FreshStatus(max_age_s=2.0)
    f.update(10.0, "status")
    assert f.get(10.5) is None and "not alive" in f.reason(10.5)
    f.set_alive(True)
    assert f.get(11.9) == "status"
    assert f.get(12.5) is None and "old" in f.reason(12.5)  # silent detector
    assert f.get(9.0) is None  # the sample clock restarted
    f.update(12.5, "newer")
    f.set_alive(False)
    assert f.get(12.6) is None and f.counters["producer_lost"] == 1


def test_ramp_starts_every_run_at_zero():
    r = OutputRamp(ramp_s=0.2, u_limit=6.4)
    r.start(5.0)
    us = [r.limit(5.0 + k * DT, -6.4) for k in range(0, 300)]
    assert us[0] == 0.0
    assert all(abs(u) <= 6.4 * k * DT / 0.2 + 1e-12 for k, u in enumerate(us))
    assert us[-1] == -6.4


def test_outbox_one_thread_one_pending_request_per_purpose():
    box = Outbox("test")
    release, started = threading.Event(), threading.Event()
    calls = []

    def stuck():
        started.set()
        release.wait(5)
        calls.append("stuck")
        return "stuck"

    threads = threading.active_count()
    first = box.submit("disarm", stuck)
    assert started.wait(5)  # in flight: the next ones wait in the slot
    futures = [box.submit("disarm", lambda i=i: calls.append(i) or i) for i in range(1000)]
    assert threading.active_count() == threads  # no thread per submission
    assert box.pending() == 1 and box.counters["coalesced"] == 999
    release.set()
    assert first.result(5) == "stuck"
    # Every coalesced submission gets the result of the one request that ran.
    assert {f.result(5) for f in futures} == {999}
    assert calls == ["stuck", 999]
    box.close()


def test_outbox_runs_the_latest_intent_last_and_reports_failures():
    box = Outbox("test")
    gate = threading.Event()
    order = []
    box.submit("block", lambda: gate.wait(5))
    box.submit("disarm", lambda: order.append("disarm 1"))
    box.submit("arm", lambda: order.append("arm"))
    box.submit("disarm", lambda: order.append("disarm 2"))
    failed = box.submit("other", lambda: 1 / 0)
    gate.set()
    with pytest.raises(ZeroDivisionError):
        failed.result(5)
    assert order == ["arm", "disarm 2"]
    box.close()
    assert box.submit("late", lambda: None).exception(1) is not None


def test_outbox_close_ends_its_thread():
    box = Outbox("test-close")
    box.submit("x", lambda: time.sleep(0.01)).result(2)
    box.close()
    assert not any(t.name == "test-close" for t in threading.enumerate())
