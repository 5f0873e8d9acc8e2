"""Suite-wide settings: hypothesis sized for a busy 2-core CI machine."""

from hypothesis import HealthCheck, settings

# No per-example deadline: on a loaded machine a normal example can take ten
# times its idle time, and a deadline then fails a correct test. The failing
# example's blob is printed, so a failure reproduces with @reproduce_failure.
settings.register_profile(
    "ci", deadline=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci")
