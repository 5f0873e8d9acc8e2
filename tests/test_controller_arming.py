"""The control status stream around the arm acknowledgement of a run (controller in-process, no Zenoh)."""

from types import SimpleNamespace

from eha.codec import decode_strict
from eha.messages import Ack, ControlStatus, SensorSample
from eha.services.controller.service import ControllerService, ControllerSettings
from fakes import RecordingSession

DT = 1e-3


def _sample(k: int) -> SensorSample:
    return SensorSample(source="sim", seq=k, t=k * DT, p_a=2e6, p_b=1e6, x=0.1, dt=DT)


def _statuses(ctl, session) -> list[ControlStatus]:
    return [decode_strict(ControlStatus, payload) for payload in session.payloads(ctl.keys.control_status)]


def _run_with_ack_overtaking_the_arming_sample(arm_k: int):
    """Engage a run while samples 0 .. arm_k - 1 arrive before the arm acknowledgement, whose
    actuator state says it was armed at sample ``arm_k``; that sample is handled only after the
    acknowledgement, then the run goes on."""
    session = RecordingSession()
    ctl = ControllerService(ControllerSettings(), session=session)
    ctl._actuator_request = lambda verb, args=None, epoch=None: verb

    def wait(future, what):
        for k in range(arm_k):
            ctl._on_sample(_sample(k))
        return Ack(ok=True, service="sim", state={"t": arm_k * DT})

    ctl._wait = wait
    ack = ctl._cmd_run(SimpleNamespace(args={"profile": "step-input-1v", "mode": "input"}))
    assert ack.ok, ack.message
    for k in range(arm_k, arm_k + 20):
        ctl._on_sample(_sample(k))
    return ctl, session


def test_the_arming_sample_handled_after_the_acknowledgement_reports_no_idle_status_inside_the_run():
    ctl, session = _run_with_ack_overtaking_the_arming_sample(arm_k=5)
    statuses = _statuses(ctl, session)
    # The provisional statuses (0 .. 4), none for the arming sample 5, then the run from 6 on.
    assert [round(s.t / DT) for s in statuses] == [*range(5), *range(6, 25)]
    assert {s.mode for s in statuses} == {"input"}


def test_outside_a_run_every_sample_has_its_idle_status():
    session = RecordingSession()
    ctl = ControllerService(ControllerSettings(), session=session)
    for k in range(10):
        ctl._on_sample(_sample(k))
    statuses = _statuses(ctl, session)
    assert [s.mode for s in statuses] == ["idle"] * 10
