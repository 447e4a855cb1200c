"""Shared set-up of the tracker_node benchmarks (bench/fuzz_node.py, bench/load_node.py).

They drive the node with the harness the tests use (the remote_ros.testing package:
remote_ros/testing/node_harness.py and friends), so the benchmark measures exactly what the tests
assert. Run them inside the overlay: ``source install/setup.bash``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


def isolate_ros_domain() -> None:
    """Give this run its own ROS domain (unless ROS_DOMAIN_ID is set), localhost-only discovery.

    Call it before rclpy.init: rclpy reads it there, and the tracker_node process inherits it.
    """
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randrange(1, 230)))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


@contextmanager
def checkpoint_file(given: str | None) -> Iterator[Path]:
    """``given``, or the tests' tiny random REMOTE checkpoint in a temporary folder."""
    if given:
        yield Path(given)
        return
    from remote_ros.testing.node_harness import tiny_checkpoint

    with tempfile.TemporaryDirectory() as folder:
        yield tiny_checkpoint(Path(folder) / "tiny.pt")


@dataclass
class NodeRun:
    """A tracker_node process, the test's link to it, and (after the run) how it ended."""

    proc: subprocess.Popen
    link: object
    exit_code: int | None = None
    log: str = ""


@contextmanager
def running_node(
    checkpoint: Path,
    params: list[str],
    ready_timeout_s: float | None = None,
    profile_out: Path | None = None,
) -> Iterator[NodeRun]:
    """Start tracker_node with ``params``, yield once it is up (within ``ready_timeout_s``,
    default the harness's START_TIMEOUT_S); SIGINT it at the end. With ``profile_out`` the
    node runs under bench/live_node_profile.py (SIGUSR1 / SIGUSR2 to the process start and end
    its profile window, written to ``profile_out``)."""
    from remote_ros.testing.node_harness import NodeLink, start_tracker_node, tracker_node_args
    from remote_ros.testing.ros_util import ros_node, stop

    if profile_out is None:
        proc = start_tracker_node(checkpoint, *params)
    else:
        wrapper = Path(__file__).with_name("live_node_profile.py")
        command = [sys.executable, str(wrapper), "--out", str(profile_out), "--"]
        proc = subprocess.Popen(
            [*command, *tracker_node_args(checkpoint, *params)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    run = NodeRun(proc, None)
    try:
        with ros_node("node_bench") as (node, executor):
            run.link = NodeLink(node, executor)
            ready = (
                run.link.wait_ready()
                if ready_timeout_s is None
                else (run.link.wait_ready(ready_timeout_s))
            )
            if not ready:
                raise RuntimeError(f"tracker_node did not come up: {stop(proc)[1]}")
            yield run
    finally:
        run.exit_code, run.log = stop(proc, signal.SIGINT)
