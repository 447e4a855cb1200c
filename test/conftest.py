"""Shared fixtures: every test gets its own ROS domain and localhost-only discovery."""

import os
import uuid

import pytest


def _domain_id_for(worker: str) -> int:
    """A ROS_DOMAIN_ID per pytest-xdist worker and process (0..101 are valid with Fast DDS)."""
    digits = "".join(ch for ch in worker if ch.isdigit()) or "0"
    return 10 + (int(digits) * 7 + os.getpid()) % 90


@pytest.fixture(autouse=True)
def _isolated_ros_env(monkeypatch: pytest.MonkeyPatch) -> None:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(_domain_id_for(worker)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("REMOTE_TEST_RUN", uuid.uuid4().hex[:8])
