"""Controller and simulator services closing the loop over Zenoh (lock-step) in every operating mode."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from eha.client import request
from eha.codec import encode
from eha.messages import ActuatorState, ControlStatus, FaultStatus, JoystickSample

from .conftest import run_over

pytestmark = pytest.mark.integration

KP, KI, DT = 4.0, 80.0, 1e-3  # controller defaults: eq-34 PID at the simulator's 1 kHz


@pytest.fixture(scope="module")
def loop(rig):
    # Composed as eha up runs them (the fast loop): a lock-step period costs a hand-off, not a round trip.
    rig.start("simulator+controller", "simulator:timing=lockstep", "simulator:seed=5", "simulator:plant.m_load=163",
              "simulator:lockstep_timeout_s=10", "controller:loop.latch_hold_s=0.5")
    return rig


class Joystick:
    """A test-published JoystickSample stream (200 Hz wall clock) with a settable value."""

    def __init__(self, rig) -> None:
        self.rig, self.value, self._stop = rig, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(0.005):
            msg = JoystickSample(source="test-joystick", seq=seq, t=seq * 0.005, value=self.value)
            self.rig.session.put(self.rig.keys.joystick, encode(msg))
            seq += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


def cmd(rig, verb, **args):
    ack = request(rig.session, rig.keys.command("control", verb), args, timeout=5.0)
    assert ack.ok, ack.message
    return ack


def home(rig, status):
    """Reset the plant; return once the controller has accepted a sample of the reset rod.

    The rod jumps home at once: the controller rejects the first samples after the jump as a
    position step until enough consistent ones rebase it (eha.sanity.Plausibility), and a rejected
    sample is not answered at the start of a run, which in lock-step trips the guard after
    lockstep_timeout_s. A control status is published only for an accepted sample.
    """
    ack = request(rig.session, rig.keys.command("sim", "reset"), timeout=5.0)
    assert ack.ok
    status.wait_for(lambda xs: xs and xs[-1].t > ack.state["t"], 30.0)


def seq_span(items, predicate) -> int:
    """Samples from the first to the last status satisfying ``predicate`` (one seq a sample): a
    count that lost statuses in between do not shrink."""
    seqs = [x.seq for x in items if predicate(x)]
    return seqs[-1] - seqs[0] + 1 if seqs else 0


def n_in_mode(mode, n):
    return lambda xs: sum(x.mode == mode for x in xs) >= n


def test_input_and_reference_profiles(loop):
    status = loop.collect(loop.keys.control_status, ControlStatus)
    try:
        home(loop, status)
        cmd(loop, "run", profile="step-input-1v", mode="input")
        items = status.wait_for(lambda xs: run_over(xs, "input"), 120.0)
        run = [x for x in items if x.mode == "input"]
        u = np.array([x.u for x in run])
        assert set(np.round(u, 12)) == {0.0, 1.0}
        assert 2900 <= seq_span(run, lambda x: x.u == 1.0) <= 3001  # 1 V for 3 s at 1 kHz
        assert max(x.velocity for x in run) > 0.005  # open loop: the arm moves
        n0 = len(items)
        home(loop, status)  # the 4 s step moves 0.2 m of the 0.25 m half stroke
        cmd(loop, "run", profile="step-0.05", mode="reference")
        items = status.wait_for(lambda xs: run_over(xs[n0:], "reference"), 120.0)[n0:]
        ref_run = [x for x in items if x.mode == "reference"]
        ref = np.array([x.reference for x in ref_run])
        vel = np.array([x.velocity for x in ref_run])
        on = np.flatnonzero(ref == 0.05)
        assert 3900 <= seq_span(ref_run, lambda x: x.reference == 0.05) <= 4001
        assert abs(vel[on[-1]] - 0.05) < 0.01  # tracks by the end of the 4 s step
        assert all(abs(x.u) <= 6.4 for x in ref_run)
    finally:
        status.close()


def test_joystick_modes_mode_switches_are_bumpless_and_idle_disarms(loop):
    status = loop.collect(loop.keys.control_status, ControlStatus)
    states = loop.collect(loop.keys.actuator_state, ActuatorState)
    stick = Joystick(loop)
    try:
        home(loop, status)
        stick.value = 0.15
        cmd(loop, "mode", mode="joystick-input")
        items = status.wait_for(n_in_mode("joystick-input", 800), 120.0)
        ji = [x for x in items if x.mode == "joystick-input"]
        assert ji[-1].u == pytest.approx(0.15 * 6.4)
        stick.value = 0.3  # wait until the controller has it, then switch
        status.wait_for(lambda xs: xs[-1].u == pytest.approx(0.3 * 6.4), 30.0)
        # Open -> closed loop mid-run.
        cmd(loop, "mode", mode="joystick-reference")
        items = status.wait_for(n_in_mode("joystick-reference", 2500), 120.0)
        k = next(i for i, x in enumerate(items) if x.mode == "joystick-reference")
        last_open, first_closed = items[k - 1], items[k]
        assert last_open.mode == "joystick-input"
        assert first_closed.reference == pytest.approx(0.3 * 0.07)
        # PID tracking bound: the jump is exactly the proportional action on the error
        # change plus one integration step (derivative on measurement restarts at 0).
        jump = first_closed.u - last_open.u
        expected = KP * (first_closed.error - last_open.error)
        assert abs(jump - expected) <= KI * DT * abs(first_closed.error) + 2e-3
        jr = [x for x in items if x.mode == "joystick-reference"]
        assert abs(jr[-1].velocity - 0.021) < 0.008
        # Closed loop: controller kind switch pid -> ftc mid-run (FOPIDs tracked the PID).
        n0 = len(items)
        cmd(loop, "gains", set="controller", kind="ftc")
        items = status.wait_for(lambda xs: len(xs) > n0 + 500, 60.0)
        u = np.array([x.u for x in items[n0 - 200:]])
        steps = np.abs(np.diff(u))
        assert steps.max() < 0.25, steps.max()
        assert items[-1].weights == (1.0, 0.0) and not items[-1].latched
        # Closed -> open: the applied input is the operator's, by definition.
        stick.value = -0.25
        cmd(loop, "mode", mode="joystick-input")
        items = status.wait_for(lambda xs: sum(x.mode == "joystick-input" and x.u == pytest.approx(-1.6)
                                               for x in xs) > 100, 60.0)
        cmd(loop, "mode", mode="idle")
        states.wait_for(lambda xs: not xs[-1].armed, 10.0)
        n1 = len(status.snapshot())
        status.wait_for(lambda xs: len(xs) > n1 + 20 and xs[-1].mode == "idle", 30.0)
    finally:
        stick.close()
        status.close()
        states.close()
        request(loop.session, loop.keys.command("control", "mode"), {"mode": "idle"})
        request(loop.session, loop.keys.command("control", "gains"), {"set": "controller", "kind": "pid"})


def test_gains_commands_merge_and_refuse_invalid(loop):
    ack = cmd(loop, "gains", set="faulty", kp=12.0)
    assert ack.state["faulty"]["kp"] == 12.0 and ack.state["faulty"]["ki"] == 370.0
    bad = request(loop.session, loop.keys.command("control", "gains"), {"set": "healthy", "mu": 3.0})
    assert not bad.ok and "invalid healthy" in bad.message
    ack = cmd(loop, "maintenance")
    assert "latch cleared" in ack.message


def test_fault_status_latches_the_arbiter_and_maintenance_clears_it(loop):
    status = loop.collect(loop.keys.control_status, ControlStatus)
    stick = Joystick(loop)  # centred: hold the position in closed loop
    stop = threading.Event()

    def detector():
        seq = 0
        while not stop.wait(0.005):
            msg = FaultStatus(source="test-detector", seq=seq, t=seq * 0.005, dof=0.8, dof_sigma=0.5,
                              dof_l=0.5, dof_4=0.5, detected=True, window_t0=0.0, window_t1=seq * 0.005)
            loop.session.put(loop.keys.fault_dof, encode(msg))
            seq += 1

    pub = threading.Thread(target=detector, daemon=True)
    # A fault status counts only while its detector is alive (liveliness).
    token = loop.session.liveliness().declare_token(loop.keys.alive("test-detector"))
    try:
        home(loop, status)
        cmd(loop, "gains", set="controller", kind="ftc")
        cmd(loop, "mode", mode="joystick-reference")
        status.wait_for(n_in_mode("joystick-reference", 200), 60.0)
        pub.start()
        items = status.wait_for(lambda xs: any(x.latched for x in xs), 60.0)
        k = next(i for i, x in enumerate(items) if x.latched)
        before, first = items[k - 1], items[k]
        assert before.weights == (1.0, 0.0) and before.dof_set == 0.0
        assert first.dof_set == 0.8 and first.weights == (0.0, 1.0) and first.u == first.u_f
        # Bumpless latch: at the switching sample the faulty FOPID (tracking the applied
        # output) agrees with the healthy one to within its own one-sample action; without
        # tracking the two differ by volts (docs/control.md: 1.67 V).
        assert abs(first.u_f - first.u_h) < 0.1
        stop.set()
        pub.join(2)
        # The repaired system's detector restarts without an indication.
        loop.session.put(loop.keys.fault_dof, encode(FaultStatus(
            source="test-detector", seq=10**6, t=0.0, dof=0.0, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
            detected=False, window_t0=0.0, window_t1=0.0)))
        ack = cmd(loop, "maintenance")
        assert "latch cleared" in ack.message
        n0 = len(status.snapshot())
        # Longer than the 0.5 s hold: the stale pre-repair indication does not re-latch.
        items = status.wait_for(lambda xs: len(xs) > n0 + 800, 30.0)
        # Statuses sent before the ack may still be arriving (many, on a busy machine): from the
        # first unlatched one on, none may latch again.
        cleared = next((i for i in range(n0, len(items)) if not items[i].latched), None)
        assert cleared is not None, "still latched 800 statuses after maintenance"
        assert not any(x.latched for x in items[cleared:]) and items[-1].weights == (1.0, 0.0)
        cmd(loop, "mode", mode="idle")
    finally:
        stop.set()
        token.undeclare()
        stick.close()
        status.close()
        request(loop.session, loop.keys.command("control", "mode"), {"mode": "idle"})
        request(loop.session, loop.keys.command("control", "gains"), {"set": "controller", "kind": "pid"})


def test_cli_operates_the_controller_and_the_scripted_joystick_drives_it(loop, tmp_path):
    from typer.testing import CliRunner

    from eha.cli.main import app

    runner = CliRunner()
    status = loop.collect(loop.keys.control_status, ControlStatus)
    trace = tmp_path / "stick.csv"
    trace.write_text("time,value\n0,0\n0.2,0.25\n0.6,0.25\n")
    try:
        home(loop, status)
        res = runner.invoke(app, loop.cli_args() + ["gains", "--set", "healthy", "--kp", "5.0"])
        assert res.exit_code == 0 and "healthy updated" in res.output, res.output
        res = runner.invoke(app, loop.cli_args() + ["mode", "joystick-input"])
        assert res.exit_code == 0 and "mode joystick-input" in res.output, res.output
        res = runner.invoke(app, loop.cli_args() + ["joystick", "script", str(trace), "--rate", "200"])
        assert res.exit_code == 0 and "published 122 joystick samples" in res.output, res.output
        items = status.wait_for(lambda xs: any(x.u == pytest.approx(0.25 * 6.4) for x in xs)
                                and xs[-1].u == 0.0, 30.0)
        assert max(x.u for x in items) == pytest.approx(0.25 * 6.4)
        res = runner.invoke(app, loop.cli_args() + ["mode", "idle"])
        assert res.exit_code == 0, res.output
        res = runner.invoke(app, loop.cli_args() + ["maintenance", "done"])
        assert res.exit_code == 0 and "latch cleared" in res.output
        res = runner.invoke(app, loop.cli_args() + ["profile", "step-0.05"])
        assert res.exit_code == 0 and "'step-0.05' (6.0 s)" in res.output, res.output
        res = runner.invoke(app, loop.cli_args() + ["mode", "reference"])
        assert res.exit_code == 0 and "mode reference" in res.output, res.output
        status.wait_for(lambda xs: xs[-1].mode == "reference" and xs[-1].profile == "step-0.05", 30.0)
    finally:
        status.close()
        runner.invoke(app, loop.cli_args() + ["mode", "idle"])
