"""Dashboard without a bus or a browser: state, frames, events, actions, the terminal view, the ingest queue."""

from __future__ import annotations

import threading

import pytest
from rich.console import Console

from eha.cli.dashboard_cmd import _http_address
from eha.codec import encode
from eha.keys import Keys
from eha.messages import ActuatorState, ControlStatus, FaultStatus, SensorSample, ServiceStatus
from eha.services.dashboard.actions import ACTIONS, BadAction, build_request
from eha.services.dashboard.ingest import Ingest
from eha.services.dashboard.state import DashState, History
from eha.services.dashboard.terminal import render


def control(seq: int, t: float, **kw) -> ControlStatus:
    base = dict(source="controller", seq=seq, t=t, mode="reference", reference=0.05, velocity=0.04, error=0.01,
                u=1.5, sol_y=False, sol_z=True, p_a=2e6, p_b=1e6, x=0.1, weights=(0.7, 0.3))
    return ControlStatus(**{**base, **kw})


def fault(seq: int, t: float, detected: bool = False, leak: float = 0.1, **kw) -> FaultStatus:
    return FaultStatus(source="fault-detector", seq=seq, t=t, dof=0.8 if detected else 0.0, dof_sigma=0, dof_l=0,
                       dof_4=0, indicators={"leak_lpm": leak, "bulk_modulus_mpa": 690.0}, detected=detected,
                       fault_type="internal_leakage" if detected else "none", window_t0=t - 10, window_t1=t,
                       method="flow_balance", **kw)


def actuator(seq: int, t: float, armed=True, tripped=False, reason="") -> ActuatorState:
    return ActuatorState(source="simulator", seq=seq, t=t, u=0.0, sol_y=False, sol_z=False, armed=armed,
                         tripped=tripped, reason=reason)


def test_history_hands_every_row_once_to_each_reader_and_trims_old_rows():
    h = History(("t", "v"), span_s=1.0)
    for k in range(300):
        h.append((k * 0.01, float(k)))
    cols, cur = h.since(0, limit=10_000)
    assert cur == 300 and cols[1][-1] == 299.0
    assert cols[0][0] >= 2.99 - 1.0 - 64 * 0.01  # trimmed in batches of 64 rows at most
    h.append((3.0, 300.0))
    cols, cur2 = h.since(cur, limit=10_000)
    assert cols == [[3.0], [300.0]] and cur2 == 301
    # A slow reader gets a stride over its backlog, always ending on the newest row.
    cols, _ = h.since(0, limit=7)
    assert len(cols[0]) <= 7 and cols[1][-1] == 300.0


def test_a_restarted_source_clears_its_history_and_tells_the_reader():
    s = DashState()
    s.on_control(control(0, 50.0), wall=1.0)
    frame, cursors = s.frame({}, wall=1.0)
    assert frame["reset"] == [] and frame["series"]["control"][0] == [50.0]
    s.on_control(control(1, 0.001), wall=2.0)
    frame, cursors = s.frame(cursors, wall=2.0)
    assert frame["reset"] == ["control"] and frame["series"]["control"][0] == [0.001]
    assert [e["kind"] for e in frame["events"]] == ["restart"]


def test_events_fault_latch_mode_trip_and_services():
    s = DashState()
    s.on_alive("simulator", True, wall=0.5)
    s.on_control(control(0, 1.0, mode="idle"), wall=1.0)
    s.on_control(control(1, 1.001), wall=1.0)
    s.on_fault(fault(0, 1.5), wall=1.5)
    s.on_fault(fault(1, 2.0, detected=True, leak=7.1), wall=2.0)
    s.on_control(control(2, 5.0, latched=True, dof_set=0.8), wall=5.0)
    s.on_actuator(actuator(0, 5.0), wall=5.0)
    s.on_actuator(actuator(1, 5.1, armed=False, tripped=True, reason="command timeout"), wall=5.1)
    s.on_actuator(actuator(2, 5.2, armed=False), wall=5.2)
    s.on_actuator(actuator(3, 5.3, armed=True), wall=5.3)
    s.on_actuator(actuator(4, 5.4, armed=False, tripped=True, reason="stale command"), wall=5.4)
    s.on_actuator(actuator(5, 5.5, armed=True), wall=5.5)
    s.on_alive("simulator", False, wall=6.0)
    s.on_alive("simulator", True, wall=7.0)
    texts = [e["text"] for e in s.events]
    assert texts == [
        "simulator alive",
        "mode idle -> reference",
        "fault detected: internal_leakage (DoF 0.800, leak 7.10 L/min)",
        "latch closed: DoF_set = 0.800",
        "guard tripped: command timeout",
        "guard trip acknowledged by a disarm (arm to run again)",
        "guard armed",
        "guard tripped: stale command",
        "guard trip cleared (re-armed)",
        "simulator gone",
        "simulator back",
    ]
    frame, cursors = s.frame({}, wall=7.0)
    assert len(frame["events"]) == 11
    frame, _ = s.frame(cursors, wall=7.0)
    assert frame["events"] == []


def test_summary_values_staleness_late_rate_and_no_rig():
    s = DashState(own_instance="dashboard")
    assert not s.summary(0.0)["running"]
    s.on_alive("dashboard", True, wall=0.0)  # the viewer itself is no rig
    assert not s.summary(0.0)["running"]
    s.on_control(control(7, 3.0), wall=10.0)
    s.on_sensor(SensorSample(source="simulator", seq=3000, t=3.0, p_a=2.5e6, p_b=1e6, x=0.1, dt=1e-3), wall=10.0)
    sm = s.summary(10.5)
    assert sm["running"] and sm["control"]["seq"] == 7 and sm["control"]["w_f"] == 0.3
    assert sm["sensor"]["p_a"] == 2.5e6 and not sm["sensor"]["stale"]
    sm = s.summary(13.0)
    assert not sm["running"] and sm["control"]["stale"]
    for accepted, late in ((1000, 0), (3000, 10)):
        s.on_status(ServiceStatus(service="simulator", instance="simulator", package_version="x", uptime_s=1.0,
                                  counters={"guard_accepted": accepted, "late_commands": late}), wall=14.0)
    assert s.summary(14.0)["late_rate"] == pytest.approx(10 / 2000)
    # A secure hub answers status without a liveliness token: shown alive, not GONE.
    s.on_status(ServiceStatus(service="hub", instance="hub", package_version="x", uptime_s=0.0,
                              counters={"acl_rules": 99}), wall=15.0)
    assert s.summary(15.0)["services"]["hub"]["alive"] and s.events[-1]["text"] == "hub alive"
    hub_only = DashState()
    hub_only.on_status(ServiceStatus(service="hub", instance="hub", package_version="x", uptime_s=0.0), wall=1.0)
    assert not hub_only.summary(1.0)["running"]  # a hub alone is no running rig


def test_actions_map_to_commands_and_check_bounds_before_sending():
    assert build_request("inject_leakage", {"lpm": 7}) == ("sim", "fault", {"kind": "leakage", "lpm": 7.0,
                                                                             "dp_pa": 3.0e6})
    assert build_request("set_load", {"mass": "163"}) == ("sim", "load", {"mass": 163.0})
    assert build_request("maintenance_done", {}) == ("control", "maintenance", {})
    assert build_request("record_start", {"path": " rec "}) == ("recorder", "start", {"path": "rec"})
    for name, args in (("set_load", {"mass": 500}), ("inject_leakage", {"lpm": -1}), ("inject_leakage", {}),
                       ("inject_bulk_modulus", {"value": "nan"}), ("record_start", {"path": ""}), ("reboot", {})):
        with pytest.raises(BadAction):
            build_request(name, args)
    domains = {(a.domain, a.verb) for a in ACTIONS.values()}
    assert domains == {("sim", "fault"), ("sim", "load"), ("control", "maintenance"), ("actuator", "arm"),
                       ("actuator", "disarm"), ("recorder", "start"), ("recorder", "stop")}


def test_terminal_frame_from_a_fed_state():
    s = DashState()
    s.on_alive("simulator", True, wall=1.0)
    s.on_alive("recorder", True, wall=1.0)
    s.on_alive("recorder", False, wall=2.0)
    s.on_control(control(0, 12.4), wall=2.0)
    s.on_control(control(1, 12.5, latched=True, dof_set=0.812), wall=2.0)
    s.on_sensor(SensorSample(source="simulator", seq=1, t=12.5, p_a=2.5e6, p_b=1.25e6, x=0.1234, dt=1e-3), wall=2.0)
    s.on_fault(fault(1, 12.0, detected=True, leak=6.93), wall=2.0)
    s.on_actuator(actuator(1, 12.5, armed=False, tripped=True, reason="stale command"), wall=2.0)
    s.threshold_lpm = 0.2
    console = Console(record=True, width=140, color_system=None)
    console.print(render(s, wall=2.5, rig="bench", hub="tcp/127.0.0.1:7447"))
    text = console.export_text()
    for expected in ("rig bench", "+0.0400 / +0.0500 m/s", "123.40 mm", "2.500 / 1.250 MPa", "DETECTED internal_leakage",
                     "6.93 L/min (threshold 0.20)", "closed, DoF_set 0.812", "TRIPPED: stale command",
                     "recorder", "GONE", "latch closed: DoF_set = 0.812", "recorder gone"):
        assert expected in text, expected
    assert "No rig is running" not in text
    assert "yes  (100.0 % of decisions)" in text
    s.on_fault(fault(2, 12.5, decidable=False, reason="valve closed", decidable_fraction=0.875), wall=2.0)
    f = s.summary(2.5)["fault"]
    assert (f["decidable"], f["reason"], f["decidable_fraction"]) == (False, "valve closed", 0.875)
    console = Console(record=True, width=140, color_system=None)
    console.print(render(s, wall=2.5, rig="bench", hub="tcp/127.0.0.1:7447"))
    assert "undecidable: valve closed  (87.5 % of decisions)" in console.export_text()
    console = Console(record=True, width=140, color_system=None)
    console.print(render(DashState(), wall=0.0, rig="bench", hub="tcp/127.0.0.1:7447"))
    assert "No rig is running" in console.export_text()


class _Sample:
    def __init__(self, payload: bytes) -> None:
        self.payload = self
        self._b = payload

    def to_bytes(self) -> bytes:
        return self._b


class _Ring:
    """Stands in for a Zenoh subscriber on a ring channel: try_recv pops, None when empty."""

    def __init__(self, *payloads: bytes) -> None:
        self.items = [_Sample(p) for p in payloads]

    def try_recv(self):
        return self.items.pop(0) if self.items else None


def test_ingest_takes_the_newest_sample_counts_what_it_skipped_and_bad_payloads():
    keys = Keys("t")
    state, lock = DashState(), threading.Lock()
    ingest = Ingest(None, keys, state, lock)
    ingest.subscribers = {keys.control_status: _Ring(encode(control(0, 0.0))),
                          keys.fault_dof: _Ring(b"not msgpack", encode(fault(0, 1.0)), encode(fault(3, 2.5)))}
    ingest.alive_events.put(("simulator", True, 1.0))
    ingest.poll()
    ingest.subscribers[keys.control_status] = _Ring(encode(control(20, 0.02)))  # Zenoh kept only the newest
    ingest.poll()
    counters = ingest.snapshot_counters()
    assert state.latest["control"].message.seq == 20 and state.services["simulator"].alive
    assert counters[f"skipped:{keys.control_status}"] == 19
    assert counters[f"lost:{keys.fault_dof}"] == 2  # fault statuses 1 and 2 never arrived
    assert counters[f"dropped:{keys.fault_dof}"] == 1
    assert state.ingest == counters
    assert [r[0] for r in state.history["fault"].rows] == [1.0, 2.5]


def test_listen_address():
    assert _http_address("http://0.0.0.0:8050/") == "0.0.0.0:8050"
    for bad in ("8050", "host:", "host:99999"):
        with pytest.raises(Exception):
            _http_address(bad)


def test_cli_refuses_a_bad_listen_address_and_an_unreachable_hub():
    import socket

    from typer.testing import CliRunner

    from eha.cli.main import app

    runner = CliRunner()
    result = runner.invoke(app, ["dashboard", "--listen", "nonsense"])
    assert result.exit_code == 2 and "127.0.0.1:8050" in result.output
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    result = runner.invoke(app, ["--hub", f"tcp/127.0.0.1:{port}", "watch", "--once", "0.1"])
    assert result.exit_code == 1 and "cannot reach" in result.output
    assert "--dashboard" in runner.invoke(app, ["up", "--help"]).output


@pytest.mark.parametrize("cli_user,operator,role", [
    ([], [], "viewer"), ([], ["--operator"], "operator"), (["--user", "observer"], ["--operator"], "observer")])
def test_on_a_secure_hub_the_dashboard_role_follows_operator_unless_user_is_given(monkeypatch, cli_user, operator,
                                                                                  role):
    from typer.testing import CliRunner

    import eha.services.dashboard.service as dashboard
    from eha.cli.main import app
    from eha.service import _with_role
    from eha.settings import load_settings

    seen = {}

    def main(argv):  # what the service would start with: its settings, then its role (run_services)
        overrides = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
        settings = load_settings(dashboard.DashboardSettings, None, overrides + ["zenoh.mode=client"],
                                 service="dashboard")
        sec = settings.zenoh.security
        seen["role"] = sec.user or dashboard.DashboardService.role(settings)
        seen["password"] = _with_role(settings, seen["role"]).zenoh.security.password_file.name
        return 0

    monkeypatch.setattr(dashboard, "main", main)
    result = CliRunner().invoke(app, ["--hub", "tls/127.0.0.1:7447", *cli_user, "--secure-dir", "keys",
                                      "--secure-host", "local", "dashboard", *operator])
    assert result.exit_code == 0, result.output
    assert seen == {"role": role, "password": f"{role}.password"}
