"""The controller service's DoF_set latch rule (``loop.latch_severity``), in process, no Zenoh."""

from types import SimpleNamespace

import pytest

from eha.codec import decode_strict
from eha.messages import Ack, ControlStatus, FaultStatus, SensorSample
from eha.services.controller.service import ControllerService, ControllerSettings
from fakes import RecordingSession

DT = 1e-3
HOLD_S = 0.05


def _growing(k: int) -> float:
    return 0.1 if k < 150 else 0.5


def _run_with_growing_fault(severity: str, dof_at=_growing):
    """A 0.3 s run whose detector (a status every 10 samples) indicates ``dof_at(sample)``: by default
    DoF 0.1, then from 0.15 s 0.5."""
    session = RecordingSession()
    settings = ControllerSettings(loop={"controller": "ftc", "latch_hold_s": HOLD_S, "latch_severity": severity})
    ctl = ControllerService(settings, session=session)
    ctl._actuator_request = lambda verb, args=None, epoch=None: verb
    requests = []
    ctl._detector_request = requests.append
    ctl._wait = lambda future, what: Ack(ok=True, service="sim", state={"t": 0.0})
    ctl._alive.add("fd")
    ack = ctl._cmd_run(SimpleNamespace(args={"profile": "step-input-1v", "mode": "input"}))
    assert ack.ok, ack.message
    for k in range(1, 300):
        if k % 10 == 0:
            dof = dof_at(k)
            ctl._on_dof(FaultStatus(source="fd", seq=k // 10, t=k * DT, dof=dof, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
                                    detected=True, fault_type="internal_leakage", window_t0=k * DT - 0.01,
                                    window_t1=k * DT, method="flow_balance"))
        ctl._on_sample(SensorSample(source="sim", seq=k, t=k * DT, p_a=2e6, p_b=1e6, x=0.1, dt=DT))
    statuses = [decode_strict(ControlStatus, p) for p in session.payloads(ctl.keys.control_status)]
    return ctl, requests, statuses


def test_thesis_latch_holds_the_first_severity_and_lets_the_detector_sleep():
    ctl, requests, statuses = _run_with_growing_fault("thesis")
    assert requests == ["dormant"]
    assert statuses[-1].latched and statuses[-1].dof_set == pytest.approx(0.1)
    assert ctl.counted("dof_latched") == 1 and ctl.counted("dof_set_raised") == 0


def test_tracking_latch_keeps_the_detector_awake_and_follows_the_growing_fault():
    ctl, requests, statuses = _run_with_growing_fault("track")
    assert "dormant" not in requests
    latched = [s.dof_set for s in statuses if s.latched]
    assert latched[0] == pytest.approx(0.1) and latched[-1] == pytest.approx(0.5)
    assert all(b >= a for a, b in zip(latched, latched[1:]))
    assert ctl.counted("dof_latched") == 1 and ctl.counted("dof_set_raised") == 1


def test_tracking_latch_settles_back_when_the_fault_indicates_less_for_longer_and_counts_it():
    # 0.1, then 0.5 for 0.06 s (one hold: the episode restarts at 0.5), then 0.2 for 0.14 s:
    # the 0.2 holds join the episode and outweigh the 0.5 one.
    ctl, _, statuses = _run_with_growing_fault("track", lambda k: 0.1 if k < 100 else 0.5 if k < 160 else 0.2)
    latched = [s.dof_set for s in statuses if s.latched]
    assert latched[0] == pytest.approx(0.1) and max(latched) == pytest.approx(0.5)
    assert latched[-1] == pytest.approx(0.2)
    assert ctl.counted("dof_set_raised") >= 1 and ctl.counted("dof_set_lowered") >= 1
