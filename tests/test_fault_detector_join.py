"""The applied command in the sensor samples, and the flow-balance monitor (pure, no transport).

The actuator side reports in sample ``k + 1`` what it applied over sample ``k``'s
period; the fault detector pairs the two.  The property tests drive the real
simulator and I/O-bridge services (their command, arm, disarm, trip and step
code, on a recording stand-in for the Zenoh session) through arbitrary
hold / late / clamp / rejected / disarm / trip sequences and check that the
detector's rows carry exactly what the plant or the hardware was given.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.blocks import BlockBuilder
from eha.codec import decode_strict, encode
from eha.control.arbiter import DofLatch
from eha.detection.flow_balance import FlowDecision, FlowDecisionResult, default_model, flow_blocks, flow_estimates
from eha.detection.simrig import flow_record, simulate
from eha.messages import ActuatorCommand, Request, SensorSample
from eha.safety import GuardSettings
from eha.sanity import SourceSequence
from eha.services.fault_detector.flow import FlowMonitor, FlowRows, pair_applied
from eha.services.fault_detector.service import FaultDetectorService, FaultDetectorSettings
from fakes import RecordingSession

DT = 1e-3


@functools.cache
def detector(feed: str = "sample") -> FaultDetectorService:
    return FaultDetectorService(FaultDetectorSettings(feed=feed), RecordingSession())


def as_blocks(payloads, rows: int = 7) -> list[bytes]:
    """These ``sensor/raw`` payloads as the ``sensor/block`` payloads of an actuator side."""
    builder, out = BlockBuilder(rows), []
    for p in payloads:
        out += builder.add(decode_strict(SensorSample, p))
    return [encode(b) for b in (*out, builder.flush()) if b is not None]


def detector_rows(payloads, feed: str = "sample") -> FlowRows:
    """The rows the flow-balance detector builds from these payloads of ``feed``."""
    det = detector(feed)
    det._sequence = SourceSequence()  # each call is a stream of its own, not a restart of the last one
    blocks = det._flow_blocks(payloads)
    assert len(blocks) <= 1
    return pair_applied(blocks[0][2])[0] if blocks else FlowRows(*[[]] * 8)


def assert_same_rows(a: FlowRows, b: FlowRows) -> None:
    for col in FlowRows.__slots__:
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)


@st.composite
def actuator_events(draw, n_max=160):
    """Per step: the events between publishing sample k and stepping over it."""
    n = draw(st.integers(2, n_max))
    steps, newest = [], -1
    for k in range(n):
        events = []
        for _ in range(draw(st.integers(0, 3))):
            kind = draw(st.sampled_from(["command"] * 8 + ["arm", "disarm", "trip", "nothing"]))
            if kind == "command":
                # On time (answers k), late (an older sample: held before), or without reply_to.
                reply_to = draw(st.one_of(st.just(k), st.integers(max(0, k - 20), k), st.none()))
                u = draw(st.floats(-9.0, 9.0, allow_nan=False))  # beyond 6.4 V: clamped
                y, z = draw(st.sampled_from([(False, False)] * 3 + [(True, False), (False, True), (True, True)]))
                events.append(("command", reply_to, u, y, z))
            elif kind != "nothing":
                events.append((kind,))
        steps.append(events)
    lost = draw(st.sets(st.integers(0, n - 1), max_size=n // 5))  # samples the transport loses
    return steps, lost


def expected_reply_to(guard, accepted_before, reply_to, held):
    """The guard accepted the command iff its counter moved: then it is the one held."""
    return reply_to if guard.counters["accepted"] > accepted_before else held


@settings(max_examples=80, deadline=None)
@given(actuator_events(n_max=120))
def test_the_detector_sees_exactly_what_the_simulator_applied(case):
    from eha.services.simulator.service import SimulatorService, SimulatorSettings

    steps, lost = case
    bus = RecordingSession()
    # A short timeout: trips from missing commands happen within a few steps.
    sim = SimulatorService(SimulatorSettings(timing="free", guard=GuardSettings(timeout_s=0.004)), bus)
    applied, guard_after, held_reply, held = [], [], [], None
    sim.plant.step = lambda t, dt, u, y, z: applied.append((u, y, z))  # what the plant was given
    for k, events in enumerate(steps):
        with sim._lock:
            sim.publish(sim.keys.sensor_raw, sim._sample())
        for ev in events:
            if ev[0] == "command":
                before = sim.guard.counters["accepted"]
                sim._on_command(ActuatorCommand(source="c", seq=k, t=k * DT, u=ev[2], sol_y=ev[3], sol_z=ev[4],
                                                reply_to=ev[1]))
                held = expected_reply_to(sim.guard, before, ev[1], held)
            elif ev[0] == "arm":
                sim._cmd_arm(Request())
                held = None
            elif ev[0] == "disarm":
                sim._cmd_disarm(Request())
            else:  # the lock-step wait timing out
                with sim._lock:
                    sim.guard.trip("no command")
        sim._step(k)
        guard_after.append((sim.guard.armed, sim.guard.tripped))
        held_reply.append(held if sim.guard.armed and not sim.guard.tripped else None)
    payloads = bus.payloads(sim.keys.sensor_raw)
    assert len(payloads) == len(steps)
    samples = [decode_strict(SensorSample, p) for p in payloads]
    for s in samples[1:]:  # the guard report of sample k + 1 is the state after step k
        k = s.seq - 1
        assert (s.applied_u, s.applied_sol_y, s.applied_sol_z) == applied[k]
        assert (s.armed, s.tripped) == guard_after[k]
        assert s.applied_reply_to == held_reply[k]
        assert abs(s.applied_u) <= 6.4 and not (s.applied_sol_y and s.applied_sol_z)
        if not s.armed or s.tripped:
            assert (s.applied_u, s.applied_sol_y, s.applied_sol_z) == (0.0, False, False)
    assert (samples[0].applied_u, samples[0].armed) == (0.0, False)  # no step before the first sample

    kept = [p for k, p in enumerate(payloads) if k not in lost]
    rows = detector_rows(kept)
    delivered = set(range(len(steps))) - lost
    want = [k for k in range(len(steps) - 1) if k in delivered and k + 1 in delivered]
    assert rows.seq.tolist() == want
    got = list(zip(rows.u.tolist(), rows.sol_y.tolist(), rows.sol_z.tolist()))
    assert got == [applied[k] for k in want]
    assert_same_rows(detector_rows(as_blocks(kept), feed="block"), rows)


@settings(max_examples=30, deadline=None)
@given(actuator_events(n_max=60))
def test_the_detector_sees_exactly_what_the_io_bridge_wrote(case):
    from eha.services.io_bridge.service import IoBridgeService, IoBridgeSettings

    steps, lost = case
    bus = RecordingSession()
    bridge = IoBridgeService(IoBridgeSettings(fake={"source": "static", "realtime": False}), bus)
    bridge.hw.configure()
    bridge.hw.activate()
    written = []
    write = bridge.hw.write

    def recording_write(outputs):
        applied = write(outputs)
        written.append((applied.u, applied.sol_y, applied.sol_z))
        return applied

    bridge.hw.write = recording_write
    try:
        for k, events in enumerate(steps):
            bridge._read()
            for ev in events:
                if ev[0] == "command":
                    bridge._on_command(ActuatorCommand(source="c", seq=k, t=k * DT, u=ev[2], sol_y=ev[3],
                                                       sol_z=ev[4], reply_to=ev[1]))
                elif ev[0] == "arm":
                    bridge._cmd_arm(Request())
                elif ev[0] == "disarm":
                    bridge._cmd_disarm(Request())
                else:  # a hardware error trips the guard the same way
                    with bridge._lock:
                        bridge.guard.trip("hardware")
            bridge._apply()
            bridge._publish_pending_blocks()  # as its loop does after the deadline's write
        bridge.publish_blocks((bridge._blocks.flush(),))
    finally:
        bridge.hw.deactivate()
        bridge.hw.close()
    payloads = bus.payloads(bridge.keys.sensor_raw)
    assert len(payloads) == len(steps)
    # Its blocks carry exactly its samples.
    assert_same_rows(detector_rows(bus.payloads(bridge.keys.sensor_block), feed="block"), detector_rows(payloads))
    rows = detector_rows([p for k, p in enumerate(payloads) if k not in lost])
    delivered = set(range(len(steps))) - lost
    want = [k for k in range(len(steps) - 1) if k in delivered and k + 1 in delivered]
    assert rows.seq.tolist() == want
    assert list(zip(rows.u.tolist(), rows.sol_y.tolist(), rows.sol_z.tolist())) == [written[k] for k in want]


def test_pairing_takes_the_command_from_the_next_sample_and_keeps_the_newest_waiting():
    s = FlowRows(seq=[3, 4, 5, 7, 8], t=[0.3, 0.4, 0.5, 0.7, 0.8], x=[1, 2, 3, 4, 5], p_a=[0] * 5, p_b=[0] * 5,
                 u=[9, 1, 2, 3, 4], sol_y=[0, 1, 0, 0, 1], sol_z=[0] * 5)
    rows, rest = pair_applied(s)
    assert rows.seq.tolist() == [3, 4, 7]  # 5 has lost its successor 6
    assert rows.x.tolist() == [1, 2, 4] and rows.u.tolist() == [1, 2, 4] and rows.sol_y.tolist() == [1, 0, 1]
    assert rest.seq.tolist() == [8]


def test_monitor_waits_for_the_successor_across_blocks_and_drops_stale_samples():
    mon = FlowMonitor(default_model())

    def block(seqs):
        n = len(seqs)
        return FlowRows(seqs, np.asarray(seqs) * DT, [0.1] * n, [1e6] * n, [1e6] * n, [0.0] * n, [0] * n, [0] * n)

    mon.push("sim", DT, block([0, 1, 2]))
    assert mon._waiting.seq.tolist() == [2]
    mon.push("sim", DT, block([2, 1, 3]))
    assert mon.stale == 2 and mon.gaps == 0 and mon._next_seq == 3


# -- the flow monitor against the batch estimate -----------------------------------------------
@pytest.fixture(scope="module")
def record():
    r = simulate(163.0, 5, 24.0, faults=[(6.0, "leakage_lpm", 7.0)])
    return flow_record(r)


def samples_of(rec, lo, hi, skip=()):
    """The simulator's samples lo..hi-1: sample k reports the command applied over k - 1."""
    k = np.array([i for i in range(lo, hi) if i not in skip])
    prev = np.maximum(k - 1, 0)
    u = np.where(k > 0, rec["u"][prev], 0.0)
    return FlowRows(k, k * DT, rec["x"][k], rec["p_a"][k], rec["p_b"][k], u,
                    rec["sol_y"][prev] & (k > 0), rec["sol_z"][prev] & (k > 0))


def stream(mon, rec, skip=(), source="sim", lo=0, hi=None, block=200):
    hi = rec["u"].size if hi is None else hi
    out = []
    for b in range(lo, hi, block):
        out += mon.push(source, DT, samples_of(rec, b, min(b + block, hi), skip))
    return out


def batch(rec, lo, hi, model):
    cols = [rec[c][lo:hi] for c in ("u", "sol_y", "sol_z", "x", "p_a", "p_b")]
    est = flow_estimates(flow_blocks(*cols, DT, model.settings, t0=lo * DT), model.settings)
    return est, FlowDecision(model).run(est)


def test_flow_monitor_publishes_the_batch_estimate_and_detects_the_leak(record):
    model = default_model()
    mon = FlowMonitor(model)
    got = stream(mon, record)
    est, dec = batch(record, 0, record["u"].size - 1, model)
    assert len(got) == len(est) == 47
    for m, e, d in zip(got, est, dec):
        assert m.t == pytest.approx(e.t, abs=1e-9) and m.method == "flow_balance"
        assert (m.dof, m.detected, m.fault_type, m.confidence) == (d.dof, d.detected, d.fault_type, d.confidence)
        if e.ready:
            assert m.indicators["leak_lpm"] == pytest.approx(e.leak_lpm, rel=1e-12)
            assert m.indicators["leak_se_lpm"] == pytest.approx(e.leak_se_lpm, rel=1e-12)
            assert m.indicators["bulk_modulus_at_mpa"] == pytest.approx(e.beta_p / 1e6, rel=1e-12)
            assert m.indicators["rows"] == e.rows
        assert m.dof_sigma == m.dof_l == m.dof_4 == 0.0
        assert m.window_t1 == m.t and m.window_t0 == pytest.approx(max(0.0, m.t - 10.0))
    late = [m for m in got if m.window_t0 >= 6.0 and m.indicators.get("rows", 0) >= 6]
    assert late and all(m.fault_type == "internal_leakage" for m in late)
    assert np.median([m.indicators["leak_lpm"] for m in late]) == pytest.approx(7.0, rel=0.2)
    assert not any(m.detected for m in got if m.t < 6.0)


def test_a_gap_restarts_on_the_samples_after_it(record):
    model = default_model()
    mon = FlowMonitor(model)
    got = stream(mon, record, skip=range(3000, 3004))
    assert mon.gaps == 1
    before, _ = batch(record, 0, 3000 - 1, model)  # row 2999 lost its successor
    after, dec = batch(record, 3004, record["u"].size - 1, model)
    assert len(got) == len(before) + len(after)
    for m, e, d in zip(got[len(before):], after, dec):
        assert m.t == pytest.approx(e.t, abs=1e-9) and m.dof == d.dof and m.detected == d.detected
        assert m.window_t0 >= 3.004 - 1e-9


def test_dormant_holds_the_status_and_activate_restarts(record):
    mon = FlowMonitor(default_model())
    n = 12000
    first = stream(mon, record, hi=n)
    mon.set_dormant()
    held = mon.dormant_status()
    assert held.dormant and held.dof == first[-1].dof and held.t == first[-1].t
    assert stream(mon, record, lo=n, hi=n + 2000) == []
    mon.activate()
    out = stream(mon, record, lo=n + 2000, hi=n + 4000)
    assert out and all(m.window_t0 >= (n + 2000) * DT - 1e-9 and not m.detected for m in out)


def test_bulk_modulus_detection_does_not_latch_the_leakage_controller():
    # The controller's DofLatch latches on detected and dof > 0: a bulk-modulus decision has dof 0.
    model = default_model()
    bulk = FlowDecisionResult(0.0, 0.0, True, "bulk_modulus", 0.6, 0.05, 2e9, True)
    leak = FlowDecisionResult(0.0, float(model.dof(7.0)), True, "internal_leakage", 0.9, 7.0, 7e8, True)
    latch = DofLatch(20.0)
    for _ in range(100):  # 50 s of bulk-modulus statuses, one per 0.5 s block
        state = latch.step(0.0, 0.5, bulk.dof, bulk.detected)
    assert not state.latched and state.dof_set == 0.0
    for _ in range(40):
        state = latch.step(0.0, 0.5, leak.dof, leak.detected)
    assert state.latched and state.dof_set == pytest.approx(0.8)


def test_settings_default_to_the_flow_balance():
    s = FaultDetectorSettings()
    assert s.method == "flow_balance" and s.flow_calibration == "" and s.feed == "block"
    with pytest.raises(ValueError):
        FaultDetectorSettings(method="kalman")


def test_one_wild_seq_restarts_the_flow_stream_instead_of_dropping_what_follows():
    # Issue 11: one sample with seq = 2**62 made the join drop the next 2970 real samples.
    det = FaultDetectorService(FaultDetectorSettings(feed="sample"), RecordingSession())

    def payload(k):
        return encode(SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=1e6, p_b=1e6, x=0.0, dt=1e-3))

    det._process_flow([payload(k) for k in range(100)])
    det._process_flow([payload(2**62)] + [payload(k) for k in range(100, 300)])
    det._process_flow([payload(k) for k in range(300, 400)])
    assert det.monitor.stale == 0
    assert det.events["source_restarts"] == 2
    blocks = det._flow_blocks([payload(k) for k in range(400, 410)])
    assert [len(rows) for *_, rows, _ in blocks] == [10]


def test_a_leak_decided_at_the_change_point_reports_that_fit_in_the_status():
    from eha.detection.flow_balance import FlowEstimate

    mon = FlowMonitor(default_model())
    mon._t_start = 0.0
    est = FlowEstimate(t=30.0, leak_lpm=0.9, k_l=1e-9, beta=7e8, beta_rel_se=0.05, rows=14, ready=True,
                       leak_se_lpm=0.6, onset_leak_lpm=3.1, onset_se_lpm=0.2, onset_rows=5, onset_loo_min_lpm=2.8)
    by_window = FlowDecisionResult(30.0, 0.3, True, "internal_leakage", 0.8, 0.9, 7e8, True)
    at_onset = FlowDecisionResult(30.0, 0.3, True, "internal_leakage", 0.9, 3.1, 7e8, True, onset=True)
    window_status, onset_status = mon._status(est, by_window), mon._status(est, at_onset)
    assert window_status.indicators["leak_se_lpm"] == 0.6 and "onset_rows" not in window_status.indicators
    assert onset_status.indicators["leak_lpm"] == 3.1 and onset_status.indicators["leak_se_lpm"] == 0.2
    assert onset_status.indicators["onset_rows"] == 5.0
