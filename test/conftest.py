"""Shared fixtures: every test gets its own ROS domain and localhost-only discovery."""

import random

import pytest

# Fast DDS maps a domain to UDP ports 7400 + 250 * id (+ offsets), so ids up to 232 are usable.
_DOMAIN_IDS = range(1, 230)


@pytest.fixture(autouse=True)
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> int:
    """A random ROS_DOMAIN_ID per test, so parallel test runs on one machine never meet."""
    domain_id = random.SystemRandom().choice(_DOMAIN_IDS)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain_id
