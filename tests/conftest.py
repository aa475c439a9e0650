"""Shared pytest configuration."""

import os

from hypothesis import HealthCheck, settings

# Two shared cores under CI: wall-clock deadlines would make property tests flaky, and
# timing is measured by bench/, never asserted here.
settings.register_profile(
    "diffbot",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=bool(os.environ.get("CI")),
)
settings.load_profile("diffbot")
