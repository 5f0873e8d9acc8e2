"""Suite-wide settings: hypothesis sized for a busy 2-core CI machine."""

import pytest
from hypothesis import HealthCheck, settings

# No per-example deadline: on a loaded machine a normal example can take ten
# times its idle time, and a deadline then fails a correct test. The failing
# example's blob is printed, so a failure reproduces with @reproduce_failure.
settings.register_profile(
    "ci", deadline=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")


@pytest.fixture
def isolated_session():
    """A Zenoh peer session that listens nowhere and scouts nothing: it hears only itself."""
    import json

    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    yield session
    session.close()


#: Integration modules whose loops run in lock-step (simulated time): load from elsewhere slows
#: them but does not change what they judge. They form a second group, so that they run on the
#: worker that has finished the in-process tests while the other runs the real-time ones; as
#: one group the integration tests were the suite's critical path (7 min 19 s idle on one worker,
#: the other idle after about 1.5 min).
LOCKSTEP_MODULES = frozenset(f"tests/integration/{m}.py" for m in (
    "test_dashboard_browser", "test_fault_detector_service", "test_replay", "test_recorder_service",
    "test_controller_modes", "test_tuner_online"))


@pytest.hookimpl(tryfirst=True)  # before -m selects by marker
def pytest_collection_modifyitems(config, items):
    """Tests that start services run in two queues; the numerical tests beside them, a module at a time.

    With pytest-xdist (``-n 2 --dist loadgroup``, the default addopts) the tests that start
    service processes share two groups: the lock-step modules (:data:`LOCKSTEP_MODULES`)
    one, every other integration test (real-time loops, timing bounds) the other, each run
    one test after another on one worker, so no more than two loops ever compete for the
    machine's cores. The in-process tests run module by module beside them (a module's
    fixtures are built once).
    """
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if path.startswith(("tests/integration/", "tests/chaos/")):
            item.add_marker(pytest.mark.integration)
        if path in LOCKSTEP_MODULES:
            group = "integration-lockstep"
        elif item.get_closest_marker("integration"):
            group = "integration"
        else:
            group = path
        item.add_marker(pytest.mark.xdist_group(group))
