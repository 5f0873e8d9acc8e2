"""Simulator and controller composed in one process (one Zenoh session) versus separate processes.

The guard's trip timing must not depend on the layout: when the controller dies
(separate process: SIGKILL) or hangs (composed: its loop thread blocks on its own
lock, as in a deadlock, while the process lives on), the actuator side reaches
its safe state within 60 ms of simulated time after the last command it got.
And a composed process still puts every message on the bus.
"""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest

from eha.client import request, service_status
from eha.compose import service_classes
from eha.control.catalog import resolve_profile
from eha.messages import ActuatorCommand, ActuatorState, ControlStatus, SensorSample
from eha.plant import PlantParams
from eha.service import ServiceHost
from eha.settings import load_settings
from eha.sim.closed_loop import run_closed_loop
from eha.zenoh_config import to_zenoh_config

from .conftest import run_over

pytestmark = pytest.mark.integration

#: The guard's default timeout (50 ms) plus one state period at 1 kHz and one period of slack.
SAFE_WITHIN_S = 0.060


class Composed:
    """simulator+controller on one session inside this test process, joined to the rig's hub."""

    def __init__(self, rig, *overrides: str) -> None:
        import zenoh

        specs = []
        for name in ("simulator", "controller"):
            cls, settings_cls = service_classes(name)
            specs.append((cls, load_settings(settings_cls, None, [f"zenoh.rig={rig.keys.rig}", *overrides],
                                             service=name).model_copy(update={"zenoh": rig.zenoh})))
        self.session = zenoh.open(to_zenoh_config(rig.zenoh))
        self.host = ServiceHost(specs, self.session)
        self.simulator, self.controller = self.host.services
        self.host.start()
        self.thread = threading.Thread(target=self.host.run, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.host.stop()
        self.thread.join(10)
        self.host.close()
        self.session.close()


def assert_safe_within_limit(commands, states) -> float:
    tripped = states.wait_for(lambda xs: any(s.tripped for s in xs), 10.0)
    first = next(s for s in tripped if s.tripped)
    before = [c for c in commands.snapshot() if c.t < first.t]
    assert before, "no command before the trip"
    assert (first.u, first.sol_y, first.sol_z) == (0.0, False, False)
    assert first.reason.startswith("no valid command")
    delay = first.t - before[-1].t
    assert delay <= SAFE_WITHIN_S, f"safe state {1e3 * delay:.1f} ms after the last command"
    return delay


def start_run_and_wait_moving(rig, states, attempts: int = 3) -> None:
    """Start dig-and-dump and wait until the motor moves.

    At 1 kHz in real time a loaded machine can trip the guard before the loop moves; such a
    run says nothing about what these tests check (the trip *after* the command path is cut),
    so it is started again, up to ``attempts`` runs.
    """
    for _ in range(attempts):
        mark = len(states.snapshot())
        ack = request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump"}, timeout=10.0)
        assert ack.ok, ack.message
        seen = states.wait_for(lambda xs: any((s.armed and abs(s.u) > 0.05) or s.tripped for s in xs[mark:]), 30.0)
        if any(s.armed and abs(s.u) > 0.05 for s in seen[mark:]):
            return
        states.wait_for(lambda xs: not xs[-1].armed, 10.0)  # the controller ends the tripped run
    raise AssertionError(f"the guard tripped before the motor moved in {attempts} runs")


def test_separate_controller_killed_safe_state_within_60_ms(rig):
    rig.start_together(("simulator", "timing=realtime", "state_every=1"), ("controller",))
    commands = rig.collect(rig.keys.actuator_command, ActuatorCommand)
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    try:
        start_run_and_wait_moving(rig, states)
        rig.procs["controller"].send_signal(signal.SIGKILL)
        rig.procs["controller"].wait(5)
        assert_safe_within_limit(commands, states)
    finally:
        commands.close()
        states.close()
        rig.stop("simulator")
        controller = rig.procs.pop("controller")
        if controller.poll() is None:  # the test failed before it killed the controller
            controller.kill()
            controller.wait(5)


def test_composed_controller_hangs_safe_state_within_60_ms_and_all_messages_on_the_bus(rig):
    composed = Composed(rig, "simulator:timing=realtime", "simulator:state_every=1")
    commands = rig.collect(rig.keys.actuator_command, ActuatorCommand)
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    samples = rig.collect(rig.keys.sensor_raw, SensorSample)
    status = rig.collect(rig.keys.control_status, ControlStatus)
    try:
        rig.wait_alive("simulator")
        rig.wait_alive("controller")
        start_run_and_wait_moving(rig, states)
        # Every stream of the composed loop reaches a subscriber outside the process.
        for stream in (commands, samples, status):
            stream.wait_for(lambda xs: len(xs) > 10, 10.0)
        # The controller hangs: its loop thread blocks on the controller's own lock for good.
        composed.controller._lock.acquire()
        try:
            assert_safe_within_limit(commands, states)
        finally:
            composed.controller._lock.release()
    finally:
        for c in (commands, states, samples, status):
            c.close()
        composed.close()


def lockstep_trace(rig) -> list:
    """The engaged statuses of one lock-step dig-and-dump run (a DROP stream: some may be missing)."""
    status = rig.collect(rig.keys.control_status, ControlStatus)
    try:
        rig.wait_alive("simulator")
        rig.wait_alive("controller")
        ack = request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump"}, timeout=10.0)
        assert ack.ok, ack.message
        items = status.wait_for(run_over, 180.0)
    finally:
        status.close()
    final = next((x for x in items if x.done), None)
    if final is not None:
        assert final.note == "", final.note
    trips = next(s.counters for s in service_status(rig.session, rig.keys) if s.service == "simulator")
    assert trips.get("guard_trips", 0) == 0
    return [x for x in items if x.mode != "idle"]


def same_samples(trace, reference: np.ndarray) -> tuple[list, np.ndarray]:
    """The received statuses that an in-process run also has, and their indices into it: one controller
    seq per sample, aligned where the received references match exactly (the run's first status may
    be lost, and the composed run has a status on each side of the in-process run's samples)."""
    rel = np.array([x.seq for x in trace]) - trace[0].seq
    refs = np.array([x.reference for x in trace])
    best = None
    for d in range(-5, 2000):
        keep = (rel + d >= 0) & (rel + d < reference.size)
        if keep.mean() < 0.99:
            break
        mismatch = float(np.max(np.abs(refs[keep] - reference[rel[keep] + d])))
        if best is None or mismatch < best[0]:
            best = (mismatch, d, keep)
    assert best is not None and best[0] < 1e-9, f"no alignment of the received references ({best[:2]})"
    _, d, keep = best
    return [x for x, k in zip(trace, keep) if k], rel[keep] + d


def test_composed_lockstep_loop_tracks_like_the_in_process_loop(rig):
    # A generous lock-step watchdog: this test is about tracking, and a busy 2-core CI
    # machine can delay one command by more than the default second.
    composed = Composed(rig, "simulator:timing=lockstep", "simulator:seed=3", "simulator:lockstep_timeout_s=30")
    try:
        trace = lockstep_trace(rig)
    finally:
        composed.close()
    inproc = run_closed_loop(resolve_profile("dig-and-dump"), PlantParams(), seed=3)
    # Both over the samples this process received (a loaded run lost 4 % of them in bursts, which
    # moved the composed run's RMSE 2.7 % against the full in-process run's).
    trace, idx = same_samples(trace, inproc.reference)
    rmse_composed = float(np.sqrt(np.mean(np.array([x.reference - x.velocity for x in trace]) ** 2)))
    rmse_inproc = float(np.sqrt(np.mean((inproc.reference - inproc.v_est)[idx] ** 2)))
    print(f"{len(trace)} of {inproc.reference.size} samples; RMSE composed {rmse_composed:.6f} in-process {rmse_inproc:.6f}")
    # On the same samples: equal to 5 digits in two idle runs, 0.39 % apart beside two burners (the
    # run starts at a sample the machine's timing chooses). The same loop as separate processes in
    # real time (1.7 % and 3.5 %) is test_loop_over_zenoh's.
    assert rmse_composed == pytest.approx(rmse_inproc, rel=0.02)
