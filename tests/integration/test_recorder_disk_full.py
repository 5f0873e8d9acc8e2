"""A full disk stops the recording cleanly: complete rows kept, manifest matching, recorder free again."""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import time
import uuid

import pytest

from eha.client import Unreachable, alive_services, open_client, request
from eha.codec import decode_strict
from eha.keys import Keys
from eha.messages import ServiceStatus
from eha.processes import spawn
from eha.recording import load_recording, read_manifest
from eha.zenoh_config import ZenohSettings

from .conftest import free_port, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture
def tiny_fs(tmp_path):
    """A 256 KiB tmpfs (root only: the test is skipped elsewhere), unmounted afterwards."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a tmpfs needs root")
    try:
        yield mnt
    finally:
        if subprocess.run(["umount", str(mnt)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def counters(rig) -> dict[str, int]:
    for reply in rig.session.get(rig.keys.status("recorder"), timeout=3.0):
        if reply.ok is not None:
            return decode_strict(ServiceStatus, reply.ok.payload.to_bytes()).counters
    return {}


def test_disk_full_stops_the_recording_with_a_reason_and_frees_the_recorder(rig, tiny_fs, tmp_path):
    rig.start_together(("simulator", "timing=realtime"), ("recorder", "flush_interval_s=0.2"))
    cmd = lambda verb, args=None: request(rig.session, rig.keys.command("recorder", verb), args or {}, timeout=10.0)  # noqa: E731
    path = tiny_fs / "rec"
    assert cmd("start", {"path": str(path), "streams": ["sensor_raw", "sim_truth", "actuator_state"]}).ok
    deadline = time.monotonic() + 60.0
    while not counters(rig).get("recording_aborted:ENOSPC"):
        assert time.monotonic() < deadline, "the disk never filled"
        time.sleep(0.3)
    stop = cmd("stop")
    assert not stop.ok and "ENOSPC" in stop.message  # the reason, once
    manifest = read_manifest(path)
    assert manifest.aborted.startswith("ENOSPC") and manifest.complete
    data = load_recording(path)
    for name, info in manifest.streams.items():
        for seg in info.files:
            raw = (path / seg.file).read_bytes()
            assert raw.endswith(b"\r\n"), f"{seg.file} ends mid-row"
        assert info.count == data[name].size > 0
        assert info.last_seq == int(data[name]["seq"][-1])
    # Free again: a new recording on a disk with room works.
    again = tmp_path / "again"
    assert cmd("start", {"path": str(again), "streams": ["sensor_raw"]}).ok
    time.sleep(0.5)
    ok = cmd("stop")
    assert ok.ok and ok.state["counts"]["sensor_raw"] > 0
    assert read_manifest(again).aborted is None
    rig.stop("recorder")
    rig.stop("simulator")


def test_a_10_mb_payload_is_refused_before_it_is_buffered(rig, tmp_path):
    rig.start("recorder")
    cmd = lambda verb, args=None: request(rig.session, rig.keys.command("recorder", verb), args or {}, timeout=10.0)  # noqa: E731
    assert cmd("start", {"path": str(tmp_path / "r"), "streams": ["sensor_raw"]}).ok
    import zenoh

    key = f"oversize:{rig.keys.sensor_raw}"
    deadline = time.monotonic() + 30.0
    while counters(rig).get(key, 0) < 3:  # the subscription reaches the hub some time after start
        assert time.monotonic() < deadline, counters(rig)
        rig.session.put(rig.keys.sensor_raw, bytes(10 * 1024 * 1024),
                        congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(0.3)
    refused = counters(rig)[key]
    stop = cmd("stop")
    assert stop.ok and stop.state["dropped"]["sensor_raw"] == refused and stop.state["counts"]["sensor_raw"] == 0
    rig.stop("recorder")


def connect_when_listening(stack: contextlib.ExitStack, settings: ZenohSettings, up: subprocess.Popen, timeout: float):
    """A client session to the hub of ``up`` once it listens (a loaded machine starts it after seconds)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return stack.enter_context(open_client(settings))
        except Unreachable:
            if up.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def test_eha_up_says_when_its_recorder_stops_a_recording(tiny_fs, tmp_path):
    rig, endpoint = f"uprec{uuid.uuid4().hex[:6]}", f"tcp/127.0.0.1:{free_port()}"
    up = spawn([sys.executable, "-m", "eha.cli.main", "--hub", endpoint, "--rig", rig, "up", "--healthy",
                "--profile", "step-0.05", "--no-live", "--services", "simulator,controller,recorder", "--log-dir", str(tmp_path / "logs")],
               stdout=subprocess.PIPE, text=True)
    try:
        with contextlib.ExitStack() as stack:
            session = connect_when_listening(stack, ZenohSettings(rig=rig, connect=[endpoint]), up, 120.0)
            keys = Keys(rig)
            wait_until(lambda: alive_services(session, keys, timeout=0.3), lambda a: "recorder" in a, 120.0,
                       "the recorder of eha up alive")
            ack = request(session, keys.command("recorder", "start"),
                          {"path": str(tiny_fs / "rec"), "streams": ["sensor_raw", "sim_truth", "actuator_state"]},
                          timeout=10.0)
            assert ack.ok, ack.message
        out, _ = up.communicate(timeout=180)
    finally:
        if up.poll() is None:
            up.kill()  # its services die with it
            up.communicate()
    assert "the recorder stopped its recording: ENOSPC" in out, out[-3000:]
    assert re.search(r"^  recording stopped\s+ENOSPC", out, re.MULTILINE) and up.returncode == 0, out[-3000:]
