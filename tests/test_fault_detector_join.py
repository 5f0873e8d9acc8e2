"""The fault detector's command join and flow-balance monitor (pure, no transport)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.control.arbiter import DofLatch
from eha.detection.flow_balance import FlowDecision, FlowDecisionResult, default_model, flow_blocks, flow_estimates
from eha.detection.simrig import flow_record, simulate
from eha.safety import CommandGuard, GuardSettings
from eha.services.fault_detector.flow import FlowMonitor
from eha.services.fault_detector.join import CommandJoin
from eha.keys import Keys
from eha.services.fault_detector.service import FaultDetectorSettings, flow_inputs

DT = 1e-3


def actuator_timeline(n, runs, every, guard=GuardSettings()):
    """The simulator's loop (services/eha/services/simulator): events in its order and the output it applied.

    ``runs``: ``(arm_at, commands, disarm_at)`` with ``commands`` a list of
    ``(reply_to, arrives_in, u, sol_y, sol_z)``.  Interval k: sample k is
    published, an arm, the commands that arrive, a disarm, then the step with
    the guard output; the state of that output follows (seq k + 1).
    """
    g = CommandGuard(guard)
    arms = {a: None for a, _, _ in runs}
    disarms = {d for _, _, d in runs}
    arriving = {}
    for _, cmds, _ in runs:
        for c in cmds:
            arriving.setdefault(c[1], []).append(c)
    events, applied = [], []
    for k in range(n):
        t = k * DT
        events.append(("sample", k))
        if k in arms:
            g.arm(t)
        for reply_to, _, u, y, z in arriving.get(k, []):
            events.append(("command", reply_to, u, y, z))
            g.accept(t, u, y, z)
        if k in disarms:
            g.disarm()
        out = g.output(t)
        applied.append((out.u, out.sol_y, out.sol_z))
        if (k + 1) % every == 0:
            events.append(("state", k + 1, out.u, out.sol_y, out.sol_z, out.armed, out.tripped))
    return events, applied


def feed(join, events):
    for ev in events:
        if ev[0] == "sample":
            join.sample(ev[1], ev[1] * DT, DT, 0.1, 1e6, 2e6)
        elif ev[0] == "command":
            join.command(*ev[1:])
        else:
            join.state(*ev[1:])
    return join.pop()


@st.composite
def scenarios(draw, lost=True, long_delays=True):
    """Up to three runs; commands on time, late (in order, as from one publisher) or lost."""
    every = draw(st.integers(1, 10))
    runs, k = [], draw(st.integers(0, 30))
    for _ in range(draw(st.integers(1, 3))):
        arm = k
        length = draw(st.integers(2 * every, 120))  # a run shorter than the state period is not seen
        cmds, last_arrival, j = [], 0, arm
        while j < arm + length:
            j += 1
            # The run's first command arrives in time (else the guard trips before any command:
            # when exactly is not observable, see CommandJoin).
            kinds = ["on time"] * 6 + ["late"] + (["lost", "outage"] if lost else [])
            kind = draw(st.sampled_from(kinds)) if cmds else "on time"
            if kind in ("lost", "outage"):
                if kind == "outage":  # long enough for the guard's timeout
                    j += draw(st.integers(40, 80))
                continue
            delay = 0 if kind == "on time" else draw(st.integers(1, 70 if long_delays else 30))
            last_arrival = max(last_arrival, j + delay)
            u = draw(st.floats(-8.0, 8.0, allow_nan=False))
            both = [(True, True)] if cmds else []  # the first one is also valid (accepted)
            y, z = draw(st.sampled_from([(False, False)] * 4 + [(True, False), (False, True)] + both))
            cmds.append((j, last_arrival, u, y, z))
        end = max(j, last_arrival) + 1  # the run's last command: 0 V, on time (the controller's "done")
        cmds.append((end, end, 0.0, False, False))
        disarm = end + draw(st.integers(0, 70))
        runs.append((arm, cmds, disarm))
        k = disarm + 2 * every + draw(st.integers(0, 40))  # a state reports the disarm before the next arm
    return runs, every, k + 60


@settings(max_examples=150, deadline=None)
@given(scenarios())
def test_join_reproduces_the_applied_output_in_actuator_order(case):
    runs, every, n = case
    events, applied = actuator_timeline(n, runs, every)
    rows = feed(CommandJoin(), events)
    assert len(rows) >= n - 1 - 50
    np.testing.assert_array_equal(rows.seq, np.arange(len(rows)))
    want = np.array(applied[:len(rows)], dtype=object)
    np.testing.assert_array_equal(rows.u, want[:, 0].astype(float))
    np.testing.assert_array_equal(rows.sol_y, want[:, 1].astype(bool))
    np.testing.assert_array_equal(rows.sol_z, want[:, 2].astype(bool))


@settings(max_examples=80, deadline=None)
@given(scenarios(), st.data())
def test_states_arriving_late_give_the_same_rows(case, data):
    runs, every, n = case
    events, _ = actuator_timeline(n, runs, every)
    want = feed(CommandJoin(), events)
    # Each state moved behind up to 30 later samples (states stay in order among themselves).
    samples = [e for e in events if e[0] != "state"]
    moved, last = [], 0
    for e in events:
        if e[0] == "state":
            last = max(last, e[1] + data.draw(st.integers(0, 30)))
            moved.append((last, e))
    out, i = [], 0
    for e in samples:
        out.append(e)
        if e[0] == "sample":
            while i < len(moved) and moved[i][0] <= e[1]:
                out.append(moved[i][1])
                i += 1
    got = feed(CommandJoin(), out)
    m = min(len(got), len(want))
    assert m >= n - 1 - 50 - 30
    for name in ("seq", "u", "sol_y", "sol_z"):
        np.testing.assert_array_equal(getattr(got, name)[:m], getattr(want, name)[:m])


@settings(max_examples=80, deadline=None)
@given(scenarios(lost=False, long_delays=False))
def test_without_states_the_guard_timeout_is_replayed(case):
    # No ActuatorState at all (e.g. an actuator side that does not publish them): arming is
    # seen from the commands, disarming and trips from the guard's timeout.
    runs, every, n = case
    events, applied = actuator_timeline(n, runs, every)
    rows = feed(CommandJoin(), [e for e in events if e[0] != "state"])
    assert len(rows) >= n - 1 - 50
    want = np.array(applied[:len(rows)], dtype=object)
    np.testing.assert_array_equal(rows.u, want[:, 0].astype(float))
    np.testing.assert_array_equal(rows.sol_y, want[:, 1].astype(bool))


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 8), st.data())
def test_command_grace_absorbs_a_path_skew_of_that_many_samples(grace, data):
    # Lock-step-like: the actuator applies every command to its own sample; the detector
    # receives each command up to `grace` samples late (in order).
    cmds = [(j, j, data.draw(st.floats(-6.0, 6.0, allow_nan=False)), False, j % 40 < 20) for j in range(6, 300)]
    cmds.append((300, 300, 0.0, False, False))  # the controller's "done", then the disarm
    events, applied = actuator_timeline(340, [(5, cmds, 301)], 10)
    moved, last, out = [], 0, []
    for e in events:
        if e[0] == "command":
            last = max(last, e[1] + data.draw(st.integers(0, grace)))
            moved.append((last, e))
    i = 0
    for e in events:
        if e[0] == "command":
            continue
        out.append(e)
        if e[0] == "sample":
            while i < len(moved) and moved[i][0] <= e[1]:
                out.append(moved[i][1])
                i += 1
    rows = feed(CommandJoin(grace=grace), out)
    want = np.array(applied[:len(rows)], dtype=object)
    assert len(rows) >= 340 - 1 - 50
    np.testing.assert_array_equal(rows.u, want[:, 0].astype(float))
    np.testing.assert_array_equal(rows.sol_z, want[:, 2].astype(bool))


def test_late_command_is_counted_and_the_previous_one_held():
    j = CommandJoin()
    j.state(0, 0.0, False, False, True, False)
    j.sample(0, 0.0, DT, 0.1, 1e6, 1e6)
    j.command(0, 1.0, True, False)
    j.sample(1, DT, DT, 0.1, 1e6, 1e6)
    j.sample(2, 2 * DT, DT, 0.1, 1e6, 1e6)  # no command for 1 before sample 2
    j.command(1, 2.0, False, False)  # late: held 1.0 V over sample 1
    j.command(2, 9.0, False, True)  # clamped to 6.4 V
    j.command(3, 3.0, True, True)  # both solenoids: the guard rejects it
    j.sample(3, 3 * DT, DT, 0.1, 1e6, 1e6)
    j.sample(4, 4 * DT, DT, 0.1, 1e6, 1e6)
    j.state(5, 6.4, False, True, True, False)  # exact output over sample 4
    rows = j.pop()
    assert rows.seq.tolist() == [0, 1, 2, 3]
    assert rows.u.tolist() == [1.0, 1.0, 6.4, 6.4]
    assert rows.sol_y.tolist() == [True, True, False, False]
    assert rows.sol_z.tolist() == [False, False, True, True]
    assert j.counters["late_commands"] == 1 and j.counters["rejected_commands"] == 1
    assert j.counters["held_samples"] == 2  # samples 1 and 3


def test_disarmed_output_is_safe_whatever_the_commands():
    j = CommandJoin()
    j.state(0, 0.0, False, False, False, False)
    for k in range(30):
        j.sample(k, k * DT, DT, 0.1, 1e6, 1e6)
        j.command(k, 3.0, True, False)
        if (k + 1) % 10 == 0:
            j.state(k + 1, 0.0, False, False, False, False)
    rows = j.pop()
    assert len(rows) == 29 and not rows.u.any() and not rows.sol_y.any()


def test_a_sample_waits_for_the_state_of_its_step():
    j = CommandJoin(state_wait=5)
    j.state(10, 0.0, False, False, True, False)
    for k in range(10, 14):
        j.sample(k, k * DT, DT, 0.1, 1e6, 1e6)
        j.command(k, 1.0, False, False)
    assert len(j.pop()) == 0  # sample 10 waits for a state >= 11 (or 5 more samples)
    for k in range(14, 17):
        j.sample(k, k * DT, DT, 0.1, 1e6, 1e6)
    assert j.pop().seq.tolist() == [10]  # 16 >= 10 + 1 + 5
    j.state(20, 1.0, False, False, True, False)
    assert j.pop().seq.tolist() == [11, 12, 13, 14, 15]


# -- the flow monitor against the batch estimate -----------------------------------------------
@pytest.fixture(scope="module")
def record():
    r = simulate(163.0, 5, 24.0, faults=[(6.0, "leakage_lpm", 7.0)])
    return flow_record(r)


def stream(mon, rec, skip=(), every=10, source="sim"):
    """Messages in the simulator's order: sample k, the command for k (on time), state k + 1."""
    out = []
    n = rec["u"].size
    for k in range(n):
        if k not in skip:
            mon.sample(source, k, k * DT, DT, rec["x"][k], rec["p_a"][k], rec["p_b"][k])
        mon.command(k, rec["u"][k], rec["sol_y"][k], rec["sol_z"][k])
        if (k + 1) % every == 0:
            mon.state(source, k + 1, rec["u"][k], rec["sol_y"][k], rec["sol_z"][k], True, False)
        if k % 200 == 199:
            out += mon.process()
    return out + mon.process()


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
    before, _ = batch(record, 0, 3000 - 1, model)
    after, dec = batch(record, 3004, record["u"].size - 1, model)
    assert len(got) == len(before) + len(after)
    for m, e, d in zip(got[len(before):], after, dec):
        assert m.t == pytest.approx(e.t, abs=1e-9) and m.dof == d.dof and m.detected == d.detected
        assert m.window_t0 >= 3.004 - 1e-9


def test_dormant_holds_the_status_and_activate_restarts(record):
    mon = FlowMonitor(default_model())
    n = 12000
    part = {k: v[:n] for k, v in record.items()}
    first = stream(mon, part)
    mon.set_dormant()
    held = mon.dormant_status()
    assert held.dormant and held.dof == first[-1].dof and held.t == first[-1].t
    for k in range(n, n + 2000):
        mon.sample("sim", k, k * DT, DT, record["x"][k], record["p_a"][k], record["p_b"][k])
    assert mon.process() == []
    mon.activate()
    out = []
    for k in range(n + 2000, n + 4000):
        mon.sample("sim", k, k * DT, DT, record["x"][k], record["p_a"][k], record["p_b"][k])
        mon.command(k, record["u"][k], record["sol_y"][k], record["sol_z"][k])
        out += mon.process()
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
    assert s.method == "flow_balance" and s.flow_calibration == ""
    with pytest.raises(ValueError):
        FaultDetectorSettings(method="kalman")


def test_the_flow_subscription_matches_exactly_its_three_keys():
    import zenoh

    keys = Keys("bench2")
    pattern = zenoh.KeyExpr(flow_inputs(keys))
    streams = [name for name, v in vars(Keys).items() if isinstance(v, property)]
    matched = {name for name in streams if pattern.intersects(zenoh.KeyExpr(getattr(keys, name)))}
    assert matched == {"sensor_raw", "actuator_command", "actuator_state"}
    for other in (keys.command("actuator", "arm"), keys.status("simulator"), keys.alive("simulator")):
        assert not pattern.intersects(zenoh.KeyExpr(other))
