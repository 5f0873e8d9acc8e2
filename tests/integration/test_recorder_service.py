"""The recorder service records a lock-step run of simulator, denoiser and controller."""

from __future__ import annotations

import time

import numpy as np
import pytest

from typer.testing import CliRunner

from eha.cli.main import app
from eha.client import request, service_status
from eha.messages import ControlStatus
from eha.recording import load_recording, read_manifest

pytestmark = pytest.mark.integration
runner = CliRunner()


@pytest.fixture(scope="module")
def bench(rig):
    # Composed as eha up runs them (the fast loop): a lock-step period costs a hand-off, not a round trip.
    rig.start_together(("simulator+controller", "simulator:timing=lockstep", "simulator:seed=5",
                        "simulator:lockstep_timeout_s=10"), ("denoiser",), ("recorder",))
    return rig


def cmd(rig, verb: str, args: dict | None = None):
    return request(rig.session, rig.keys.command("recorder", verb), args or {}, timeout=10.0)


def test_idle_until_started_and_refusals(bench, tmp_path):
    assert not cmd(bench, "stop").ok
    assert not cmd(bench, "start").ok  # no path
    refused = cmd(bench, "start", {"path": str(tmp_path / "r"), "streams": ["sensor_raw", "nope"]})
    assert not refused.ok and "nope" in refused.message
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "data.csv").write_text("t\n")
    refused = cmd(bench, "start", {"path": str(tmp_path / "used")})
    assert not refused.ok and "not an empty directory" in refused.message
    assert not (tmp_path / "r").exists()


def test_records_a_lockstep_run_with_matching_counts(bench, tmp_path):
    path = tmp_path / "run1"
    ack = cmd(bench, "start", {"path": str(path)})
    assert ack.ok, ack.message
    assert not cmd(bench, "start", {"path": str(tmp_path / "other")}).ok  # one recording at a time
    status = bench.collect(bench.keys.control_status, ControlStatus)
    try:
        for _ in range(5):  # malformed payloads are counted as drops, not written
            bench.session.put(bench.keys.sim_truth, b"\xc1not msgpack")
        run = request(bench.session, bench.keys.command("control", "run"), {"profile": "step-0.05"}, timeout=5.0)
        assert run.ok, run.message
        seen = status.wait_for(lambda xs: any(x.done for x in xs), 120.0)
    finally:
        status.close()
    stop = cmd(bench, "stop")
    assert stop.ok, stop.message
    manifest = read_manifest(path)
    rec = load_recording(path)
    assert manifest.complete and manifest.rig == bench.keys.rig
    for name, info in manifest.streams.items():
        assert len(rec[name]) == info.count == stop.state["counts"][name], name
    assert manifest.streams["sim_truth"].dropped == 5 and manifest.dropped == 5
    assert manifest.streams["fault_dof"].count == 0  # no detector on this rig
    # Everything that reached the recorder was written (its first recording in this module).
    counters = next(s.counters for s in service_status(bench.session, bench.keys) if s.service == "recorder")
    for name, info in manifest.streams.items():
        assert counters.get(f"received:{info.key}", 0) == info.count, name

    # Zenoh's default congestion control (DROP) loses messages upstream of the recorder on a
    # loaded machine (docs/services.md); every stream must still be in order, without
    # duplicates, and mostly complete.
    for name in ("sensor_raw", "sensor_denoised", "actuator_command", "control_status", "sim_truth"):
        assert len(rec[name]) > 0, f"nothing recorded on {name}"
        assert (np.diff(rec[name]["seq"]) > 0).all(), name
    raw = rec["sensor_raw"]
    span = raw["seq"][-1] - raw["seq"][0] + 1
    assert len(raw) >= 0.9 * span and span > 3000
    truth = rec["sim_truth"]
    every = np.diff(truth["seq"]).min()  # the simulator's truth_every
    assert (np.diff(truth["seq"]) % every == 0).all()
    # Subscriptions start and end a few samples apart; where both streams have a sample, they agree.
    common, i_raw, i_truth = np.intersect1d(raw["seq"], truth["seq"], return_indices=True)
    assert len(common) >= 0.9 * len(truth)
    assert np.array_equal(raw["t"][i_raw], truth["t"][i_truth])
    # Commands answer recorded samples; denoised rows carry the raw seq, t and x.
    assert np.isin(rec["actuator_command"]["reply_to"], raw["seq"]).mean() >= 0.9
    # (Each sample lost upstream of the denoiser costs it a restart, ~150 rows: no count bound here.)
    den = rec["sensor_denoised"]
    assert (den["delay"] == 96).all()
    common, i_raw, i_den = np.intersect1d(raw["seq"], den["seq"], return_indices=True)
    assert len(common) > 100
    assert np.array_equal(raw["t"][i_raw], den["t"][i_den]) and np.array_equal(raw["x"][i_raw], den["x"][i_den])
    # The run is in the recording as the test's own subscriber saw it (each may miss a few).
    st = rec["control_status"]
    run_rows = st[st["mode"] != "idle"]
    mine = {x.seq for x in seen if x.mode != "idle"}
    assert len(mine) > 3000 and len(set(run_rows["seq"].tolist()) ^ mine) <= 0.1 * len(mine)
    # After stop nothing more is written.
    size = (path / "sensor_raw.csv").stat().st_size
    assert not cmd(bench, "stop").ok
    assert (path / "sensor_raw.csv").stat().st_size == size


def test_a_second_recording_from_the_cli_with_chosen_streams(bench, tmp_path):
    path = tmp_path / "run2"
    cli = bench.cli_args() + ["record"]
    started = runner.invoke(app, cli + ["start", str(path), "-s", "sensor_raw", "-s", "actuator_state"])
    assert started.exit_code == 0, started.output
    assert "recording 2 streams" in started.output
    time.sleep(0.5)  # disarmed, the lock-step simulator keeps real time: ~500 samples
    stopped = runner.invoke(app, cli + ["stop"])
    assert stopped.exit_code == 0, stopped.output
    assert "sensor_raw" in stopped.output and "sensor_denoised" not in stopped.output
    rec = load_recording(path)
    assert set(rec) == {"sensor_raw", "actuator_state"} and len(rec["sensor_raw"]) > 200
    seq = rec["sensor_raw"]["seq"]
    assert (np.diff(seq) > 0).all() and len(seq) >= 0.9 * (seq[-1] - seq[0] + 1)
    again = runner.invoke(app, cli + ["stop"])
    assert again.exit_code == 1 and "not recording" in again.output
    info = runner.invoke(app, ["record", "info", str(path)])
    assert info.exit_code == 0 and "complete" in info.output and "sensor_raw" in info.output


def test_path_setting_records_from_start_up_and_sigterm_closes_the_recording(bench, tmp_path):
    path = tmp_path / "headless"
    first = bench.procs["recorder"]
    proc = bench.start("recorder", "instance=recorder2", f"path={path}", 'streams=["sensor_raw"]', wait=False)
    bench.procs["recorder"] = first  # the fixture keeps managing the module's recorder
    try:
        bench.wait_alive("recorder2", proc)
        time.sleep(0.5)
    finally:
        proc.terminate()
        assert proc.wait(10) == 0
    manifest = read_manifest(path)
    assert manifest.complete and list(manifest.streams) == ["sensor_raw"]
    assert len(load_recording(path)["sensor_raw"]) == manifest.streams["sensor_raw"].count > 100


def test_mcap_from_the_cli_and_a_sigkilled_mcap_recorder_leaves_a_readable_prefix(bench, tmp_path):
    from eha.recording_mcap import read_mcap, read_mcap_manifest

    cli = bench.cli_args() + ["record"]
    started = runner.invoke(app, cli + ["start", str(tmp_path / "run3"), "-f", "mcap", "-s", "sensor_raw"])
    assert started.exit_code == 0, started.output
    time.sleep(0.5)  # disarmed, the lock-step simulator keeps real time: ~500 samples
    stopped = runner.invoke(app, cli + ["stop"])
    assert stopped.exit_code == 0, stopped.output
    manifest = read_mcap_manifest(tmp_path / "run3.mcap")
    seq = [m.seq for _, m in read_mcap(tmp_path / "run3.mcap")]
    assert manifest.complete and manifest.streams["sensor_raw"].count == len(seq) > 200
    assert np.all(np.diff(seq) > 0)

    path = tmp_path / "killed.mcap"
    first = bench.procs["recorder"]
    proc = bench.start("recorder", "instance=recorder3", f"path={path}", "format=mcap", "flush_interval_s=0.1",
                       'streams=["sensor_raw"]', wait=False)
    bench.procs["recorder"] = first
    try:
        bench.wait_alive("recorder3", proc)
        deadline = time.monotonic() + 30
        while read_mcap_manifest(path).streams["sensor_raw"].count < 300:  # flushed chunks on disk
            assert time.monotonic() < deadline, "the recorder wrote no chunk"
            time.sleep(0.1)
    finally:
        proc.kill()
        proc.wait(10)
    manifest = read_mcap_manifest(path)
    got = [m.seq for _, m in read_mcap(path)]
    assert not manifest.complete and manifest.streams["sensor_raw"].count == len(got) >= 300
    assert np.all(np.diff(got) > 0)
