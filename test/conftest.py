"""Shared fixtures: every test gets its own ROS domain and localhost-only discovery, and no ONNX
Runtime build cache (each build is made anew, as a test expects; the cache's own test turns it
on); one torch thread where asked; the small random REMOTE net of the backend and pipeline
tests; the tiny tracker checkpoint file, built once per session (read it, never change it); the
`remote` command run in-process.

Under pytest-xdist (`scripts/run_tests.sh --default-set`) each worker draws its domain ids from
its own residue class, so two tests running at once on two workers never share a domain, and
each worker runs torch on one thread (two workers on two cores: a second thread each would
only contend)."""

import os
import random
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

# Fast DDS maps a domain to UDP ports 7400 + 250 * id (+ offsets), so ids up to 232 are usable.
_DOMAIN_IDS = range(1, 230)


def _worker_domain_ids() -> range:
    """The domain ids this process may use: all of them, or under xdist the worker's share."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw0", "gw1", ...
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if not worker.startswith("gw") or workers < 2:
        return _DOMAIN_IDS
    index = int(worker[2:]) % workers
    return range(_DOMAIN_IDS.start + index, _DOMAIN_IDS.stop, workers)


def pytest_configure(config: pytest.Config) -> None:
    if os.environ.get("PYTEST_XDIST_WORKER"):
        torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> int:
    """A random ROS_DOMAIN_ID per test, so parallel test runs on one machine never meet (the
    worker's share of the ids under xdist)."""
    domain_id = random.SystemRandom().choice(_worker_domain_ids())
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


@pytest.fixture(scope="session")
def tiny_checkpoint_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`node_harness.tiny_checkpoint` (the random 64x64 REMOTE net, seed 0, fp16) saved once
    per session (per xdist worker) and shared: tests read it and never write to it (one that
    changes a checkpoint copies it first)."""
    from remote_ros.testing.node_harness import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory.mktemp("tiny_checkpoint") / "tiny.pt")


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
