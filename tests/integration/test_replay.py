"""A recorded 7 L/min leak run replayed at --speed max into a fresh fault detector gives the live decisions."""

from __future__ import annotations

import time

import numpy as np
import pytest
from typer.testing import CliRunner

from eha.cli.main import app
from eha.client import request, service_status
from eha.keys import Keys
from eha.messages import FaultStatus
from eha.processes import stop_processes
from eha.recording_mcap import read_mcap_manifest
from eha.recordings import iter_messages

from .conftest import Rig, wait_until

pytestmark = pytest.mark.integration

DETECTOR = ("method=flow_balance", "batch_s=0.01")
INPUTS = ["sensor_raw"]  # the flow balance needs only the samples (each carries the applied command)


def counters(rig: Rig, instance: str) -> dict[str, int]:
    """The counters of ``instance``; empty if it did not answer within the status timeout."""
    return next((s.counters for s in service_status(rig.session, rig.keys) if s.instance == instance), {})


def test_replay_at_max_speed_reproduces_the_live_detections(rig, tmp_path):
    path = tmp_path / "leak.mcap"
    # A fresh detector on another rig, fed by the replay only (started now: start-ups run in parallel).
    other = Rig(rig.hub_endpoint, Keys(rig.keys.rig + "r"), rig.session, tmp_path)
    rig.procs["replay-target"] = other.start("fault-detector", *DETECTOR, wait=False)  # the fixture ends it
    # Recorder and detector subscribe before the simulator publishes its first sample: both see
    # the run from sample 0, so the replayed detector starts its blocks where the live one did.
    # The controller is up before it too: its start-up (JIT compilation) would starve the 1 kHz stream.
    rig.start("recorder", f"path={path}", "format=mcap", "flush_interval_s=0.1",
              'streams=["sensor_raw", "fault_dof"]', wait=False)
    rig.start("fault-detector", *DETECTOR, wait=False)
    rig.start("controller", wait=False)
    for name in ("recorder", "fault-detector", "controller"):
        rig.wait_alive(name, rig.procs[name])
    dof = rig.collect(rig.keys.fault_dof, FaultStatus)
    # A generous lock-step wait: on a loaded machine a 1 s wait for a command trips the guard.
    rig.start("simulator", "timing=lockstep", "seed=4", "lockstep_timeout_s=30")
    try:
        assert request(rig.session, rig.keys.command("sim", "load"), {"mass": 163.0}).ok
        run = request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump*2"}, timeout=5.0)
        assert run.ok, run.message
        # Healthy until the estimate is ready, then 7 L/min at 3 MPa; the shortest run that detects
        # ends one block after the first detection.
        dof.wait_for(lambda xs: sum("leak_lpm" in m.indicators for m in xs) >= 2, 120.0)
        assert request(rig.session, rig.keys.command("sim", "fault"),
                       {"kind": "leakage", "lpm": 7.0, "dp_pa": 3e6}).ok
        live = dof.wait_for(lambda xs: any(m.detected for m in xs) and xs[-1].t >= min(
            m.t for m in xs if m.detected) + 0.5, 120.0)
        live_counters = counters(rig, "fault-detector")
    finally:
        request(rig.session, rig.keys.command("control", "stop"), {})
        dof.close()
        rig.stop("recorder")  # SIGTERM closes the recording
    stop_processes([rig.procs.pop(n) for n in ("controller", "simulator", "fault-detector")])
    manifest = read_mcap_manifest(path)
    assert manifest.complete
    recorded = {n: [m for s, m in iter_messages(path, [n])] for n in manifest.streams}
    # A hole in the live detector's input (none expected: sensor/raw is lossless, and the detector
    # subscribed before the first sample) would restart its estimate; a status of a restarted
    # estimate has a window shorter than window_s starting at the first sample after the hole.
    # The replay starts at the last such start: the fresh detector gets the samples the live one had.
    short = [m.window_t0 for m in recorded["fault_dof"] if m.window_t1 - m.window_t0 < 10.0 - 1e-9]
    t_start = max(short)
    assert t_start in {m.t for m in recorded["sensor_raw"]}
    # The recorder has every sample since then (sensor/raw is published with congestion control BLOCK
    # and its backlog holds the run), so the recording holds every input the live detector had.
    seq = np.array([m.seq for m in recorded["sensor_raw"] if m.t >= t_start])
    assert (np.diff(seq) == 1).all(), f"the recording has holes in sensor_raw since {t_start} s"
    print(f"live detector: {live_counters.get('sequence_gaps', 0)} sequence gaps, last restart at {t_start} s")

    replayed = other.collect(other.keys.fault_dof, FaultStatus)
    try:
        other.wait_alive("fault-detector", other.procs["fault-detector"])
        t0 = time.perf_counter()
        result = CliRunner().invoke(app, other.cli_args() + ["replay", str(path), "--speed", "max", "--from",
                                                            repr(t_start), "--streams", ",".join(INPUTS)])
        wall = time.perf_counter() - t0
        assert result.exit_code == 0, result.output
        last_t = recorded["sensor_raw"][-1].t
        # Every live status whose block ended within the recording must come back.
        expected = [m for m in recorded["fault_dof"] if t_start <= m.window_t0 and m.t <= last_t - 0.05]
        got = replayed.wait_for(lambda xs: len(xs) >= len(expected), 60.0)
        # The samples after the last complete block may reach the detector's worker in a later
        # wake-up than that block's status: wait until it has taken as many as were replayed.
        # (The replay publishes them again in blocks, which the detector takes: its sample count.)
        replayed_n = sum(m.t >= t_start for m in recorded["sensor_raw"])
        c = wait_until(lambda: counters(other, "fault-detector"), lambda c: c.get("samples", 0) >= replayed_n,
                       10.0, "every replayed sample received")
    finally:
        replayed.close()
        stop_processes([rig.procs.pop("replay-target")])
    # Nothing lost at --speed max: the detector received every replayed message, without a hole.
    assert c["samples"] == replayed_n and c[f"received:{other.keys.sensor_block}"] == -(-replayed_n // 10), c
    assert c.get("sequence_gaps", 0) == 0
    assert any(m.detected and m.fault_type == "internal_leakage" for m in expected)
    strip = {"source", "seq"}  # the fresh detector numbers its statuses from 1
    assert [m.model_dump(exclude=strip) for m in got[:len(expected)]] == [m.model_dump(exclude=strip) for m in expected]
    span = last_t - t_start
    print(f"replayed {span:.1f} s of samples in {wall:.1f} s wall ({span / wall:.1f}x)")
