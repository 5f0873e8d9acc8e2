"""The fault-detector service as a real process.

Fractal method: samples published here, DoF statuses back.  Flow balance: the
simulator and the controller close the loop, the detector listens.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from eha.blocks import BlockBuilder
from eha.client import request, service_status
from eha.codec import encode
from eha.detection.calibration import calibrate
from eha.detection.dof import degree_of_fault_trajectory, thesis_lab_rig
from eha.detection.flow_balance import FlowDecision, default_model, flow_blocks, flow_estimates
from eha.messages import ActuatorCommand, ControlStatus, DenoisedSample, FaultStatus, SensorSample
from eha.service import publisher_options

pytestmark = pytest.mark.integration

DT = 1e-3
# Short windows keep the streams short; the thesis settings are covered by the unit tests.
SMALL = dict(fd_frame_len=256, fd_hop=128, fd_window=4, d4_frame_samples=512)


def healthy(n, seed):
    """Smooth pressure [MPa] with a little noise."""
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    return 1.0 + 0.3 * np.sin(2 * np.pi * 0.8 * t + seed) + 1e-4 * rng.standard_normal(n)


def faulty(n, seed):
    """The same with strong broadband noise (rough: fractal dimensions near 2)."""
    return healthy(n, seed) + 0.05 * np.random.default_rng(100 + seed).standard_normal(n)


@pytest.fixture(scope="module")
def model():
    base = thesis_lab_rig().model_copy(update=SMALL)
    return calibrate([healthy(6000, s) for s in range(3)], DT, [faulty(6000, 3)], settings=base,
                     source="integration test")


@pytest.fixture(scope="module")
def det(rig, model, tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "cal.json"
    path.write_text(model.model_dump_json())
    rig.start("fault-detector", "method=fractal", f"calibration={path}", "batch_s=0.005")
    return rig


def denoised(source, seq, t, p_b):
    return encode(DenoisedSample(source=source, seq=seq, t=t, p_a=1e6, p_b=p_b * 1e6, x=0.1,
                                 velocity=0.0, acceleration=0.0, jerk=0.0, delay=0))


def publish(rig, key, payloads):
    pub = rig.session.declare_publisher(key, **publisher_options(rig.keys, key))  # a burst: BLOCK, not DROP
    try:
        for i, p in enumerate(payloads):
            pub.put(p)
            if i % 20 == 19:
                time.sleep(0.01)  # ~2 kHz: a paced stream, not a burst
    finally:
        pub.undeclare()


def counters(rig):
    return next(s.counters for s in service_status(rig.session, rig.keys) if s.service == "fault-detector")


def stream(rig, source, x, seq0=0, skip=(), until=None):
    col = rig.collect(rig.keys.fault_dof, FaultStatus)
    try:
        publish(rig, rig.keys.sensor_denoised,
                [denoised(source, seq0 + k, (seq0 + k) * DT, x[k]) for k in range(x.size) if k not in skip])
        last_t = (seq0 + x.size - 1) * DT
        col.wait_for(until or (lambda xs: any(abs(m.t - last_t) < 0.02 for m in xs)), 20.0)
        time.sleep(0.2)
        return col.snapshot()
    finally:
        col.close()


def test_dof_statuses_equal_the_batch_decision_and_detect_the_fault(det, model):
    x = np.concatenate((healthy(4000, 7), faulty(3000, 7)))
    got = stream(det, "sim", x)
    want = degree_of_fault_trajectory(x, DT, model)
    by_t = {round(m.t, 6): m for m in got if not m.dormant}
    # Every fractal point of the batch decision was published with the same DoF.
    for t, dof, comps in zip(want.t, want.dof, want.components):
        m = by_t[round(t, 6)]
        assert m.method == "fractal"
        np.testing.assert_allclose([m.dof, m.dof_sigma, m.dof_l, m.dof_4], [dof, *comps], rtol=1e-9, atol=1e-12)
    onset = 4000 * DT
    before = [m for m in got if m.t < onset]
    after = [m for m in got if m.window_t0 > onset]
    assert before and not any(m.detected for m in before)
    assert after and all(m.detected and m.fault_type == "unknown" for m in after)
    assert set(after[-1].indicators) == {"mean_sigma", "amax_sigma", "var_sigma", "mean_l", "amax_l",
                                         "var_l", "mean_4", "amax_4", "var_4"}
    assert [m.seq for m in got] == sorted(m.seq for m in got)


def test_dormant_holds_the_latched_dof_and_activate_restarts(det):
    x = faulty(3000, 8)
    got = stream(det, "dorm", x)
    latched = got[-1]
    assert latched.detected
    ack = request(det.session, det.keys.command("fault", "dormant"), {})
    assert ack.ok and ack.state["dormant"] and ack.state["dof"] == pytest.approx(latched.dof)
    # One status at the command, then one per 1000 received samples.
    held = stream(det, "dorm", faulty(2500, 9), seq0=3000, until=lambda xs: len(xs) >= 2)
    assert len(held) == 2 and all(m.dormant and m.dof == pytest.approx(latched.dof) and m.t == latched.t for m in held)
    ack = request(det.session, det.keys.command("fault", "activate"), {})
    assert ack.ok and not ack.state["dormant"]
    fresh = stream(det, "dorm", healthy(1500, 9), seq0=5500)
    live = [m for m in fresh if not m.dormant]
    # New windows: nothing older than the activation, and not ready (DoF 0) at first.
    assert live and all(m.window_t0 >= 5.5 - 1e-9 for m in live)
    assert live[0].dof == 0.0 and not live[0].detected


def test_gaps_restart_the_windows_and_bad_samples_are_counted(det):
    before = counters(det)
    x = healthy(3000, 10)
    got = stream(det, "gappy", x, skip=range(1500, 1510))
    after = [m for m in got if m.t > 1.51]
    assert after and min(m.window_t0 for m in after) >= 1.51 - 1e-9
    pub = det.session.declare_publisher(det.keys.sensor_denoised)
    try:
        pub.put(b"\x93garbage")
        pub.put(encode(DenoisedSample(source="gappy", seq=4000, t=4.0, p_a=1e6, p_b=90e6, x=0.1, velocity=0.0,
                                      acceleration=0.0, jerk=0.0, delay=0)))
    finally:
        pub.undeclare()
    deadline = time.monotonic() + 5.0
    while True:
        c = counters(det)
        if c.get("bad:out_of_range", 0) > before.get("bad:out_of_range", 0):
            break
        assert time.monotonic() < deadline, c
        time.sleep(0.05)
    assert c["sequence_gaps"] - before.get("sequence_gaps", 0) >= 1
    assert c.get(f"dropped:{det.keys.sensor_denoised}", 0) > before.get(f"dropped:{det.keys.sensor_denoised}", 0)
    assert "fault-detector" in det.alive()


def test_raw_input_is_conditioned_by_the_service(det, model, tmp_path):
    # Last in the module: replaces the detector on denoised input.
    rig = det
    rig.stop("fault-detector")
    path = tmp_path / "cal.json"
    path.write_text(model.model_dump_json())
    rig.start("fault-detector", "method=fractal", f"calibration={path}", "input=raw", "instance=fd-raw", wait=False)
    deadline = time.monotonic() + 120.0
    while "fd-raw" not in rig.alive():
        assert time.monotonic() < deadline and rig.procs["fault-detector"].poll() is None
        time.sleep(0.1)
    col = rig.collect(rig.keys.fault_dof, FaultStatus)
    try:
        x = np.concatenate((healthy(3000, 11), faulty(3000, 11))) * 1e6
        # sensor/block, the default feed, as the simulator publishes it.
        builder, blocks = BlockBuilder(10), []
        for k in range(x.size):
            blocks += builder.add(SensorSample(source="raw", seq=k, t=k * DT, p_a=1e6, p_b=float(x[k]), x=0.1, dt=DT))
        publish(rig, rig.keys.sensor_block, [encode(b) for b in blocks])
        got = col.wait_for(lambda xs: any(m.source == "fd-raw" and m.detected for m in xs), 20.0)
    finally:
        col.close()
    raw = [m for m in got if m.source == "fd-raw"]
    assert not any(m.detected for m in raw if m.t < 3.0)


def test_flow_balance_detects_a_leak_injected_into_the_closed_loop(det):
    # Last in the module: the simulated rig on sensor/raw replaces the synthetic streams.
    rig = det
    if "fault-detector" in rig.procs:
        rig.stop("fault-detector")
    # Composed as eha up runs them (the fast loop): a lock-step period costs a hand-off, not a round trip.
    rig.start("simulator+controller", "simulator:timing=lockstep", "simulator:seed=4", "simulator:lockstep_timeout_s=10")
    # Recording starts before the detector: the batch comparison needs what it saw from its start.
    raw = rig.collect(rig.keys.sensor_raw, SensorSample)
    cmds = rig.collect(rig.keys.actuator_command, ActuatorCommand)
    dof = rig.collect(rig.keys.fault_dof, FaultStatus)
    status = rig.collect(rig.keys.control_status, ControlStatus)
    try:
        rig.start("fault-detector", "method=flow_balance", "instance=fd-flow", "batch_s=0.01", wait=False)
        rig.wait_alive("fd-flow", rig.procs["fault-detector"])
        assert request(rig.session, rig.keys.command("sim", "load"), {"mass": 163.0}).ok
        ack = request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump*2"}, timeout=5.0)
        assert ack.ok, ack.message
        # Healthy until the window has been full for a while, then 7 L/min at 3 MPa.
        ready = dof.wait_for(lambda xs: sum(m.source == "fd-flow" and "leak_lpm" in m.indicators
                                            for m in xs) >= 4, 40.0)
        t_ready = [m.t for m in ready if m.source == "fd-flow" and "leak_lpm" in m.indicators][0]
        status.wait_for(lambda xs: xs and xs[-1].t >= t_ready + 2.0, 20.0)
        fault = request(rig.session, rig.keys.command("sim", "fault"), {"kind": "leakage", "lpm": 7.0, "dp_pa": 3e6})
        assert fault.ok
        t_fault = status.snapshot()[-1].t

        def hit(m):
            return (m.source == "fd-flow" and m.fault_type == "internal_leakage"
                    and abs(m.indicators["leak_lpm"] - 7.0) <= 1.4 and abs(m.dof - 0.8) <= 0.25)

        got = dof.wait_for(lambda xs: any(m.source == "fd-flow" and m.t > t_fault + 15.5 for m in xs)
                           or any(hit(m) for m in xs), 40.0)
        # Dormant holds the status of that moment; activate restarts on new samples.
        ack = request(rig.session, rig.keys.command("fault", "dormant"), {})
        assert ack.ok and ack.state["dormant"] and ack.state["method"] == "flow_balance"
        held = dof.wait_for(lambda xs: any(m.source == "fd-flow" and m.dormant for m in xs), 5.0)
        last_live = [m for m in held if m.source == "fd-flow" and not m.dormant][-1]
        assert [m for m in held if m.dormant][0].dof == last_live.dof
        ack = request(rig.session, rig.keys.command("fault", "activate"), {})
        assert ack.ok and not ack.state["dormant"]
        fresh = dof.wait_for(lambda xs: any(m.source == "fd-flow" and not m.dormant and m.t > last_live.t + 1.0
                                            for m in xs), 10.0)
        assert [m for m in fresh if m.t > last_live.t + 1.0 and not m.dormant][0].window_t0 > last_live.t
    finally:
        request(rig.session, rig.keys.command("control", "stop"), {})
        for c in (raw, cmds, dof, status):
            c.close()
    flow = [m for m in got if m.source == "fd-flow" and not m.dormant and m.t <= last_live.t]
    assert all(m.method == "flow_balance" and m.dof_sigma == m.dof_l == m.dof_4 == 0.0 for m in flow)
    healthy = [m for m in flow if m.t < t_fault]
    assert healthy and not any(m.detected for m in healthy)
    assert any("leak_lpm" in m.indicators and abs(m.indicators["leak_lpm"]) < 0.5 for m in healthy)
    hits = [m for m in flow if hit(m)]
    assert hits and hits[0].t <= t_fault + 15.0, [(m.t, m.fault_type, m.indicators) for m in flow[-12:]]
    assert hits[0].detected and hits[0].dof == pytest.approx(float(default_model().dof(hits[0].indicators["leak_lpm"])))
    samples = raw.snapshot()
    assert_applied_is_the_controllers_command(samples, cmds.snapshot())
    if counters_of(rig, "fd-flow").get("sequence_gaps", 0) == 0:
        assert_equals_batch(flow, samples)


def counters_of(rig, instance):
    return next(s.counters for s in service_status(rig.session, rig.keys) if s.instance == instance)


def assert_applied_is_the_controllers_command(samples, commands):
    """Each sample reports the command it answered (lock-step: no hold), clamped by the guard.

    Except over the step at arming: lock-step does not wait there (the sample published at
    arming belongs to no run), so that step applies whatever the guard accepted since the arm,
    possibly the controller's provisional answer to a sample from just before it.
    """
    by_reply = {c.reply_to: c for c in commands}
    armed = [m for m in samples if m.armed and not m.tripped and m.applied_reply_to is not None]
    assert len(armed) > 1000
    armed_seqs = {m.seq for m in samples if m.armed}
    for m in armed:
        if m.seq - 1 not in armed_seqs:  # the step at arming (or one the test session lost the sample of)
            continue
        assert m.applied_reply_to == m.seq - 1
        c = by_reply.get(m.applied_reply_to)
        if c is not None:  # the test session may have lost it
            assert m.applied_u == max(-6.4, min(6.4, c.u)) and (m.applied_sol_y, m.applied_sol_z) == (c.sol_y, c.sol_z)


def assert_equals_batch(flow, samples):
    """Published estimates = the batch flow balance of the same samples, where all were recorded.

    Row k is sample k with the command sample k + 1 reports as applied over it.
    The test session may lose a few messages under load (and the detector too, a
    restart): then the comparison is not possible and only the checks above stand
    (the unit tests compare streaming and batch exactly).
    """
    model = default_model()
    t_start = flow[0].window_t0
    xs = [m for m in samples if m.t >= t_start - 1e-9]
    seq = np.array([m.seq for m in xs])
    if not (seq.size > 1 and abs(xs[0].t - t_start) < 1e-9 and np.all(np.diff(seq) == 1)):
        return
    rows, nxt = xs[:-1], xs[1:]
    cols = ([m.applied_u for m in nxt], [m.applied_sol_y for m in nxt], [m.applied_sol_z for m in nxt],
            [m.x for m in rows], [m.p_a for m in rows], [m.p_b for m in rows])
    est = flow_estimates(flow_blocks(*cols, xs[0].dt, model.settings, t0=xs[0].t), model.settings)
    dec = FlowDecision(model).run(est)
    by_t = {round(e.t, 6): (e, d) for e, d in zip(est, dec)}
    compared = 0
    for m in flow:
        if round(m.t, 6) not in by_t:
            continue
        e, d = by_t[round(m.t, 6)]
        assert (m.detected, m.fault_type, m.dof) == (d.detected, d.fault_type, d.dof)
        if e.ready:
            assert m.indicators["leak_lpm"] == pytest.approx(e.leak_lpm, rel=1e-9, abs=1e-9)
        compared += 1
    assert compared >= len(flow) - 2
