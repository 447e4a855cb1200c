"""The player or the tracker killed and restarted mid-bag: the other side carries on (issue 8).

bag_player plays a 15 s camera bag to tracker_node (separate processes, real DDS). The player is
SIGKILLed and started again from the bag's start: the node's time line goes back, it re-anchors
after the next frame confirms the jump (pose held) and keeps publishing. Then the node is
SIGKILLed and a new one started while the player plays on: the player carries on (a SIGINT at
the end stops it normally), and the new node starts from its initial pose and says so (log
line, diagnostics). Every wait is on a condition, with a deadline only a failure reaches; the
bag is long enough (60 s) that a node slow to start on a loaded machine still finds it playing.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped

from msg_bridge.bag import BagWriter
from msg_bridge.pose import pose_to_matrix
from msg_bridge.stamp import NS_PER_S, stamp_to_ns
from remote_core.geometry import make_pose
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.node_harness import (
    NodeLink,
    output_problems,
    start_tracker_node,
    tiny_checkpoint,
)
from remote_ros.testing.ros_util import finish, ros_node, start, stop

FRAMES = 1200
WAIT_S = 60.0  # for a condition; never reached unless the test fails
PERIOD = 50_000_000
BAG_START = 100 * NS_PER_S
INITIAL = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]
NODE_PARAMS = (
    "frame_stride:=2",
    "diagnostics_period:=0.2",
    "initial_pose:=[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]",
)


def camera_bag(path: Path) -> Path:
    with BagWriter(path) as bag:
        for i in range(FRAMES):
            stamp = BAG_START + i * PERIOD
            bag.write_frame(stamp, synthetic_frame(i, 72, 96))
            bag.write_pose(stamp, np.eye(4))
    return path


def player(bag: Path):
    return start(
        "bag_player",
        str(bag),
        "--topics",
        "/camera/image_raw",
        "--wait-for-subscribers",
        "1",
        "--wait-timeout",
        "60",
    )


@pytest.mark.slow
@pytest.mark.e2e
def test_player_and_tracker_killed_and_restarted_mid_bag(tmp_path: Path) -> None:
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt")
    bag = camera_bag(tmp_path / "bag")
    initial = make_pose(np.eye(3), INITIAL[:3])
    processes = []
    try:
        with ros_node("restart_test") as (node, executor):
            link = NodeLink(node, executor)
            first_node = start_tracker_node(checkpoint, *NODE_PARAMS)
            processes.append(first_node)
            assert link.wait_ready(), stop(first_node)[1]

            def stamps() -> list[int]:
                return [stamp_to_ns(m.header.stamp) for m in link.poses.messages]

            def accounted() -> bool:
                values = link.values()
                parts = ("bad", "dropped", "processed", "errors")
                return bool(values) and int(values["received"]) == sum(
                    int(values[k]) for k in parts
                )

            first_player = player(bag)
            processes.append(first_player)
            # 3 s of the bag (30 poses at stride 2), so the restart is a jump back of > 1 s.
            assert link.wait_for(lambda: len(stamps()) >= 30, WAIT_S), finish(first_player)[1]
            first_player.kill()
            finish(first_player)
            # Every frame the node received is accounted for (no backlog left), then the
            # poses in flight are in.
            assert link.wait_for(accounted, WAIT_S), str(link.values())
            assert link.wait_quiet(), "poses kept coming after the player was killed"
            before_restart, poses_before_restart = stamps()[-1], len(stamps())
            moved = pose_to_matrix(link.poses.messages[-1])
            assert not np.allclose(moved, initial)

            # The player again from the bag's start: time goes back; the node carries on.
            second_player = player(bag)
            processes.append(second_player)
            replayed = lambda: stamps()[poses_before_restart:]  # noqa: E731
            assert link.wait_for(lambda: sum(s < before_restart for s in replayed()) >= 5, WAIT_S)
            assert link.wait_for(lambda: link.count("reanchored_time_jump") == 1, WAIT_S), str(
                link.values()
            )
            resumed = link.poses.messages[poses_before_restart]
            assert stamp_to_ns(resumed.header.stamp) < before_restart
            held_step = np.linalg.norm(pose_to_matrix(resumed)[:3, 3] - moved[:3, 3])
            assert held_step < 0.05, "the restarted bag did not continue from the held pose"
            assert first_node.poll() is None

            # The tracker killed and started again; the player plays on.
            first_node.kill()
            finish(first_node)
            assert link.wait_quiet(), "poses kept coming after the node was killed"
            poses_of_first_node = len(link.poses.messages)
            paths_of_first_node = len(link.paths.messages)
            link.diagnostics.messages.clear()
            second_started = time.monotonic()
            second_node = start_tracker_node(checkpoint, *NODE_PARAMS)
            processes.append(second_node)
            assert link.wait_for(
                lambda: len(link.poses.messages) >= poses_of_first_node + 5, 2 * WAIT_S
            ), stop(second_node)[1]
            assert link.wait_for(lambda: link.values().get("trajectory_start_ns"), WAIT_S)
            restart_stamp = int(link.values()["trajectory_start_ns"])
            # The new node's first poses can go out before this test's subscription has
            # discovered its publisher (the player never stops); its path, published with each
            # pose, still starts at the trajectory's first pose.
            assert all(
                stamp_to_ns(m.header.stamp) >= restart_stamp
                for m in link.poses.messages[poses_of_first_node:]
            )

            def first_path_pose() -> PoseStamped | None:
                for path in link.paths.messages[paths_of_first_node:]:
                    if path.poses and stamp_to_ns(path.poses[0].header.stamp) == restart_stamp:
                        return path.poses[0]
                return None

            assert link.wait_for(lambda: first_path_pose() is not None, WAIT_S)
            start_pose = first_path_pose()
            assert start_pose is not None
            np.testing.assert_allclose(pose_to_matrix(start_pose), initial, atol=1e-9)
            values = link.values()
            # A new process: up no longer than since this test started it.
            assert float(values["uptime_s"]) <= time.monotonic() - second_started
            assert values["resets"] == "0"
            assert values["initial_pose"].startswith("[0.1000 0.2000 0.3000 m")

            assert second_player.poll() is None, "the bag ended before the new node was checked"
            code, player_log = stop(second_player, signal.SIGINT)
            assert code == 0, player_log
            assert "sent" in player_log and "Traceback" not in player_log
            checked, problems = output_problems(link)
            assert problems == [] and checked > 0
            code, log = stop(second_node, signal.SIGINT)
    finally:
        for proc in processes:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert code == 0 and "Traceback" not in log, log
    assert "starting from the initial pose [0.1000 0.2000 0.3000 m" in log
    assert re.search(rf"first frame \(stamp {restart_stamp} ns\) is at the initial pose", log)
