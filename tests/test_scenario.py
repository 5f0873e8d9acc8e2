"""Scenario runner: spec validation, online detection path, fixed DoF_set, results files."""

import json

import numpy as np
import pytest
from pydantic import ValidationError

from eha.detection.dof import DegreeOfFault, MeasureThresholds, thesis_lab_rig
from eha.control.arbiter import DofLatch
from eha.detection.flow_balance import FlowDecisionResult
from eha.detection.flow_balance import default_model as default_flow_model
from eha.sim.scenario import (
    DEFAULT_CALIBRATION,
    SCENARIOS,
    ControllerSpec,
    DetectionSpec,
    FaultSpec,
    ScenarioSpec,
    chunk_indication,
    detector_model,
    named_scenario,
    run_scenario,
    segment_metrics,
    write_results,
)


def test_spec_rejects_unknown_keys_and_bad_loads():
    with pytest.raises(ValidationError):
        ScenarioSpec(colour="red")
    with pytest.raises(ValidationError):
        ScenarioSpec(loads=(400.0,))
    with pytest.raises(ValidationError):
        ScenarioSpec(controller={"kind": "lqr"})
    assert set(SCENARIOS) >= {"healthy-pid", "healthy-fopid", "ftc-leak-7", "ftc-leak-3.2", "ftc-leak-1.5",
                              "hysteresis-0", "hysteresis-0.2"}
    with pytest.raises(KeyError):
        named_scenario("nope")


def test_fixed_dof_set_switches_the_arbiter_at_its_time():
    spec = ScenarioSpec(profile="step-0.05", loads=(163.0,), faults=(FaultSpec(t=1.5, value=7.0),),
                        dof_set=0.8, dof_set_t=3.0, detection=DetectionSpec(enabled=False))
    run = run_scenario(spec).runs[0]
    lp = run.loop
    assert np.all(lp.w_f[lp.t < 3.0] == 0.0) and np.all(lp.w_f[lp.t >= 3.0] == 1.0)
    np.testing.assert_array_equal(lp.u[lp.t >= 3.0], lp.u_f[lp.t >= 3.0])
    assert [round(s["t0"], 3) for s in run.metrics["segments"]] == [0.0, 1.5, 3.0]


def _hair_trigger_model():
    # Thresholds far below anything a pressure signal shows: every ready point detects.
    tiny = MeasureThresholds(mean=1e-9, amax=1e-9, var=1e-12)
    return DegreeOfFault(created=thesis_lab_rig().created, source="test: hair trigger",
                         sigma=tiny, length=tiny, d4=tiny, c_dof=1.0, fd_window=4, d4_frame_samples=1024)


def test_online_latch_closes_after_ready_plus_hold(tmp_path):
    path = tmp_path / "dof.json"
    path.write_text(_hair_trigger_model().model_dump_json())
    spec = ScenarioSpec(profile="dig-and-dump", loads=(0.0,),
                        detection=DetectionSpec(method="fractal", model_path=str(path), hold_s=2.0, chunk=512))
    res = run_scenario(spec)
    run = res.runs[0]
    assert res.detector_source == "test: hair trigger"
    # Ready once 4 fractal points (1024 + 3*512 samples, + the denoiser's 96-sample delay)
    # and 64 level-4 coefficients exist, then 2 s of chunks; DoF_set applies from the next chunk.
    ready_t = run.dof_t[np.argmax(run.detected)]
    assert 2.5 < ready_t < 4.0
    assert ready_t + 2.0 <= run.latch_t <= ready_t + 2.0 + 2 * 0.512
    lp = run.loop
    assert np.all(lp.dof_set[lp.t < run.latch_t] == 0.0)
    after = lp.dof_set[lp.t >= run.latch_t]
    assert after.size and np.all(after == after[0]) and after[0] > 0


def _decision(t, *, leak=False, ready=True):
    if not ready:
        return FlowDecisionResult(t, 0.0, False, "none", 0.0, float("nan"), float("nan"), False,
                                  "closed chamber at charge pressure (make-up check valve)")
    if leak:
        return FlowDecisionResult(t, 0.6, True, "internal_leakage", 0.9, 7.0, 7e8, True)
    return FlowDecisionResult(t, 0.0, False, "none", 0.0, 0.0, 7e8, True)


def test_chunk_latch_treats_undecidable_chunks_as_the_controller_service_does():
    # 0.5 s decisions: 5 s of leak, 12.5 s the detector cannot see (mixed into the
    # chunks at its edges), then leak again. The controller service feeds the latch
    # each status with its `decidable`; the scenario runner feeds it chunk by chunk.
    kinds = ["leak"] * 10 + ["blind"] * 25 + ["leak"] * 20
    decisions = [_decision(0.5 * i, leak=k == "leak", ready=k != "blind") for i, k in enumerate(kinds)]
    per_status = DofLatch(20.0)
    status_latch_t = next(0.5 * (i + 1) for i, r in enumerate(decisions)
                          if per_status.step(0.5 * i, 0.5, r.dof, r.detected, decidable=r.ready).latched)
    chunked = DofLatch(20.0)
    chunk_latch_t = next(0.5 * (i + 3) for i in range(0, len(decisions), 3)
                         if chunked.step(0.5 * i, 1.5, *chunk_indication(decisions[i:i + 3])).latched)
    assert status_latch_t == 20.0  # the blind 12.5 s count towards the hold between two indications
    assert chunk_latch_t - status_latch_t < 1.5  # within one chunk of the per-status rule
    assert chunked.state.dof_set == per_status.state.dof_set == 0.6
    # A chunk whose decided decisions include a healthy one clears the hold; an empty one cannot see.
    assert chunk_indication([_decision(0.0, leak=True), _decision(0.5)]) == (0.0, False, True)
    assert chunk_indication([_decision(0.0, ready=False), _decision(0.5, leak=True)]) == (0.6, True, True)
    assert chunk_indication([]) == (0.0, False, False)


def test_thesis_preset_does_not_latch_on_the_simulator(tmp_path):
    path = tmp_path / "thesis.json"
    path.write_text(thesis_lab_rig().model_dump_json())
    spec = ScenarioSpec(profile="step-0.05", repeats=2, loads=(0.0,), faults=(FaultSpec(t=0.0, value=7.0),),
                        detection=DetectionSpec(method="fractal", model_path=str(path)))
    res = run_scenario(spec)
    run = res.runs[0]
    assert res.detector_source == thesis_lab_rig().source
    assert np.isnan(run.latch_t) and np.all(run.loop.dof_set == 0.0)
    assert run.dof.size > 0


def test_default_detector_is_the_packaged_simulated_rig_calibration():
    assert detector_model(DetectionSpec()) == default_flow_model()
    model = detector_model(DetectionSpec(method="fractal"))
    packaged = DegreeOfFault.model_validate_json(DEFAULT_CALIBRATION.read_text())
    assert model == packaged


def test_live_flow_balance_latch_switches_to_the_faulty_blend():
    """7 L/min from 10 s: detected within a block or two, latched after the 20 s hold, DoF_set ~0.8."""
    spec = ScenarioSpec(profile="dig-and-dump", repeats=2, loads=(367.0,), faults=(FaultSpec(t=10.0, value=7.0),))
    run = run_scenario(spec).runs[0]
    first = run.dof_t[np.argmax(run.detected)]
    assert 10.0 < first <= 12.0
    assert first + 20.0 <= run.latch_t <= first + 20.0 + 2 * 0.512
    lp = run.loop
    assert np.all(lp.dof_set[lp.t < run.latch_t] == 0.0)
    assert 0.7 < lp.dof_set[-1] < 0.9
    healthy = run_scenario(spec.model_copy(update={"faults": ()})).runs[0]
    assert np.isnan(healthy.latch_t) and not healthy.detected.any()


def test_write_results_round_trip(tmp_path):
    spec = ScenarioSpec(name="tiny", profile="step-0.05", loads=(0.0, 367.0),
                        controller=ControllerSpec(kind="pid"), detection=DetectionSpec(enabled=False))
    res = run_scenario(spec)
    paths = write_results(res, tmp_path, plots=True)
    names = sorted(p.name for p in paths)
    assert names == ["tiny.json", "tiny.npz", "tiny_0kg.png", "tiny_367kg.png"]
    data = np.load(tmp_path / "tiny.npz")
    np.testing.assert_array_equal(data["loads"], [0.0, 367.0])
    np.testing.assert_array_equal(data["run1_u"], res.runs[1].loop.u)
    summary = json.loads((tmp_path / "tiny.json").read_text())
    assert ScenarioSpec.model_validate(summary["scenario"]) == spec
    assert summary["runs"][1]["metrics"]["whole"]["rmse"] == res.runs[1].metrics["whole"]["rmse"]


def test_segment_metrics_known_values():
    spec = ScenarioSpec(profile="step-0.05", loads=(0.0,), controller=ControllerSpec(kind="pid"),
                        detection=DetectionSpec(enabled=False))
    lp = run_scenario(spec).runs[0].loop
    m = segment_metrics(lp, 0.0, lp.t[-1] + lp.t[1])
    err = lp.reference - lp.v_est
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    tail = (lp.t >= 4.5) & (lp.t < 5.0)  # last 0.5 s of the 1..5 s pulse
    assert m["sse"] == pytest.approx(abs(err[tail].mean()))
    assert m["max_abs_u"] == pytest.approx(np.max(np.abs(lp.u)))
