"""`eha up` reports what went wrong during a run: a stopped recording (without blocking its loop), a guard trip."""

import time

from eha.cli.up import RecorderWatch, aborted_recordings
from eha.codec import encode
from eha.keys import Keys
from eha.messages import ServiceStatus


def test_only_new_aborts_count():
    assert aborted_recordings({}, {"recordings": 2}) == []
    assert aborted_recordings({"recording_aborted:EIO": 1}, {"recording_aborted:EIO": 1}) == []
    assert aborted_recordings({"recording_aborted:EIO": 1},
                              {"recording_aborted:EIO": 1, "recording_aborted:ENOSPC": 1}) == ["ENOSPC"]


def test_the_watch_reports_an_abort_once_and_never_blocks(isolated_session):
    keys = Keys("watch")
    counters = {"recordings": 1}

    def on_query(query):
        query.reply(keys.status("recorder"), encode(ServiceStatus(
            service="recorder", instance="recorder", package_version="0", uptime_s=1.0, counters=dict(counters))))

    session = isolated_session
    queryable = session.declare_queryable(keys.status("recorder"), on_query)
    watch = RecorderWatch(session, keys, period_s=0.05, timeout_s=1.0)

    def polled(seconds: float) -> list[str]:
        seen, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.monotonic()
            seen += watch.poll(t0)
            assert time.monotonic() - t0 < 0.05  # never waits for the reply
            time.sleep(0.01)
        return seen

    assert polled(0.5) == [] and watch.counters == {"recordings": 1}
    counters["recording_aborted:ENOSPC"] = 1
    assert polled(0.5) == ["ENOSPC"]
    assert polled(0.3) == [] and watch.aborted == ["ENOSPC"]
    queryable.undeclare()
    assert polled(0.3) == []  # nobody answers: asked again, nothing reported


def test_the_trip_advice_fits_the_timing():
    from eha.cli.up import trip_advice

    assert "--timing lockstep" in trip_advice("actuator guard tripped: no valid command for 0.050 s", "paced")
    lockstep = trip_advice("actuator guard tripped: no command for sample 7 within 1 s", "lockstep")
    assert "lock-step wait" in lockstep and "--timing lockstep" not in lockstep
    assert trip_advice("actuator restarted: its sample clock is before the run's start", "realtime") == ""
