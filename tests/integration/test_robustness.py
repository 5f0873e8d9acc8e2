"""Issue 11's findings, each re-run against the controller with a scripted actuator side.

Every test starts its own controller and the scripted actuator of
:mod:`tests.integration.fake_actuator` (same keys and messages as the
simulator), so it controls exactly what the controller sees.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import pytest

from eha.client import request
from eha.codec import decode_strict, encode
from eha.messages import ControlStatus, FaultStatus, JoystickSample, ServiceStatus

from .conftest import wait_until
from .fake_actuator import FakeActuator

pytestmark = pytest.mark.integration


def threads_of(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("Threads:"))


def status_of(rig, name: str, timeout: float = 1.0) -> tuple[float, ServiceStatus | None]:
    """Round trip of one status query [s] and the status (None if unanswered)."""
    t0 = time.perf_counter()
    for reply in rig.session.get(rig.keys.status(name), timeout=timeout):
        if reply.ok is not None:
            return time.perf_counter() - t0, decode_strict(ServiceStatus, reply.ok.payload.to_bytes())
    return time.perf_counter() - t0, None


def counters(rig, name: str = "controller") -> dict[str, int]:
    _, st = status_of(rig, name, timeout=3.0)
    assert st is not None
    return st.counters


@contextmanager
def controller(rig, *overrides: str, disarm: str = "answer", request_timeout_s: float = 5.0):
    act = FakeActuator(rig.session, rig.keys, disarm=disarm)
    proc = rig.start("controller", f"request_timeout_s={request_timeout_s}", *overrides)
    try:
        yield act, proc
    finally:
        try:
            if "controller" in rig.procs:
                rig.stop("controller", timeout=20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            raise
        finally:
            act.close()


def cmd(rig, verb: str, timeout: float = 8.0, **args):
    return request(rig.session, rig.keys.command("control", verb), args, timeout=timeout)


def test_a_disarm_that_never_answers_costs_no_thread_per_sample(rig):
    # The issue: with actuator/cmd/disarm unanswered, 25 -> 1731 threads in 2 s and status unanswered.
    with controller(rig, disarm="hang", request_timeout_s=2.0) as (act, proc):
        base = threads_of(proc.pid)
        worst_threads, worst_latency = base, 0.0
        stop = threading.Event()

        def watch():
            nonlocal worst_threads, worst_latency
            while not stop.wait(0.1):
                worst_threads = max(worst_threads, threads_of(proc.pid))
                latency, st = status_of(rig, "controller", timeout=1.0)
                worst_latency = max(worst_latency, latency if st is not None else float("inf"))

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            for _ in range(3):
                assert cmd(rig, "run", profile="step-input-1v", mode="input").ok
                act.wait_commands(lambda cs: len(cs) > 50, 10.0)
                # A trip ends the run: its disarm hangs, and the next arm waits behind it while
                # samples keep arriving at 1 kHz (the old code started a thread for each).
                act.state(armed=True, tripped=True, reason="test trip")
                time.sleep(0.3)
            t0 = time.monotonic()
            ack = cmd(rig, "stop", timeout=10.0)
            stop_s = time.monotonic() - t0
        finally:
            stop.set()
            watcher.join(3)
        assert not ack.ok and "did not confirm the disarm" in ack.message
        assert stop_s < 2 * 2.0 + 2.0  # bounded by the request timeouts, not by a backlog
        assert worst_threads <= base + 2, (base, worst_threads)
        assert worst_latency < 0.5, worst_latency
        c = counters(rig)
        assert c.get("actuator_disarm_failed", 0) >= 1
        t0 = time.monotonic()
        assert rig.stop("controller", timeout=15.0) == 0  # SIGTERM is honoured (within the timeouts)
        assert time.monotonic() - t0 < 10.0


def test_one_wild_seq_a_foreign_trip_and_a_position_spike_do_not_end_or_wreck_a_run(rig):
    with controller(rig) as (act, proc):
        status = rig.collect(rig.keys.control_status, ControlStatus)
        try:
            assert cmd(rig, "run", profile="step-0.05", mode="reference").ok  # 1 s at ref 0, then 0.05 m/s
            cmds = act.wait_commands(lambda cs: len(cs) > 100, 10.0)
            # Each bad sample is sent alone, the stream held until the controller has taken it:
            # a busy controller supersedes a sample by its successor (subscribe_latest).
            # A spike of x + 0.5 m while the reference is 0: answered with the held output.
            with act.held() as k:
                act.sample(x=0.5)  # the next sample of the stream, 0.5 m away
                act.wait_commands(lambda cs: any(c.reply_to == k for c in cs), 5.0)
            spike = [c for c in act.answered() if c.reply_to == k]
            before = [c for c in act.answered() if c.reply_to < k]
            assert spike and spike[0].u == before[-1].u and abs(spike[0].u) < 0.1
            # One sample with seq = 2**62 (a restart of the source; not answered: its time is not
            # the run's), then the real stream (a restart again), whose samples are answered at once.
            with act.held():
                act.sample(seq=2**62)
                wait_until(lambda: status_of(rig, "controller")[1],
                           lambda st: st is not None and st.counters["source_restarts"] >= 1, 10.0,
                           "the wild seq counted as a restart")
            k = act.now()
            cmds = act.wait_commands(lambda cs: any(c.reply_to and k + 200 <= c.reply_to < 2**61 for c in cs), 10.0)
            # A tripped state from another source does not end the run.
            act.state(armed=True, tripped=True, reason="spoofed", source="intruder")
            k = act.now()
            cmds = act.wait_commands(lambda cs: any(c.reply_to and k + 200 <= c.reply_to < 2**61 for c in cs), 10.0)
            t0 = cmds[0].t
            ref_zero = [c for c in cmds if c.reply_to is not None and c.reply_to < 2**61 and c.t - t0 < 0.9]
            assert max(abs(c.u) for c in ref_zero) < 0.5  # the spike never reached the loop
            assert not any(x.done for x in status.snapshot())
            c = counters(rig)
            assert c["implausible:position_step"] >= 1 and c["held_outputs"] >= 1
            assert c["source_restarts"] >= 2
            assert c["actuator_state_foreign_source"] >= 1
        finally:
            status.close()


def test_outside_disarm_goes_idle_with_a_note_and_rearm_ramps_from_zero(rig):
    with controller(rig) as (act, proc):
        status = rig.collect(rig.keys.control_status, ControlStatus)
        try:
            # The rod does not move: closed loop at full stick winds the output up.
            rig.session.put(rig.keys.joystick, encode(JoystickSample(source="test", seq=0, t=0.0, value=1.0)))
            time.sleep(0.2)
            assert cmd(rig, "mode", mode="joystick-reference").ok
            act.wait_commands(lambda cs: any(abs(c.u) > 3.0 for c in cs), 20.0)
            act.state(armed=False, tripped=False, reason="e-stop")
            items = status.wait_for(lambda xs: any(x.done for x in xs), 5.0)
            end = next(x for x in items if x.done)
            assert end.mode == "idle" and "disarmed outside the controller" in end.note
            n = len(act.commands)
            assert cmd(rig, "mode", mode="joystick-reference").ok
            cmds = act.wait_commands(lambda cs: len(cs) > n + 400, 10.0)[n:]
            first = [c for c in cmds if c.u != 0.0 or c is cmds[0]]
            t0 = cmds[0].t
            assert cmds[0].u == 0.0  # not the wound-up 6.4 V
            assert all(abs(c.u) <= 6.4 * (c.t - t0) / 0.2 + 1e-6 for c in cmds[:200]), first[:5]
            assert max(abs(c.u) for c in cmds) > 1.0  # and it does control again
            assert cmd(rig, "stop").ok
        finally:
            status.close()


# The detector's process only holds its liveliness token; the test publishes its statuses, so that
# the indication starts exactly when the test wants it (a latch needs 2 s of it).
FAKE_DETECTOR = """
import sys, time, zenoh
from eha.keys import Keys
from eha.zenoh_config import ZenohSettings, to_zenoh_config
keys = Keys(sys.argv[2])
with zenoh.open(to_zenoh_config(ZenohSettings(rig=sys.argv[2], connect=[sys.argv[1]]))) as s:
    token = s.liveliness().declare_token(keys.alive("fake-detector"))
    while True:
        time.sleep(1)
"""


def indicate(rig, seconds: float, source: str = "fake-detector") -> None:
    """Publish a detected leak (DoF 0.75) every 5 ms for ``seconds``."""
    for seq in range(int(seconds / 0.005)):
        rig.session.put(rig.keys.fault_dof, encode(FaultStatus(
            source=source, seq=seq, t=seq * 0.005, dof=0.75, dof_sigma=0.5, dof_l=0.5, dof_4=0.5, detected=True,
            window_t0=0.0, window_t1=0.0)))
        time.sleep(0.005)


@pytest.mark.parametrize("kill", [True, False], ids=["detector-killed", "detector-alive"])
def test_a_killed_detector_latches_nothing(rig, kill):
    with controller(rig, "loop.latch_hold_s=2.0") as (act, proc):
        status = rig.collect(rig.keys.control_status, ControlStatus)
        detector = subprocess.Popen([sys.executable, "-c", FAKE_DETECTOR, rig.hub_endpoint, rig.keys.rig])
        try:
            rig.wait_alive("fake-detector", detector, timeout=60.0)
            assert cmd(rig, "mode", mode="joystick-reference").ok
            if kill:
                indicate(rig, 0.8)  # detecting, not yet latched (2 s hold)
                detector.send_signal(signal.SIGKILL)
                detector.wait(5)
                items = status.wait_for(lambda xs: sum("not alive" in x.note for x in xs) > 3000, 30.0)
                assert not any(x.latched for x in items)
                assert counters(rig)["fault_status_unusable"] >= 1
            else:
                # The same indication from a live detector does latch: the test can fail.
                indicate(rig, 4.0)
                status.wait_for(lambda xs: any(x.latched for x in xs), 20.0)
            assert cmd(rig, "stop").ok
        finally:
            detector.kill()
            detector.wait(5)
            status.close()


def test_a_silent_detector_latches_nothing(rig):
    with controller(rig, "loop.latch_hold_s=3.0", "fault_max_age_s=1.0") as (act, proc):
        status = rig.collect(rig.keys.control_status, ControlStatus)
        token = rig.session.liveliness().declare_token(rig.keys.alive("quiet-detector"))
        try:
            assert cmd(rig, "mode", mode="joystick-reference").ok
            indicate(rig, 0.5, source="quiet-detector")  # then silence: alive, but wedged
            items = status.wait_for(lambda xs: sum("old" in x.note for x in xs) > 3000, 20.0)
            assert not any(x.latched for x in items)
            assert cmd(rig, "stop").ok
        finally:
            token.undeclare()
            status.close()


def test_the_simulator_publishes_a_final_safe_state_when_it_stops(rig):
    from eha.messages import ActuatorState

    rig.start("simulator", "timing=realtime")
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    try:
        assert request(rig.session, rig.keys.command("actuator", "arm"), timeout=10.0).ok
        states.wait_for(lambda xs: any(x.armed for x in xs), 10.0)
        assert rig.stop("simulator") == 0
        last = states.wait_for(lambda xs: xs and xs[-1].reason == "service stopping", 10.0)[-1]
        assert not last.armed and last.u == 0.0 and not last.sol_y and not last.sol_z
    finally:
        states.close()
