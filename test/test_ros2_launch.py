"""The installed package driven by the real ROS 2 command line, as a ROS user drives it.

`ros2 launch`, `ros2 lifecycle` and `ros2 param` (get, dump) are built from the upstream jazzy
sources in ../shared/vendor/ros2-tools (`make ros2-tools` -> build/ros2-tools, once). Where
../shared is absent these tests skip and say so; test/test_launch_files.py checks the launch
files without them. Every wait is on a condition (a command's answer) with a deadline. Each
test has its own ROS_DOMAIN_ID and localhost-only discovery (test/conftest.py); the ros2
commands run with ``--no-daemon`` so that no daemon outlives a test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TOOLS_SOURCE = ROOT.parent / "shared" / "vendor" / "ros2-tools"
TOOLS = ROOT / "build" / "ros2-tools"
NODE = "/endoscope/remote_tracker"
DISCOVERY = ["--no-daemon", "--spin-time", "3"]
CAMERA_TO_BASE = [0.01, 0.0, 0.12, 0.0, 0.0, 0.0, 1.0]
LAUNCH_FILES = ["tracker.launch.py", "tracker.launch.xml"]
SHIPPED_CHECKPOINT = ROOT / "remote_ros" / "data" / "remote_sim.pt"


@pytest.fixture(scope="module")
def ros2_tools() -> Path:
    """build/ros2-tools, built by `make ros2-tools` if it is not yet (a no-op when it is)."""
    if not (TOOLS_SOURCE / "build.sh").is_file():
        pytest.skip(
            f"{TOOLS_SOURCE} is absent: the real ros2 launch/lifecycle/param tools cannot be "
            "built (a checkout without ../shared); test_launch_files.py checks the launch files"
        )
    build = subprocess.run(
        ["make", "--no-print-directory", "ros2-tools"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    assert (TOOLS / "env.sh").is_file(), build.stdout
    return TOOLS


def ros2_command(tools: Path, *args: str) -> list[str]:
    """``ros2 ARGS`` in the overlay (already sourced) plus the built tools' env.sh."""
    return ["bash", "-c", 'source "$0/env.sh" && exec ros2 "$@"', str(tools), *args]


def ask(tools: Path, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    """``ros2 ARGS``, asked again while the node is not discovered yet ("Node not found": the
    request was not sent), until ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        answer = subprocess.run(
            ros2_command(tools, *args), capture_output=True, text=True, timeout=120, cwd=ROOT
        )
        if "Node not found" not in answer.stderr or time.monotonic() > deadline:
            return answer


def wait_for_state(
    tools: Path, state: str, launch: subprocess.Popen, log: Path, timeout: float = 120
) -> None:
    """Wait until `ros2 lifecycle get` answers ``state`` (while the launch still runs)."""
    deadline = time.monotonic() + timeout
    answer = None
    while time.monotonic() < deadline:
        if launch.poll() is not None:
            pytest.fail(f"ros2 launch ended with {launch.returncode}:\n{log.read_text()}")
        answer = ask(
            tools, "lifecycle", "get", *DISCOVERY, NODE, timeout=deadline - time.monotonic()
        )
        if answer.stdout.strip() == state:
            return
    pytest.fail(f"{NODE} not {state!r} within {timeout} s: {answer}\n{log.read_text()}")


@pytest.fixture
def user_params(tmp_path: Path) -> Path:
    """A user's parameter file: the shipped one (keyed /**) with three values changed (the
    checkpoint named explicitly: the empty checkpoint:= of the launch must not override it)."""
    content = yaml.safe_load((ROOT / "config" / "tracker.yaml").read_text())
    content["/**"]["ros__parameters"].update(
        path_max_size=77, world_frame="odom", checkpoint=str(SHIPPED_CHECKPOINT)
    )
    path = tmp_path / "my_tracker.yaml"
    path.write_text(yaml.safe_dump(content))
    return path


@pytest.fixture
def started() -> Iterator[list[subprocess.Popen]]:
    """Launches started by a test; each is stopped with SIGINT (then SIGKILL) at the end."""
    launches: list[subprocess.Popen] = []
    yield launches
    for launch in launches:
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
            try:
                launch.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(launch.pid, signal.SIGKILL)
                launch.wait(timeout=30)


@pytest.mark.parametrize("launch_file", LAUNCH_FILES)
def test_launch_under_a_namespace_with_a_users_file_then_lifecycle_set(
    ros2_tools: Path, user_params: Path, started: list, tmp_path: Path, launch_file: str
) -> None:
    log = tmp_path / "launch.log"
    with log.open("w") as out:
        launch = subprocess.Popen(
            ros2_command(
                ros2_tools,
                "launch",
                "remote_ros",
                launch_file,
                "namespace:=endoscope",
                f"params_file:={user_params}",
                "autostart:=false",
                "base_frame:=tool0",
                f"camera_to_base:={CAMERA_TO_BASE}",
            ),
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            start_new_session=True,
        )
    started.append(launch)

    wait_for_state(ros2_tools, "unconfigured [1]", launch, log)
    answer = ask(ros2_tools, "param", "get", *DISCOVERY, NODE, "path_max_size")
    assert answer.stdout.strip() == "Integer value is: 77", answer  # from the user's file
    answer = ask(ros2_tools, "param", "dump", *DISCOVERY, NODE)
    values = yaml.safe_load(answer.stdout)[NODE]["ros__parameters"]
    assert values["world_frame"] == "odom", answer  # the user's file
    assert (values["base_frame"], values["camera_to_base"]) == ("tool0", CAMERA_TO_BASE)
    assert (values["autostart"], values["checkpoint"]) == (False, str(SHIPPED_CHECKPOINT))
    for transition in ("configure", "activate"):
        answer = ask(ros2_tools, "lifecycle", "set", *DISCOVERY, NODE, transition)
        assert answer.stdout.strip() == "Transitioning successful", (answer, log.read_text())
    wait_for_state(ros2_tools, "active [3]", launch, log)
    assert f"configured: {SHIPPED_CHECKPOINT}" in log.read_text()
    os.killpg(launch.pid, signal.SIGINT)
    assert launch.wait(timeout=60) == 0, log.read_text()


def launch_to_the_end(
    tools: Path, launch_file: str, *arguments: str
) -> tuple[subprocess.CompletedProcess, str]:
    """``ros2 launch remote_ros LAUNCH_FILE ARGUMENTS`` run until it ends by itself (at most
    240 s): the finished process and its stdout and stderr together."""
    run = subprocess.run(
        ros2_command(tools, "launch", "remote_ros", launch_file, *arguments),
        capture_output=True,
        text=True,
        timeout=240,
        cwd=ROOT,
    )
    return run, run.stdout + run.stderr


@pytest.mark.parametrize("launch_file", LAUNCH_FILES)
def test_a_bad_checkpoint_is_reported_and_ends_the_launch_non_zero(
    ros2_tools: Path, tmp_path: Path, launch_file: str
) -> None:
    checkpoint = tmp_path / "not_a_checkpoint.pt"
    checkpoint.write_bytes(b"these bytes are no torch checkpoint")
    run, output = launch_to_the_end(
        ros2_tools, launch_file, "namespace:=endoscope", f"checkpoint:={checkpoint}"
    )
    assert run.returncode != 0, output
    assert f"tracker_node: error: {checkpoint}" in output  # the node names the bad input
    assert "remote_tracker (tracker_node) exited with code 1" in output  # the launch reports it


@pytest.mark.parametrize("launch_file", LAUNCH_FILES)
def test_a_node_that_cannot_start_is_respawned_a_bounded_number_of_times(
    ros2_tools: Path, tmp_path: Path, launch_file: str
) -> None:
    missing = tmp_path / "no_such_checkpoint.pt"
    run, output = launch_to_the_end(
        ros2_tools,
        launch_file,
        f"checkpoint:={missing}",
        "respawn:=true",
        "respawn_delay:=0.1",
        "respawn_max_retries:=2",
    )
    assert run.returncode != 0, output
    assert output.count(f"tracker_node: error: {missing}") == 3, output  # the first start and 2
    assert "remote_tracker (tracker_node) exited with code 1 after 2 respawn(s)" in output
