"""Shared fixtures: every test gets its own ROS domain and localhost-only discovery, and no ONNX
Runtime build cache (each build is made anew, as a test expects; the cache's own test turns it
on); one torch thread where asked; the small random REMOTE net of the backend and pipeline
tests; the `remote` command run in-process."""

import random
from types import SimpleNamespace

import pytest
import torch

# Fast DDS maps a domain to UDP ports 7400 + 250 * id (+ offsets), so ids up to 232 are usable.
_DOMAIN_IDS = range(1, 230)


@pytest.fixture(autouse=True)
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> int:
    """A random ROS_DOMAIN_ID per test, so parallel test runs on one machine never meet."""
    domain_id = random.SystemRandom().choice(_DOMAIN_IDS)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain_id


@pytest.fixture(autouse=True)
def no_build_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """REMOTE_ROS_CACHE empty: no ONNX Runtime build is read from or written to disk (the
    processes a test starts inherit it)."""
    monkeypatch.setenv("REMOTE_ROS_CACHE", "")


@pytest.fixture
def one_torch_thread():
    """One intra-op torch thread for the test (restored after): two threads on a shared 2-core
    machine contend and run ~10x slower. Model tests use it through ``pytestmark``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def remote64():
    """The REMOTE net at 64 x 64, random weights (seed 0), in eval mode, with one torch thread
    for the module's tests (restored after)."""
    from remote_core.models import build_model, get_config

    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield build_model(get_config("remote", input_size=(64, 64))).eval()
    torch.set_num_threads(saved)


@pytest.fixture
def remote(capsys):
    """``remote(*args)`` runs the `remote` command in this process (``remote_ros.cli.main``) and
    returns SimpleNamespace(returncode, stdout, stderr); torch's thread count, which the
    commands set (``--threads``), is restored afterwards."""
    from remote_ros.cli import main

    before = torch.get_num_threads()

    def run(*args: object) -> SimpleNamespace:
        returncode = main([str(a) for a in args])
        captured = capsys.readouterr()
        return SimpleNamespace(returncode=returncode, stdout=captured.out, stderr=captured.err)

    yield run
    torch.set_num_threads(before)
