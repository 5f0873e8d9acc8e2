"""Service lifecycle: status query contents, clean exit on SIGINT/SIGTERM, liveliness withdrawn."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from eha import __version__
from eha.cli.up import DEFAULT_COMPOSE, UP_SERVICES, process_groups
from eha.client import request, service_status
from eha.processes import spawn
from eha.service import ALREADY_RUNNING_EXIT

from .conftest import free_port

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_status_then_clean_exit(rig, sig):
    rig.start("simulator", "timing=realtime", "rate_hz=200")
    st = {s.service: s for s in service_status(rig.session, rig.keys)}["simulator"]
    assert st.package_version == __version__ and st.uptime_s > 0
    assert st.config["rate_hz"] == 200 and st.config["zenoh"]["rig"] == rig.keys.rig
    assert request(rig.session, rig.keys.command("actuator", "arm")).ok
    assert rig.stop("simulator", sig) == 0
    deadline = time.monotonic() + 2.0
    while "simulator" in rig.alive():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    log = (rig.log_dir / "simulator.log").read_text()
    assert f"signal {int(sig)}, stopping" in log and "Traceback" not in log


def test_a_second_instance_on_the_same_rig_is_refused_naming_the_first(rig):
    rig.start("simulator", "timing=realtime", "rate_hz=200")
    try:
        twin = rig.start("simulator-twin", wait=False, service="simulator")
        assert twin.wait(120) == ALREADY_RUNNING_EXIT
        rig.procs.pop("simulator-twin")
        log = (rig.log_dir / "simulator-twin.log").read_text()
        # Named with its version and uptime when its status query answers within the check's 0.5 s query
        # timeout, else by its liveliness token or its start-up claim (a busy first instance may answer late).
        named = f"simulator is already running on rig {rig.keys.rig!r}"
        assert any(f"{named}{how}" in log for how in (f" (version {__version__}, up ", "; stop it first",
                                                        " (another instance claimed the name first)")), log
        assert "--set instance=NAME" in log and "Traceback" not in log
        assert "simulator" in rig.alive()  # the first one serves on
    finally:
        assert rig.stop("simulator") == 0  # the next test starts its own on this rig


def test_of_two_instances_started_at_the_same_moment_exactly_one_runs(rig):
    twins = {name: rig.start(name, "timing=realtime", "rate_hz=200", wait=False, service="simulator")
             for name in ("simulator-a", "simulator-b")}
    try:
        deadline = time.monotonic() + 120
        while not any(p.poll() is not None for p in twins.values()):
            assert time.monotonic() < deadline, "neither instance gave way"
            time.sleep(0.05)
        refused = next(name for name, p in twins.items() if p.poll() is not None)
        runner = next(name for name in twins if name != refused)
        assert twins[refused].wait() == ALREADY_RUNNING_EXIT
        assert "simulator is already running" in (rig.log_dir / f"{refused}.log").read_text()
        rig.wait_alive("simulator", twins[runner])  # alive only once its own check has passed
        assert rig.alive() == ["simulator"]
        assert rig.stop(runner) == 0
    finally:
        for name in twins:  # the next test starts its own on this rig
            proc = rig.procs.pop(name, None)
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(10)


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(stat.parent.name))
    return kids


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_services_of_a_sigkilled_eha_up_die_within_2_s(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = spawn([sys.executable, "-m", "eha.cli.main", "--hub", endpoint, "--rig", f"orphan{uuid.uuid4().hex[:6]}",
                "up", "--log-dir", str(tmp_path), "--no-live"], stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0
        processes = len(process_groups(list(UP_SERVICES), DEFAULT_COMPOSE))
        while len(kids := _children(up.pid)) < processes:  # every process spawned, none up yet on 2 cores
            assert up.poll() is None and time.monotonic() < deadline, (up.poll(), kids)
            time.sleep(0.02)
    finally:
        up.kill()
        up.wait()
    killed = time.monotonic()
    while alive := [pid for pid in kids if _running(pid)]:
        if time.monotonic() - killed > 2.0:
            for pid in alive:
                os.kill(pid, signal.SIGKILL)
            pytest.fail(f"services {alive} of the killed `eha up` still alive 2 s later")
        time.sleep(0.02)
