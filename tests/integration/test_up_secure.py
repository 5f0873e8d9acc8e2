"""`eha up --secure`: the quick start over TLS with a password per role and the hub's access control."""

from __future__ import annotations

import re
import subprocess
import sys
import uuid

import numpy as np
import pytest

from eha.control.catalog import resolve_profile
from eha.plant import PlantParams
from eha.processes import spawn
from eha.security import SERVICE_ROLES, access_control, acl_digest
from eha.sim.closed_loop import run_closed_loop

from .conftest import free_port

pytestmark = pytest.mark.integration

SERVICES = ("simulator", "controller")  # the loop; the other services' roles are test_two_hosts'


def test_eha_up_secure_closes_the_loop_with_access_control_in_force(tmp_path):
    rig = f"upsec{uuid.uuid4().hex[:6]}"
    up = spawn([sys.executable, "-m", "eha.cli.main", "--hub", f"tcp/127.0.0.1:{free_port()}", "--rig", rig,
                "up", "--secure", "--profile", "step-0.05", "--healthy", "--no-live",
                "--services", ",".join(SERVICES), "--log-dir", str(tmp_path)],
               stdout=subprocess.PIPE, text=True)
    try:
        out, _ = up.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        up.kill()  # its services die with it
        out, _ = up.communicate()
        pytest.fail(f"eha up --secure did not finish in 180 s:\n{out[-3000:]}")
    assert up.returncode == 0, out[-3000:]
    summary = dict(re.findall(r"^  (\w[\w |]*?)\s{2,}(.+)$", out, re.MULTILINE))

    # The loop closed: every sample of the 6 s profile, tracking as the in-process loop does. The
    # summary also counts the samples the controller engaged provisionally before the arm
    # acknowledgement came back over TLS (5 on a loaded machine): 1 % above the profile, never twice.
    inproc = run_closed_loop(resolve_profile("step-0.05"), PlantParams(), seed=0)
    assert 0.99 * inproc.t.size <= int(summary["samples"]) <= 1.01 * inproc.t.size
    rmse = float(summary["RMSE"].split()[0])
    assert rmse == pytest.approx(float(np.sqrt(np.mean((inproc.reference - inproc.v_est) ** 2))), rel=0.05)

    # Security in force: the hub served this library's ACL for the rig, and each service checked that
    # digest as its own role before it started (a service that cannot exits 3 and `eha up` fails).
    digest = acl_digest(access_control(rig))
    assert f"access control {digest} enforced by the hub" in summary["security"], summary["security"]
    for name in SERVICES:
        log = (tmp_path / f"{name}.log").read_text()
        assert re.search(rf"secure as {SERVICE_ROLES[name]!r} via tls/127\.0\.0\.1:\d+: "
                         rf"the hub enforces access control {digest}", log), log[-2000:]
