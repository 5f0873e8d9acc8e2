"""The io-bridge process with hardware=fake over Zenoh on loopback: rate, guard, trips, bad payloads."""

from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest

from eha.client import request, service_status
from eha.codec import decode_strict, encode
from eha.hardware import MotorStage
from eha.messages import ActuatorCommand, ActuatorState, SensorSample
from eha.service import publisher_options

from .conftest import wait_until

pytestmark = pytest.mark.integration

NAME = "io-bridge"
U = 2.0


def start_bridge(rig, *overrides: str) -> subprocess.Popen:
    """Start the bridge on the harness, after stopping what a failed test may have left."""
    stop_leftovers(rig)
    return rig.start(NAME, *overrides)


def stop_leftovers(rig) -> None:
    """A failed test may have left its processes: two bridges on one rig would mix their streams."""
    for name in (NAME, "controller", f"{NAME}+controller"):
        if name in rig.procs:
            rig.stop(name)


class Responder:
    """Answers every sensor sample with a command while ``on`` (a stand-in for the controller)."""

    def __init__(self, rig, u: float = U) -> None:
        self.on = False
        self.u = u
        self._pub = rig.session.declare_publisher(rig.keys.actuator_command,
                                                  **publisher_options(rig.keys, rig.keys.actuator_command))
        self._sub = rig.session.declare_subscriber(rig.keys.sensor_raw, self._answer)
        self._lock = threading.Lock()

    def _answer(self, sample) -> None:
        if not self.on:
            return
        msg = decode_strict(SensorSample, sample.payload.to_bytes())
        with self._lock:
            self._pub.put(encode(ActuatorCommand(source="test", seq=msg.seq, t=msg.t, u=self.u, sol_y=True,
                                                 reply_to=msg.seq)))

    def close(self) -> None:
        self._sub.undeclare()
        with self._lock:  # a callback may still be putting: undeclaring under it raised "Already borrowed"
            self._pub.undeclare()


def counters(rig) -> dict[str, int]:
    for st in service_status(rig.session, rig.keys, timeout=2.0):
        if st.instance == NAME:
            return st.counters
    raise AssertionError("io-bridge did not answer status")


def test_samples_guard_trip_latch_and_bad_payloads(rig):
    proc = start_bridge(rig, "rate_hz=100", "guard.timeout_s=0.3")
    raw = rig.collect(rig.keys.sensor_raw, SensorSample)
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    responder = Responder(rig)
    stage = MotorStage()
    try:
        # Publishes at the configured rate, disarmed, outputs safe.
        items = raw.wait_for(lambda xs: len(xs) >= 150, 10.0)
        assert all(x.dt == 0.01 for x in items) and all(b.seq > a.seq for a, b in zip(items, items[1:]))
        # The median interval: robust to the odd stall of a loaded machine (counted as overruns).
        interval = float(np.median(np.diff([x.t for x in items])))
        assert 0.009 < interval < 0.011, interval
        assert 4.0e5 < items[-1].p_a < 7.0e5 and items[-1].adc_a is not None
        assert states.wait_for(lambda xs: len(xs) > 10, 5.0)
        assert all(not s.armed and s.u == 0.0 and not s.sol_y and not s.sol_z for s in states.snapshot())
        c = counters(rig)
        assert c["pwm_duty_ppm"] == round(stage.zero_duty * 1e6) and c["gpio_sol_y"] == c["gpio_sol_z"] == 0

        # Armed, commands reach the fake PWM and solenoid pins, and the fake plant moves.
        x0 = raw.snapshot()[-1].x
        responder.on = True
        ack = request(rig.session, rig.keys.command("actuator", "arm"))
        assert ack.ok and "seq" in ack.state
        states.wait_for(lambda xs: any(s.armed and not s.tripped and s.u == U and s.sol_y for s in xs), 5.0)
        c = counters(rig)
        assert c["pwm_duty_ppm"] == round(float(stage.duty(U)) * 1e6)
        assert (c["gpio_sol_y"], c["gpio_sol_z"]) == (1, 0)
        raw.wait_for(lambda xs: xs[-1].x > x0 + 0.003, 5.0)

        # No more commands: trips to 0 V and solenoids off ... A last command answering a sample
        # three periods old still has its latency taken (against its own sample, late as it is).
        responder.on = False
        before, deadline = None, time.monotonic() + 5.0
        while True:  # until the responder's last answer has landed: two equal readings
            now = counters(rig).get("latency_n", 0)
            if now == before:
                break
            assert time.monotonic() < deadline, "latency_n does not settle"
            before = now
            time.sleep(0.2)
        old = raw.snapshot()[-3]
        rig.session.put(rig.keys.actuator_command, encode(ActuatorCommand(
            source="test", seq=old.seq, t=old.t, u=U, sol_y=True, reply_to=old.seq)))
        wait_until(lambda: counters(rig).get("latency_n", 0), lambda n: n > before, 5.0, "the late command's latency")
        assert counters(rig)["latency_n"] == before + 1
        tripped = states.wait_for(lambda xs: xs[-1].tripped, 5.0)[-1]
        assert (tripped.u, tripped.sol_y, tripped.sol_z) == (0.0, False, False)
        assert tripped.reason.startswith("no valid command")
        c = counters(rig)
        assert c["pwm_duty_ppm"] == round(stage.zero_duty * 1e6) and c["gpio_sol_y"] == 0

        # ... latched: commands are ignored until re-armed.
        n_trip = len(states.snapshot())
        responder.on = True
        time.sleep(1.0)
        after = states.snapshot()[n_trip:]
        assert after and all(s.tripped and s.u == 0.0 for s in after)
        assert counters(rig)["guard_ignored_not_armed"] > 0

        # Bad payloads are counted, not fatal.
        rig.session.put(rig.keys.actuator_command, b"\x00 not msgpack")
        rig.session.put(rig.keys.actuator_command, encode(
            ActuatorCommand(source="test", seq=0, t=0.0, u=1.0, sol_y=True, sol_z=True)))
        time.sleep(0.5)
        c = counters(rig)
        assert c[f"dropped:{rig.keys.actuator_command}"] >= 1 and c["guard_rejected_both_solenoids"] >= 1
        assert proc.poll() is None
        n = len(raw.snapshot())
        raw.wait_for(lambda xs: len(xs) > n + 20, 5.0)

        # Re-armed, it runs again.
        assert request(rig.session, rig.keys.command("actuator", "arm")).ok
        n = len(states.snapshot())
        states.wait_for(lambda xs: any(s.armed and not s.tripped and s.u == U for s in xs[n:]), 5.0)
        assert request(rig.session, rig.keys.command("actuator", "disarm")).ok
        responder.on = False
    finally:
        responder.close()
        raw.close()
        states.close()
        rc = rig.stop(NAME)
    assert rc == 0


def test_an_i2c_error_trips_and_refuses_arming_until_readings_return(rig):
    fault_at, fault_len = 4.0, 1.5
    start_bridge(rig, "rate_hz=100", "guard.timeout_s=0.3", f"fake.i2c_fault_at_s={fault_at}",
                 f"fake.i2c_fault_duration_s={fault_len}")
    raw = rig.collect(rig.keys.sensor_raw, SensorSample)
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    responder = Responder(rig)
    try:
        responder.on = True
        assert request(rig.session, rig.keys.command("actuator", "arm")).ok
        states.wait_for(lambda xs: any(s.armed and not s.tripped and s.u == U for s in xs), 5.0)
        tripped = states.wait_for(lambda xs: xs[-1].tripped, fault_at + 5.0)[-1]
        assert "ADCBusError" in tripped.reason and "Remote I/O" in tripped.reason
        assert (tripped.u, tripped.sol_y, tripped.sol_z) == (0.0, False, False)
        if tripped.t < fault_at + fault_len - 0.3:  # still inside the fault window
            ack = request(rig.session, rig.keys.command("actuator", "arm"))
            assert not ack.ok and "hardware fault" in ack.message
        # Readings come back after the window, with a gap in seq; the trip stays latched.
        items = raw.wait_for(lambda xs: xs[-1].t > fault_at + fault_len + 0.2, 10.0)
        gap = [b.seq - a.seq for a, b in zip(items, items[1:]) if b.t > fault_at > a.t - 0.02]
        assert max(gap) > 1
        assert not any(fault_at + 0.05 < x.t < fault_at + fault_len - 0.05 for x in items)
        assert states.snapshot()[-1].tripped
        assert counters(rig)["hardware_errors:ADCBusError"] >= 100
        assert request(rig.session, rig.keys.command("actuator", "arm")).ok
        n = len(states.snapshot())
        states.wait_for(lambda xs: any(s.armed and not s.tripped and s.u == U for s in xs[n:]), 5.0)
        responder.on = False
    finally:
        responder.close()
        raw.close()
        states.close()
        rc = rig.stop(NAME)
    assert rc == 0


def test_the_controller_closes_the_loop_through_the_bridge(rig):
    """The same contract as the simulator: the controller runs a profile against the fake-plant bridge."""
    # A 0.2 s watchdog: on this shared 2-core machine the controller process stalls past
    # the default 50 ms now and then (the trip itself is tested above).
    start_bridge(rig, "rate_hz=100", "fake.plant.m_load=163", "guard.timeout_s=0.2")
    rig.start("controller")
    try:
        step_follows_through_the_bridge(rig)
    finally:
        rig.stop("controller")
        rc = rig.stop(NAME)
    assert rc == 0


def step_follows_through_the_bridge(rig) -> None:
    """Run step-0.05 through the bridge: it ends by itself, the rod follows, the guard never trips."""
    from eha.messages import ControlStatus

    status = rig.collect(rig.keys.control_status, ControlStatus)
    try:
        assert request(rig.session, rig.keys.command("control", "run"), {"profile": "step-0.05"}).ok
        items = status.wait_for(lambda xs: any(x.done for x in xs), 20.0)
        final = next(x for x in items if x.done)
        assert final.note == ""  # ended by the profile, not by a guard trip
        run = [x for x in items if x.mode != "idle" and x.reference > 0.04]
        assert run and max(x.velocity for x in run) > 0.03  # the rod followed the step
        c = counters(rig)
        assert c["guard_accepted"] > 300 and c.get("guard_trips", 0) == 0
    finally:
        status.close()


def test_the_pi_layout_bridge_and_controller_in_one_process_close_the_loop(rig):
    """deploy/pi.toml's fast loop: io-bridge+controller composed, closing the loop as separate ones do."""
    stop_leftovers(rig)
    composed = f"{NAME}+controller"
    # The same 0.2 s watchdog as above: beside two CPU burners and the suite, a composed process
    # stalled for 0.155 s once (load average 17 on 2 cores).
    rig.start(composed, "io-bridge:rate_hz=100", "io-bridge:fake.plant.m_load=163", "io-bridge:guard.timeout_s=0.2")
    try:
        step_follows_through_the_bridge(rig)
    finally:
        rc = rig.stop(composed)
    assert rc == 0
