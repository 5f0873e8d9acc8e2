"""A tripped actuator guard ends the controller's run with the reason in its status."""

from __future__ import annotations

import pytest

from eha.client import request
from eha.messages import ActuatorState, ControlStatus

pytestmark = pytest.mark.integration


def since_arm(states: list[ActuatorState]) -> list[ActuatorState]:
    """The states from the run's arm on (none before it).

    The collector may not hold them yet when the run's done status arrives, and the states
    from before the arm are "not armed, not tripped" as well as the ones after the disarm.
    """
    start = next((i for i, x in enumerate(states) if x.armed or x.tripped), None)
    return [] if start is None else states[start:]


def test_guard_trip_ends_the_run_with_a_note(rig):
    # A 0.1 ms watchdog is shorter than any loop-back round trip: the guard must trip.
    rig.start_together(("simulator", "timing=realtime", "rate_hz=500", "guard.timeout_s=0.0001"), ("controller",))
    status = rig.collect(rig.keys.control_status, ControlStatus)
    states = rig.collect(rig.keys.actuator_state, ActuatorState)
    try:
        assert request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump"}).ok
        items = status.wait_for(lambda xs: any(x.done for x in xs), 15.0)
        final = next(x for x in items if x.done)
        first = next(x for x in items if x.mode != "idle")
        assert final.note.startswith("actuator guard tripped")
        assert final.t - first.t < 5.0  # long before the 18 s profile would have ended
        safe = states.wait_for(lambda xs: bool(since_arm(xs)) and (xs[-1].tripped or not xs[-1].armed), 5.0)
        assert safe[-1].u == 0.0
        # The controller's disarm after the trip acknowledges it: the actuator reports disarmed and
        # not tripped (no stale trip for the next run), with the trip's reason kept as history.
        final_state = since_arm(states.wait_for(
            lambda xs: bool(since_arm(xs)) and not xs[-1].armed and not xs[-1].tripped, 5.0))[-1]
        assert final_state.u == 0.0 and final_state.last_trip.startswith("no valid command")
    finally:
        status.close()
        states.close()
