"""The command guard: disarmed by default, bounded, watched, latched."""

from __future__ import annotations

import math

from hypothesis import given, strategies as st

from eha.safety import CommandGuard, GuardSettings
from fakes import RecordingSession


def test_starts_disarmed_and_ignores_commands():
    g = CommandGuard()
    assert not g.accept(0.0, 2.0, True, False, sample_t=0.0)
    out = g.output(0.0)
    assert (out.u, out.sol_y, out.sol_z, out.armed) == (0.0, False, False, False)


def test_armed_passes_valid_commands_and_clamps():
    g = CommandGuard(GuardSettings(u_limit=6.4, timeout_s=0.05))
    g.arm(0.0)
    assert g.accept(0.001, 9.0, True, False, sample_t=0.001)
    out = g.output(0.002)
    assert out.u == 6.4 and out.sol_y and not out.sol_z and g.counters["clamped"] == 1


def test_both_solenoids_and_nan_are_rejected():
    g = CommandGuard()
    g.arm(0.0)
    assert not g.accept(0.001, 1.0, True, True, sample_t=0.001)
    assert not g.accept(0.001, math.nan, False, True, sample_t=0.001)
    assert g.output(0.002).u == 0.0
    assert g.counters["rejected_both_solenoids"] == 1 and g.counters["rejected_nonfinite"] == 1


def test_watchdog_trips_and_latches_until_rearmed():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0)
    g.accept(0.01, 3.0, False, True, sample_t=0.01)
    assert g.output(0.05).u == 3.0
    out = g.output(0.0601)
    assert out.tripped and out.u == 0.0 and not out.sol_z
    # A fresh command does not clear a trip: re-arming does.
    assert not g.accept(0.07, 3.0, False, True, sample_t=0.07)
    assert g.output(0.071).u == 0.0
    g.arm(0.08)
    assert g.accept(0.081, 3.0, False, True, sample_t=0.081) and g.output(0.082).u == 3.0


@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.booleans()),
                max_size=50))
def test_output_is_always_bounded_and_never_both_solenoids(commands):
    g = CommandGuard(GuardSettings(u_limit=6.4))
    g.arm(0.0)
    for i, (u, y, z) in enumerate(commands):
        g.accept(i * 1e-3, u, y, z, sample_t=i * 1e-3)
        out = g.output(i * 1e-3)
        assert abs(out.u) <= 6.4 and math.isfinite(out.u)
        assert not (out.sol_y and out.sol_z)


def test_explicit_trip_is_latched():
    g = CommandGuard()
    g.arm(0.0)
    g.accept(0.0, 2.0, True, False, sample_t=0.0)
    g.trip("lock-step command missing")
    out = g.output(0.001)
    assert out.tripped and out.u == 0.0 and out.reason == "lock-step command missing"
    assert not g.accept(0.002, 2.0, True, False, sample_t=0.002)


def test_only_the_armer_nonce_moves_the_machine():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    assert g.arm(0.0, "a1")
    assert not g.accept(0.01, 3.0, False, True, nonce="b2", sample_t=0.01)
    assert not g.accept(0.01, 3.0, False, True, sample_t=0.01)  # no nonce is foreign too
    assert g.counters["rejected_foreign"] == 2
    # Foreign commands feed no watchdog: the armer's silence still trips the guard.
    assert g.output(0.0501).tripped
    g.arm(0.06, "a1")
    assert g.accept(0.061, 3.0, False, True, nonce="a1", sample_t=0.061) and g.output(0.062).u == 3.0


def test_a_second_armer_cannot_take_over_a_live_guard():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    assert g.arm(0.0, "first")
    assert not g.arm(0.01, "second") and g.owner == "first"
    assert g.arm(0.01, "first")  # the same instance re-arms (next run)
    assert g.counters["arm_refused_owned"] == 1
    g.disarm("operator")  # disarm is always allowed: it is the safe direction
    assert g.owner is None and g.arm(0.02, "second")


def test_a_tripped_guard_may_be_rearmed_by_another_instance():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0, "first")
    assert g.output(0.06).tripped
    assert g.arm(0.07, "second") and g.accept(0.071, 1.0, False, False, nonce="second", sample_t=0.071)


@given(st.lists(st.tuples(st.sampled_from(["own", "other", None]), st.floats(-10, 10)), max_size=40))
def test_foreign_commands_never_reach_the_output(commands):
    g = CommandGuard(GuardSettings(timeout_s=1.0))
    g.arm(0.0, "own")
    applied = 0.0
    for i, (nonce, u) in enumerate(commands):
        if g.accept(i * 1e-3, u, False, False, nonce=nonce, sample_t=i * 1e-3):
            applied = max(-6.4, min(6.4, u))
        assert g.output(i * 1e-3).u == applied


def test_disarm_acknowledges_a_trip_and_keeps_its_reason_as_history():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0, "a1")
    g.accept(0.01, 3.0, False, True, nonce="a1", sample_t=0.01)
    assert g.output(0.0601).tripped
    g.disarm("run ended")
    out = g.output(0.07)
    assert (out.armed, out.tripped, out.u, out.sol_z) == (False, False, 0.0, False)
    assert out.reason == "run ended" and out.last_trip.startswith("no valid command for")
    assert g.counters["trips_acknowledged"] == 1 and g.counters["trips"] == 1
    # Disarmed is not a trip: time passing trips nothing, and commands stay ignored.
    assert not g.output(10.0).tripped and not g.accept(10.0, 3.0, False, True, nonce="a1", sample_t=10.0)
    # An arm after the trip starts clean: no command held, the watchdog counting from the arm.
    assert g.arm(10.0, "a2")
    out = g.output(10.04)
    assert (out.armed, out.tripped, out.u) == (True, False, 0.0) and out.last_trip == g.last_trip
    assert g.output(10.0501).tripped and g.counters["trips"] == 2


@given(st.lists(st.one_of(st.tuples(st.just("arm"), st.sampled_from(["a", "b"])),
                          st.tuples(st.just("disarm"), st.just("")),
                          st.tuples(st.just("trip"), st.text(min_size=1, max_size=5)),
                          st.tuples(st.just("command"), st.sampled_from(["a", "b"])),
                          st.tuples(st.just("wait"), st.floats(0.0, 0.2))), max_size=60))
def test_lifecycle_invariants(events):
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    t, last_trip = 0.0, ""
    for kind, arg in events:
        trips = g.counters["trips"]
        if kind == "arm":
            if g.arm(t, arg):
                assert g.armed and not g.tripped and g.output(t).u == 0.0
        elif kind == "disarm":
            g.disarm("by request")
            assert not g.armed and not g.tripped and g.reason == "by request"
        elif kind == "trip":
            g.trip(arg)
        elif kind == "command":
            g.accept(t, 2.0, True, False, nonce=arg, sample_t=t)
        else:
            t += arg
        out = g.output(t)
        if g.counters["trips"] > trips:
            last_trip = g.reason
        # Tripped only from armed; safe unless armed and not tripped; history = the newest trip.
        assert not out.tripped or out.armed
        assert out.armed and not out.tripped or (out.u, out.sol_y, out.sol_z) == (0.0, False, False)
        assert out.last_trip == last_trip


def test_io_bridge_states_from_before_an_arm_are_never_later_than_the_arm():
    """The armer ignores actuator states not later than its arm's ``t``: a stale one must be among them."""
    from eha.codec import decode_strict
    from eha.messages import ActuatorState, Request
    from eha.services.io_bridge.service import IoBridgeService, IoBridgeSettings

    bus = RecordingSession()
    bridge = IoBridgeService(IoBridgeSettings(fake={"source": "static", "realtime": False},
                                              guard=GuardSettings(timeout_s=5.0)), bus)
    bridge.hw.configure()
    bridge.hw.activate()
    try:
        assert bridge._cmd_arm(Request()).ok
        bridge._read()
        with bridge._lock:
            bridge.guard.trip("no valid command for 0.051 s")  # as the watchdog would, without waiting
        bridge._apply()
        bridge._cmd_disarm(Request(args={"reason": "run ended"}))
        bridge._read()
        bridge._apply()
        ack = bridge._cmd_arm(Request())
        bridge._read()
        bridge._apply()
    finally:
        bridge.hw.deactivate()
        bridge.hw.close()
    states = [decode_strict(ActuatorState, p) for k, p in bus.sent if k == bridge.keys.actuator_state]
    tripped = [s for s in states if s.tripped]
    assert tripped and all(s.t <= ack.state["t"] for s in tripped)
    before, after = states[-2], states[-1]
    assert (before.armed, before.tripped, before.reason) == (False, False, "run ended")
    assert before.last_trip == "no valid command for 0.051 s" and before.t <= ack.state["t"]
    assert after.armed and not after.tripped and after.t > ack.state["t"]


# -- freshness: a command is as fresh as the sample it answers --------------------------------

def test_an_answer_to_a_sample_older_than_the_budget_is_stale():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0, "a")
    assert g.accept(0.01, 2.0, True, False, nonce="a", sample_t=0.009)
    # Arrives at 0.06 but was computed from the sample of 0.005: neither applied nor renewing.
    assert not g.accept(0.06, 5.0, False, True, nonce="a", sample_t=0.005)
    assert g.counters["rejected_stale"] == 1
    assert g.output(0.059).u == 2.0  # the fresh command it would have replaced still holds
    out = g.output(0.0591)  # 0.05 after the sample of the last fresh command
    assert out.tripped and out.u == 0.0


def test_the_watchdog_counts_from_the_sample_time_not_the_arrival():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0)
    assert g.accept(0.045, 3.0, False, True, sample_t=0.03)  # 15 ms old on arrival: fresh
    assert g.output(0.08).u == 3.0
    assert g.output(0.0801).tripped  # 0.05 after its sample, though it arrived only 35 ms before


def test_undated_and_reordered_commands_are_rejected():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0)
    assert not g.accept(0.001, 1.0, False, False)  # names no sample: its age cannot be known
    assert not g.accept(0.001, 1.0, False, False, sample_t=math.nan)
    assert g.accept(0.021, 2.0, False, False, sample_t=0.02)
    assert not g.accept(0.022, 1.0, False, False, sample_t=0.01)  # overtaken: must not undo the newer
    assert g.accept(0.022, 2.5, False, False, sample_t=0.02)  # the same sample answered again: replaces
    assert g.output(0.023).u == 2.5
    assert (g.counters["rejected_undated"], g.counters["rejected_superseded"]) == (2, 1)


def test_an_answer_to_the_sample_before_the_arm_does_not_move_the_watchdog_back():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.01)
    assert g.accept(0.012, 1.0, False, False, sample_t=0.009)
    assert not g.output(0.06).tripped and g.output(0.0601).tripped  # 0.05 after the arm


@given(st.lists(st.tuples(st.floats(0.0, 0.03), st.floats(0.0, 0.12), st.floats(-10.0, 10.0)), max_size=80))
def test_what_is_applied_was_computed_from_a_sample_within_the_budget(commands):
    """Whatever the arrival pattern: the output is safe or answers a sample at most timeout_s old."""
    g = CommandGuard(GuardSettings(timeout_s=0.05, u_limit=6.4))
    g.arm(0.0)
    t, applied, applied_sample_t = 0.0, 0.0, -math.inf
    for gap, age, u in commands:
        t += gap
        before = g.output(t)
        if g.accept(t, u, False, False, sample_t=t - age):
            assert age <= 0.05 and t - age >= applied_sample_t
            applied, applied_sample_t = max(-6.4, min(6.4, u)), t - age
        elif age > 0.05 and not before.tripped:
            assert g.output(t).u == before.u  # a stale command changes nothing
        out = g.output(t)
        if not out.tripped:
            assert out.u == applied and t - max(applied_sample_t, 0.0) <= 0.05
        else:
            assert out.u == 0.0


@given(st.lists(st.floats(0.0001, 0.01), min_size=1, max_size=200), st.floats(0.0501, 1.0))
def test_a_lagging_controller_trips_the_guard_as_a_silent_one_does(gaps, lag):
    """Commands that all answer samples older than the budget keep nothing alive, however many arrive."""
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0)
    t = 0.0
    for gap in gaps:
        t += gap
        assert not g.accept(t, 3.0, True, False, sample_t=t - lag)
        out = g.output(t)
        assert out.u == 0.0 and out.tripped == (t > 0.05)


def test_the_simulator_dates_a_command_by_the_sample_it_answers():
    from eha.messages import ActuatorCommand, Request
    from eha.services.simulator.service import SimulatorService, SimulatorSettings

    sim = SimulatorService(SimulatorSettings(timing="free", rate_hz=1000.0), RecordingSession())
    given_u = []
    sim.plant.step = lambda t, dt, u, y, z: given_u.append(u)
    assert sim._cmd_arm(Request()).ok
    for k in range(60):
        sim._on_command(ActuatorCommand(source="c", seq=k, t=k * 1e-3, u=1.0, sol_y=True, sol_z=False,
                                        reply_to=k))
        sim._step(k)
    # Sample 5 was taken 55 ms before sample 60: its answer is stale, the fresh 1 V holds.
    sim._on_command(ActuatorCommand(source="c", seq=60, t=0.06, u=5.0, sol_y=True, sol_z=False, reply_to=5))
    sim._step(60)
    assert given_u[-1] == 1.0 and sim.guard.counters["rejected_stale"] == 1 and not sim.guard.tripped


def test_the_io_bridge_dates_a_command_by_the_read_time_of_its_sample():
    from eha.messages import ActuatorCommand, Request
    from eha.services.io_bridge.service import IoBridgeService, IoBridgeSettings

    bridge = IoBridgeService(IoBridgeSettings(fake={"source": "static", "realtime": False},
                                              guard=GuardSettings(timeout_s=0.05)), RecordingSession())
    bridge.hw.configure()
    bridge.hw.activate()

    def command(reply_to: int, u: float) -> bool:
        before = bridge.guard.counters["accepted"]
        bridge._on_command(ActuatorCommand(source="c", seq=reply_to, t=0.0, u=u, sol_y=True, sol_z=False,
                                           reply_to=reply_to))
        return bridge.guard.counters["accepted"] > before

    try:
        assert bridge._cmd_arm(Request()).ok
        bridge._read()  # sample 0
        assert command(0, 1.0)
        bridge._apply()
        bridge._t0 -= 0.03  # 30 ms pass (the service's clock is perf_counter() - _t0)
        bridge._read()  # sample 1
        assert command(1, 2.0) and not command(0, 3.0)  # an answer to 0 now would undo the newer one
        bridge._t0 -= 0.03  # sample 0 is 60 ms old, sample 1 30 ms
        assert not command(0, 4.0)
        assert bridge.guard.output(bridge.now()).u == 2.0
    finally:
        bridge.hw.deactivate()
        bridge.hw.close()
    c = bridge.guard.counters
    assert (c["rejected_superseded"], c["rejected_stale"]) == (1, 1)
