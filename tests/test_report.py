"""eha report: the run table's definitions on a synthetic recording with known answers; HTML and PDF output."""

from __future__ import annotations

import base64
import math
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from eha.cli.main import app
from eha.messages import ActuatorCommand, ActuatorState, ControlStatus, FaultStatus, PlantTruth, SensorSample
from eha.recording_mcap import McapRecordingWriter
from eha.recordings import load_any, manifest_of
from eha.report import late_commands, run_metrics
from test_recording import KEYS, T0, T1

pytest.importorskip("matplotlib")

DT = 1e-3
N = 4000  # 4 s; the run is samples 1000..3999, the leak starts at 2.0 s


def synthetic() -> dict[str, list]:
    msgs: dict[str, list] = {n: [] for n in ("sensor_raw", "actuator_command", "actuator_state", "control_status",
                                             "fault_dof", "sim_truth")}
    for k in range(N):
        t = k * DT
        running = k >= 1000
        leak = t >= 2.0
        msgs["sensor_raw"].append(SensorSample(source="sim", seq=k, t=t, p_a=2e6, p_b=1e6, x=0.1, dt=DT))
        if running and k != 3000:  # one run sample goes unanswered
            msgs["actuator_command"].append(ActuatorCommand(source="ctl", seq=k, t=t, u=5.0 if k == 2500 else 1.0,
                                                            reply_to=k))
        msgs["control_status"].append(ControlStatus(
            source="ctl", seq=k, t=t, mode="ftc" if running else "idle", profile="p" if running else "",
            reference=0.05, velocity=0.05 - (0.01 if leak else 0.002), error=0.0, u=5.0 if k == 2500 else 1.0,
            sol_y=False, sol_z=False, p_a=2e6, p_b=1e6, x=0.1, latched=t >= 3.0, dof_set=0.8 if t >= 3.0 else 0.0))
        msgs["sim_truth"].append(PlantTruth(source="sim", seq=k, t=t, x=0.1, v=0.05, p_a=2e6, p_b=1e6, omega=0.0,
                                            leakage_coeff=1e-9 if leak else 0.0,
                                            leakage_flow=7 / 6e4 if leak else 0.0, bulk_modulus=689e6,
                                            load_mass=163.0))
        if k % 10 == 0:
            # The actuator's late_commands counter: 4 before the run, 1 at 2.0 s and 2 more at 3.5 s.
            late = 4 + (k >= 2000) + 2 * (k >= 3500)
            msgs["actuator_state"].append(ActuatorState(source="sim", seq=k, t=t, u=1.0, sol_y=False, sol_z=False,
                                                        armed=True, tripped=k >= 3900, reason="late" if k >= 3900
                                                        else "", late_commands=late))
        if k % 500 == 0 and k:
            msgs["fault_dof"].append(FaultStatus(
                source="fd", seq=k // 500, t=t, dof=0.8 if t >= 2.5 else 0.0, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
                indicators={"leak_lpm": 7.0 if t >= 2.5 else 0.1}, detected=t >= 2.5, window_t0=0.0, window_t1=t,
                fault_type="internal_leakage" if t >= 2.5 else "none", method="flow_balance"))
    return msgs


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("rep") / "run.mcap"
    msgs = synthetic()
    w = McapRecordingWriter(path, "bench", {n: getattr(KEYS, n) for n in msgs}, started=T0, package_version="t")
    for name, ms in msgs.items():
        for m in ms:
            w.write(name, m)
    w.close(ended=T1)
    return path


def test_metrics_have_the_documented_definitions(rec):
    m = run_metrics(load_any(rec))
    assert m["fault_onset_s"] == 2.0 and m["run_s"] == (1.0, N * DT - DT)
    assert m["rmse_before_fault_m_s"] == pytest.approx(0.002) and m["rmse_after_fault_m_s"] == pytest.approx(0.01)
    assert m["max_abs_u_V"] == 5.0 and m["latch_t_s"] == 3.0 and m["dof_set"] == 0.8
    assert m["first_detection_t_s"] == 2.5 and m["detection_delay_s"] == pytest.approx(0.5)
    assert m["false_detections_before_fault"] == 0
    assert m["run_samples"] == 3000 and m["late_commands"] == 3
    assert m["trips"] == [(3.9, "late")] and m["load_mass_kg"] == 163.0
    assert m["max_true_leak_lpm"] == pytest.approx(7.0)
    # The estimate's unit: the flow the simulator's coefficient passes at 3 MPa.
    assert m["true_leak_at_dp_ref_lpm"] == pytest.approx(1e-9 * math.sqrt(3e6) * 6e4)
    # ... at the pressure drop of the calibration given.
    assert run_metrics(load_any(rec), dp_ref_pa=1e6)["true_leak_at_dp_ref_lpm"] == pytest.approx(1e-9 * 1e3 * 6e4)
    assert m["profile"] == "p" and m["modes"] == "ftc"
    # A given onset overrides the truth.
    assert run_metrics(load_any(rec), fault_at=2.2)["detection_delay_s"] == pytest.approx(0.3)
    assert math.isnan(run_metrics({})["fault_onset_s"])


def test_html_is_self_contained_and_pdf_has_figure_and_table_pages(rec, tmp_path):
    out = tmp_path / "r.html"
    res = CliRunner().invoke(app, ["report", str(rec), "-o", str(out)])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    png = re.search(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert png and base64.b64decode(png.group(1))[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http" not in text.replace("http-equiv", "")  # nothing fetched from elsewhere
    for label in ("RMSE before the fault [m/s]", "detection delay [s]", "latch time [s]", "max |u| [V]",
                  "guard trips", "recorded with", "stream sensor_raw"):
        assert label in text, label
    assert "<th>late commands in the run (actuator counter late_commands)</th><td>3</td>" in text
    assert "3.9" in text and "late" in text and manifest_of(rec).rig in text
    pdf = tmp_path / "r.pdf"
    res = CliRunner().invoke(app, ["report", str(rec), "-o", str(pdf)])
    assert res.exit_code == 0, res.output
    data = pdf.read_bytes()
    assert data[:5] == b"%PDF-" and len(re.findall(rb"/Type\s*/Page\b", data)) == 2
    bad = CliRunner().invoke(app, ["report", str(rec), "-o", str(tmp_path / "r.txt")])
    assert bad.exit_code == 2


def test_late_commands_are_the_actuator_counter_or_not_recorded(tmp_path):
    msgs = synthetic()
    # A recording made before ActuatorState carried the counter: the report says so, nothing stands in.
    msgs["actuator_state"] = [m.model_copy(update={"late_commands": None}) for m in msgs["actuator_state"]]
    path = tmp_path / "old.mcap"
    w = McapRecordingWriter(path, "bench", {n: getattr(KEYS, n) for n in msgs}, started=T0, package_version="t")
    for name, ms in msgs.items():
        for m in ms:
            w.write(name, m)
    w.close(ended=T1)
    assert run_metrics(load_any(path))["late_commands"] is None
    out = tmp_path / "old.html"
    assert CliRunner().invoke(app, ["report", str(path), "-o", str(out)]).exit_code == 0
    assert "<th>late commands in the run (actuator counter late_commands)</th><td>not recorded</td>" in out.read_text()
    # Without actuator_state at all, likewise.
    assert late_commands(None, 0.0, 1.0) is None
    # Two actuators over [0.2, 2.6]: "a" counts 10 -> 12, restarts (its count starts again at 0) -> 3 -> 6,
    # so 2 + 3 + 3; "b" from its first state (none before 0.2) to its first at or after 2.6: 0 -> 7.
    state = np.array([(0.0, "a", 10), (1.0, "a", 12), (2.0, "a", 3), (3.0, "a", 6),
                      (0.5, "b", 0), (2.5, "b", 5), (9.0, "b", 7)],
                     dtype=[("t", "f8"), ("source", "U4"), ("late_commands", "f8")])
    assert late_commands(state, 0.2, 2.6) == 8 + 7


def test_the_simulator_state_carries_its_late_commands_counter():
    """What the report reads is the simulator's own counter, as its status reports it, in every state."""
    from eha.codec import decode_strict
    from eha.messages import Request
    from eha.safety import GuardSettings
    from eha.services.simulator.service import SimulatorService, SimulatorSettings
    from test_fault_detector_join import RecordingSession

    bus = RecordingSession()
    sim = SimulatorService(SimulatorSettings(timing="free", state_every=1, guard=GuardSettings(timeout_s=1.0)), bus)
    assert sim._cmd_arm(Request()).ok
    late_at = {5, 6, 11}
    for k in range(15):
        with sim._lock:
            sim.publish(sim.keys.sensor_raw, sim._sample())
        # On time: the command answers the sample just published; late: it answers the one before.
        sim._on_command(ActuatorCommand(source="c", seq=k, t=k * DT, u=0.0, reply_to=k - 1 if k in late_at else k))
        sim._step(k)
    states = [decode_strict(ActuatorState, p) for p in bus.payloads(sim.keys.actuator_state)]
    assert [s.late_commands for s in states] == [sum(1 for j in late_at if j <= k) for k in range(15)]
    assert sim.status().counters["late_commands"] == states[-1].late_commands == 3
