"""The dashboard on a secure hub (TLS, a password per role, the generated access control).

One loopback hub in this process (``open_hub``, as ``eha up --secure`` runs
it), a simulator as ``actuator`` and two dashboards started by ``eha dashboard``
with a security directory: ``--operator`` with the read-only role's
credentials (``--user viewer``: the page offers actions, but its connection
holds only what a read-only dashboard holds) and ``--operator`` with the
role the flag selects (``operator``).  The read-only connection receives the
streams and the statuses, and the hub drops its command: no service answers,
the plant is unchanged.  The operator's identical action is acknowledged and
reaches the plant.
"""

from __future__ import annotations

import json
import sys
import time
import urllib.request
import uuid

import pytest

from eha import security
from eha.client import alive_services, service_status
from eha.keys import Keys
from eha.messages import PlantTruth
from eha.processes import spawn, stop_processes
from eha.zenoh_config import SecuritySettings, ZenohSettings, hub_settings

from .conftest import Collector, free_port, wait_until

pytestmark = pytest.mark.integration


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as reply:
        return json.loads(reply.read())


def _act(url: str, action: str, **args) -> dict:
    req = urllib.request.Request(url + "/api/action", method="POST", headers={"Content-Type": "application/json"},
                                 data=json.dumps({"action": action, "args": args}).encode())
    with urllib.request.urlopen(req, timeout=15) as reply:
        return json.loads(reply.read())


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secure")
    keys = Keys(f"sec{uuid.uuid4().hex[:8]}")
    security.init_directory(tmp / "keys", {"local": []}, rig=keys.rig)
    hub_endpoint = f"tls/127.0.0.1:{free_port()}"
    zs = ZenohSettings(rig=keys.rig, connect=[hub_endpoint], mode="client",
                       security=SecuritySettings(enabled=True, directory=tmp / "keys", host="local"))
    hub, entities = security.open_hub(hub_settings(zs, hub_endpoint))
    procs = {}
    pages = {}

    def start(name: str, args: list[str]) -> None:
        with open(tmp / f"{name}.log", "ab") as log:
            procs[name] = spawn([sys.executable, *args], stdout=log)

    def cli(*args: str) -> list[str]:
        return ["-m", "eha.cli.main", "--hub", hub_endpoint, "--rig", keys.rig,
                "--secure-dir", str(tmp / "keys"), "--secure-host", "local", *args]

    try:
        # 100 Hz is plenty for the streams checked here, and light on a loaded machine.
        start("simulator", ["-m", "eha.services.simulator", "--connect", hub_endpoint, "--rig", keys.rig,
                            *security.service_overrides(tmp / "keys", "local", "simulator"), "--set", "rate_hz=100"])
        for name, user in (("dash-viewer", ["--user", "viewer"]), ("dash-operator", [])):
            port = free_port()
            pages[name] = f"http://127.0.0.1:{port}"
            start(name, cli(*user, "dashboard", "--operator", "--listen", f"127.0.0.1:{port}",
                            "--set", f"instance={name}", "--set", "status_period_s=0.5",
                            "--set", "action_timeout_s=2"))

        def up() -> list[str]:
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead} exited: {(tmp / f'{dead[0]}.log').read_text()[-2000:]}")
            return alive_services(hub, keys, timeout=0.3)

        wait_until(up, lambda alive: set(procs) <= set(alive), 120.0, "simulator and both dashboards alive")
        yield {"hub": hub, "keys": keys, "pages": pages}
    finally:
        stop_processes(procs.values())
        for entity in entities:
            entity.undeclare()
        hub.close()


def test_the_read_only_role_sees_the_streams_but_its_commands_are_dropped(secure):
    page = secure["pages"]["dash-viewer"]
    truth = Collector(secure["hub"], secure["keys"].sim_truth, PlantTruth)
    try:
        first = wait_until(lambda: _get(page + "/api/state"), lambda s: "sensor" in s, 30.0, "sensor/raw on the page")
        later = wait_until(lambda: _get(page + "/api/state"),
                           lambda s: s["sensor"]["seq"] > first["sensor"]["seq"] and "counters" in
                           s["services"].get("simulator", {}) and s["services"]["simulator"]["counters"],
                           30.0, "newer samples and the simulator's status on the page")
        assert later["running"] and later["services"]["simulator"]["alive"]
        started = time.monotonic()
        out = _act(page, "inject_leakage", lpm=7)
        # The hub drops the query at once (a denied query is not forwarded): nobody answers.
        assert not out["ok"] and out["message"].startswith("no service answered"), out
        assert time.monotonic() - started < 2.0
        truth.wait_for(lambda xs: len(xs) >= 20, 10.0)
        assert all(m.leakage_coeff == 0.0 for m in truth.snapshot())
    finally:
        truth.close()
    sim = next(s for s in service_status(secure["hub"], secure["keys"]) if s.service == "simulator")
    assert "fault_leakage" not in sim.counters


def test_operator_credentials_act_and_the_operator_dashboard_answers_its_status(secure):
    page = secure["pages"]["dash-operator"]
    truth = Collector(secure["hub"], secure["keys"].sim_truth, PlantTruth)
    try:
        out = _act(page, "inject_leakage", lpm=7)
        assert out["ok"] and out["service"] == "simulator" and out["message"].startswith("leakage applied"), out
        truth.wait_for(lambda xs: xs and xs[-1].leakage_coeff > 0.0, 10.0)
    finally:
        truth.close()
    # The operator role answers its own status as a service (granted for this dashboard).
    statuses = {s.instance: s for s in service_status(secure["hub"], secure["keys"])}
    assert statuses["dash-operator"].counters.get("action_ok:inject_leakage") == 1
    assert statuses["dash-viewer"].counters.get("action_refused:inject_leakage") == 1
