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


@pytest.hookimpl(tryfirst=True)  # before -m selects by marker
def pytest_collection_modifyitems(config, items):
    """Tests that start services run one after another; the numerical tests beside them, a module at a time.

    With pytest-xdist (``-n 2 --dist loadgroup``, the default addopts) all tests that start
    service processes share one worker, so they never compete with each other for the
    machine's cores and ports, while the other worker runs the in-process tests module by module
    (a module's fixtures are built once).
    """
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if path.startswith(("tests/integration/", "tests/chaos/")):
            item.add_marker(pytest.mark.integration)
        group = "integration" if item.get_closest_marker("integration") else path
        item.add_marker(pytest.mark.xdist_group(group))
