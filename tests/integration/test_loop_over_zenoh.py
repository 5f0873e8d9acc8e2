"""Simulator and controller as real processes closing the loop over Zenoh on loopback."""

from __future__ import annotations

import random
import signal
import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

from eha.cli.main import app
from eha.client import request, service_status
from eha.codec import decode_strict, encode
from eha.control.catalog import resolve_profile
from eha.messages import SCHEMA_VERSION, Ack, ActuatorState, ControlStatus, PlantTruth, SensorSample
from eha.plant import PlantParams
from eha.sim.closed_loop import run_closed_loop

from .conftest import wait_until

pytestmark = pytest.mark.integration
runner = CliRunner()


@pytest.fixture(scope="module")
def loop(rig):
    rig.start_together(("simulator", "timing=lockstep", "seed=3", "lockstep_timeout_s=3"), ("controller",))
    return rig


def run_profile(rig, profile: str, timeout: float = 120.0) -> list[ControlStatus]:
    """The engaged statuses of the run proper, from the armed sample to the one before ``done``.

    The controller engages provisionally from the sample after ``control/cmd/run`` until the
    actuator's arm acknowledgement arrives (a few samples in lock-step, more on a loaded
    machine); the run's clock starts again at arming, so those samples precede the run.
    """
    status = rig.collect(rig.keys.control_status, ControlStatus)
    try:
        ack = request(rig.session, rig.keys.command("control", "run"), {"profile": profile}, timeout=5.0)
        assert ack.ok, ack.message
        items = status.wait_for(lambda xs: any(x.done for x in xs), timeout)
    finally:
        status.close()
    done = next(x for x in items if x.done)
    start = done.t - float(ack.state["duration_s"])
    return [x for x in items if x.mode != "idle" and x.t > start + 1e-6]


def test_loop_tracks_dig_and_dump_like_the_in_process_loop(loop):
    trace = run_profile(loop, "dig-and-dump")
    ref = np.array([s.reference for s in trace])
    vel = np.array([s.velocity for s in trace])
    u = np.array([s.u for s in trace])
    seqs = [s.seq for s in trace]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    rmse_zenoh = float(np.sqrt(np.mean((ref - vel) ** 2)))
    inproc = run_closed_loop(resolve_profile("dig-and-dump"), PlantParams(), seed=3)
    rmse_inproc = float(np.sqrt(np.mean((inproc.reference - inproc.v_est) ** 2)))
    # Status is telemetry (Zenoh may drop it for a subscriber that falls behind under load);
    # nearly every sample of the run must still be seen, and never more than the run has
    # (its samples but the last, whose status is the idle ``done``).
    assert 0.99 * inproc.t.size <= len(trace) <= inproc.t.size - 1
    # Same kernels, same plant; only the noise realisation differs.
    assert rmse_zenoh == pytest.approx(rmse_inproc, rel=0.05)
    assert np.max(np.abs(u)) <= 6.4


def test_status_lists_services_and_cli_injects_faults(loop):
    result = runner.invoke(app, loop.cli_args() + ["status"])
    assert result.exit_code == 0, result.output
    assert "simulator" in result.output and "controller" in result.output
    truth = loop.collect(loop.keys.sim_truth, PlantTruth)
    try:
        result = runner.invoke(app, loop.cli_args() + ["inject", "leakage", "3.2"])
        assert result.exit_code == 0, result.output
        assert "leakage applied" in result.output
        after = truth.wait_for(lambda xs: any(x.leakage_coeff > 0 for x in xs), 5.0)
        k_l = [x.leakage_coeff for x in after if x.leakage_coeff > 0][-1]
        assert k_l == pytest.approx(3.2 / 60000 / np.sqrt(3.0e6), rel=1e-6)
        assert runner.invoke(app, loop.cli_args() + ["inject", "bulk-modulus", "1378e6"]).exit_code == 0
        truth.wait_for(lambda xs: any(x.bulk_modulus == 1378e6 for x in xs), 5.0)
        assert runner.invoke(app, loop.cli_args() + ["load", "163"]).exit_code == 0
        truth.wait_for(lambda xs: any(x.load_mass == 163 for x in xs), 5.0)
        assert runner.invoke(app, loop.cli_args() + ["inject", "clear"]).exit_code == 0
        truth.wait_for(lambda xs: xs[-1].leakage_coeff == 0 and xs[-1].bulk_modulus == 689e6, 5.0)
        bad = runner.invoke(app, loop.cli_args() + ["load", "500"])
        assert bad.exit_code == 2
    finally:
        truth.close()
        runner.invoke(app, loop.cli_args() + ["load", "0"])


def test_malformed_payloads_are_counted_and_dropped(loop):
    rng = random.Random(7)
    keys = loop.keys
    garbage = [bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 80))) for _ in range(40)]
    garbage += [msgpack.packb(x) for x in ([1, 2], {"schema": "actuator.command"}, {"u": float("nan")}, "x", None)]
    nan_cmd = msgpack.packb({"schema": "actuator.command", "version": SCHEMA_VERSION, "source": "evil", "seq": 1,
                             "t": 0.0, "u": float("nan"), "sol_y": True, "sol_z": True})
    garbage.append(nan_cmd)
    before = {s.instance: s.counters for s in service_status(loop.session, keys)}
    for payload in garbage:
        for key in (keys.sensor_raw, keys.actuator_command, keys.fault_dof):
            loop.session.put(key, payload)
    for payload in garbage[:10]:
        for reply in loop.session.get(keys.command("sim", "fault"), payload=payload, timeout=2.0):
            assert reply.ok is not None  # a refusal, not a crash
    n = len(garbage)
    key = f"dropped:{keys.actuator_command}"
    after = wait_until(lambda: {s.instance: s.counters for s in service_status(loop.session, keys)},
                       lambda c: c["simulator"].get(key, 0) >= before["simulator"].get(key, 0) + n
                       and c["controller"].get(f"dropped:{keys.fault_dof}", 0) >= n, 20.0, "every drop counted")
    assert after["simulator"].get(f"dropped:{keys.actuator_command}", 0) >= before["simulator"].get(
        f"dropped:{keys.actuator_command}", 0) + n
    # The controller acts on the newest sample only: bad payloads are dropped or superseded unread.
    def lost(counters):
        return counters.get(f"dropped:{keys.sensor_raw}", 0) + counters.get(f"superseded:{keys.sensor_raw}", 0)

    assert lost(after["controller"]) >= lost(before["controller"]) + n
    assert after["controller"].get(f"dropped:{keys.fault_dof}", 0) >= n
    assert set(loop.alive()) >= {"simulator", "controller"}
    # A well-formed command with an out-of-range voltage is clamped by the guard, not applied raw.
    guard = loop.collect(keys.actuator_state, ActuatorState)
    # A minimal rogue controller answering each sample with 99 V (lock-step needs the answers).
    answer = loop.session.declare_subscriber(keys.sensor_raw, lambda sample: _answer(loop, sample, 99.0))
    try:
        assert request(loop.session, keys.command("actuator", "arm")).ok
        states = guard.wait_for(lambda xs: sum(s.armed for s in xs) > 5, 10.0)
        assert max(abs(s.u) for s in states) == pytest.approx(6.4)
    finally:
        answer.undeclare()
        guard.close()
        request(loop.session, keys.command("actuator", "disarm"))


payloads = st.one_of(
    st.binary(max_size=120),
    st.dictionaries(st.sampled_from(["schema", "version", "source", "seq", "t", "u", "sol_y", "sol_z", "p_a",
                                     "p_b", "x", "dt", "value", "dof", "args", "reply_to"]),
                    st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(),
                              st.text(max_size=10), st.sampled_from(["sensor.sample", "actuator.command",
                                                                     "fault.dof", "operator.joystick", "request"])),
                    max_size=12).map(lambda d: msgpack.packb(d)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=payloads)
def test_hypothesis_payloads_on_every_subscribed_key_and_command(loop, payload):
    keys = loop.keys
    for key in (keys.sensor_raw, keys.actuator_command, keys.fault_dof, keys.joystick):
        loop.session.put(key, payload)
    for domain, verb in (("sim", "fault"), ("sim", "load"), ("actuator", "arm"), ("control", "mode"),
                         ("control", "gains")):
        for reply in loop.session.get(keys.command(domain, verb), payload=payload, timeout=2.0):
            assert reply.ok is not None
            ack = decode_strict(Ack, reply.ok.payload.to_bytes())
            # A fuzzed request may be well-formed by chance; it must never be an unhandled crash.
            assert ack.ok or ack.message


def test_services_survive_the_fuzzing_and_disarm(loop):
    assert set(loop.alive()) >= {"simulator", "controller"}
    request(loop.session, loop.keys.command("control", "stop"))
    counters = {s.instance: s.counters for s in service_status(loop.session, loop.keys)}
    assert not any(k.startswith("handler_error") for c in counters.values() for k in c)


def _answer(rig, sample, u: float) -> None:
    from eha.codec import decode_strict
    from eha.messages import ActuatorCommand

    msg = decode_strict(SensorSample, sample.payload.to_bytes())
    cmd = ActuatorCommand(source="rogue", seq=msg.seq, t=msg.t, u=u, sol_y=True, sol_z=False, reply_to=msg.seq)
    rig.session.put(rig.keys.actuator_command, encode(cmd))


def test_killed_controller_trips_the_guard_and_leaves_status_within_a_second(loop):
    states = loop.collect(loop.keys.actuator_state, ActuatorState)
    try:
        ack = request(loop.session, loop.keys.command("control", "run"), {"profile": "dig-and-dump"}, timeout=5.0)
        assert ack.ok
        states.wait_for(lambda xs: any(s.armed and abs(s.u) > 0.05 for s in xs), 20.0)
        killed_at = time.monotonic()
        loop.procs["controller"].send_signal(signal.SIGKILL)
        loop.procs["controller"].wait(5)
        while "controller" in loop.alive():
            assert time.monotonic() - killed_at < 1.0, "controller still listed 1 s after it was killed"
            time.sleep(0.02)
        tripped = states.wait_for(lambda xs: xs[-1].tripped, 5.0)[-1]
        assert tripped.u == 0.0 and not tripped.sol_y and not tripped.sol_z
        assert "no command" in tripped.reason or "no valid command" in tripped.reason
    finally:
        states.close()
    # The trip is latched: a restarted controller does not move the plant until a run re-arms.
    loop.start("controller")
    time.sleep(0.3)
    assert loop.collect(loop.keys.actuator_state, ActuatorState).wait_for(lambda xs: len(xs) > 2, 5.0)[-1].tripped
