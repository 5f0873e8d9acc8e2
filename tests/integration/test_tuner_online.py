"""Online FOPID tuning over Zenoh against the lock-step simulator and the controller."""

from __future__ import annotations

import signal
import time

import pytest

from eha.client import request
from eha.control.gains import FOPIDParams, preset
from eha.tuning.objective import ObjectiveConfig, SafetyLimits, vector_from_params
from eha.tuning.online import OnlineSettings, tune_online
from eha.tuning.results import best_params

pytestmark = pytest.mark.integration

X0 = list(vector_from_params(preset("healthy")))
# The simulated plant can end a run with both chambers near relief pressure (docs/tuning.md, known
# problems), which the default 6 MPa bound then refuses before the next experiment; these tests check
# the tuner's mechanics, so the bound is put above the relief pressure.
LIMITS = SafetyLimits(p_max=7.5e6)
# Up 0.05 m and back in 4 s (the shape of dig-and-dump's first half, shortened: in lock-step each
# experiment takes about its simulated time): repeated experiments must return the rod.
OUT_AND_BACK = ("time,velocity\n0,0\n0.5,0\n0.501,0.05\n1.5,0.05\n1.501,0\n2,0\n2.001,-0.05\n3,-0.05\n"
                "3.001,0\n4,0\n")


@pytest.fixture(scope="module")
def loop(rig, tmp_path_factory):
    # Composed as eha up runs them (the fast loop): a lock-step period costs a hand-off, not a round trip.
    rig.start("simulator+controller", "simulator:timing=lockstep", "simulator:seed=3", "simulator:lockstep_timeout_s=10")
    path = tmp_path_factory.mktemp("profile") / "out-and-back.csv"
    path.write_text(OUT_AND_BACK)
    rig.profile = str(path)
    return rig


def controller_settings(rig) -> dict:
    ack = request(rig.session, rig.keys.command("control", "gains"), {"set": "healthy"}, timeout=5.0)
    assert ack.ok, ack.message
    return ack.state


def tuner_status(rig) -> dict:
    ack = request(rig.session, rig.keys.command("tuner", "status"), timeout=5.0)
    assert ack.ok
    return ack.state


def test_short_online_tuning_applies_the_best_gains(loop):
    assert controller_settings(loop)["controller"] == "pid"
    res = tune_online(loop.session, loop.keys, ObjectiveConfig(profile=loop.profile, limits=LIMITS), restarts=1, max_iter=1,
                      max_fev=3, x0=X0, apply_best=True, settings=OnlineSettings(settle_s=0.0))
    assert res.mode == "online" and len(res.evaluations) == 3 and res.stop_reason == ""  # resumable
    best, of = best_params(res)
    # The start (the Table 5.3 gains) completes the run inside the envelope.
    assert res.evaluations[0][-1] < res.objective.limits.of_cap
    assert of == min(e[-1] for e in res.evaluations)
    st = controller_settings(loop)
    assert st["controller"] == "fopid"
    assert FOPIDParams(**st["healthy"]) == best


def test_online_tuning_without_apply_restores_gains_and_kind(loop):
    request(loop.session, loop.keys.command("control", "gains"), {"set": "controller", "kind": "pid"})
    before = controller_settings(loop)
    tune_online(loop.session, loop.keys, ObjectiveConfig(profile=loop.profile, limits=LIMITS), restarts=1, max_iter=1,
                max_fev=1, x0=[6.0, 90.0, 0.1, 0.9, 0.95], settings=OnlineSettings(settle_s=0.0))
    after = controller_settings(loop)
    assert after["healthy"] == before["healthy"] and after["controller"] == "pid"


def test_tuner_service_runs_and_stop_restores_previous_gains(loop):
    loop.start("tuner")
    before = controller_settings(loop)
    ack = request(loop.session, loop.keys.command("tuner", "start"),
                  {"profile": loop.profile, "limits": LIMITS.model_dump(), "restarts": 1, "max_iter": 1, "max_fev": 1, "x0": X0}, timeout=5.0)
    assert ack.ok, ack.message
    assert not request(loop.session, loop.keys.command("tuner", "start"), {}, timeout=5.0).ok  # one at a time
    deadline = time.monotonic() + 60
    while tuner_status(loop)["state"] == "running" and time.monotonic() < deadline:
        time.sleep(0.2)
    st = tuner_status(loop)
    assert st["state"] == "done", st
    assert FOPIDParams(**controller_settings(loop)["healthy"]) == FOPIDParams(**st["best"])
    # A stop in the middle of an experiment restores the gains in force at the start.
    request(loop.session, loop.keys.command("control", "gains"), {"set": "healthy", **before["healthy"]})
    ack = request(loop.session, loop.keys.command("tuner", "start"),
                  {"profile": loop.profile, "limits": LIMITS.model_dump(), "restarts": 1, "max_iter": 5, "x0": [6.0, 90.0, 0.1, 0.9, 0.95]},
                  timeout=5.0)
    assert ack.ok
    time.sleep(1.5)
    assert request(loop.session, loop.keys.command("tuner", "stop"), timeout=5.0).ok
    deadline = time.monotonic() + 30
    while tuner_status(loop)["state"] == "running" and time.monotonic() < deadline:
        time.sleep(0.2)
    assert tuner_status(loop)["state"] == "stopped"
    assert controller_settings(loop)["healthy"] == before["healthy"]


def test_killed_tuner_leaves_controller_on_last_good_gains(loop):
    good = controller_settings(loop)["healthy"]
    if "tuner" in loop.procs:
        loop.stop("tuner")
    loop.start("tuner", "online.trial_gains=true")
    ack = request(loop.session, loop.keys.command("tuner", "start"),
                  {"profile": loop.profile, "limits": LIMITS.model_dump(), "restarts": 1, "max_iter": 5, "apply": False,
                   "x0": [6.0, 90.0, 0.1, 0.9, 0.95]}, timeout=5.0)
    assert ack.ok
    time.sleep(1.5)  # a candidate is on the controller now
    loop.stop("tuner", sig=signal.SIGKILL)
    deadline = time.monotonic() + 15
    while controller_settings(loop)["healthy"] != good and time.monotonic() < deadline:
        time.sleep(0.2)
    assert controller_settings(loop)["healthy"] == good
