"""End to end over real DDS: bag_player -> tracker_node -> pose_recorder, three processes.

A simulated sequence is converted to a bag; the node tracks it as the player publishes it; the
recorder writes the node's poses to a bag, read back with the independent mcap reader. The poses
equal `remote evaluate`'s on the same bag (same frames, 1e-6), with the image stamps.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap_ros2.reader import read_ros2_messages

from msg_bridge.bag import read_sequence
from remote_core.geometry import pose_to_vec
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_core.tum import read_tum
from remote_ros.testing.ros_util import finish, start, stop

pytestmark = [pytest.mark.slow, pytest.mark.e2e]

POSE_TOPIC = "/remote_tracker/pose"


def pose_fields(pose) -> list[float]:
    """[tx, ty, tz, qw, qx, qy, qz] of a geometry_msgs/Pose."""
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.w, q.x, q.y, q.z]


def run(*command: str) -> None:
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_player_node_recorder_equal_remote_evaluate(tmp_path: Path) -> None:
    torch.manual_seed(0)
    checkpoint = tmp_path / "tiny.pt"
    save_checkpoint(checkpoint, build_model(get_config("remote", input_size=(64, 64))), {})
    run("remote", "simulate", "--out", str(tmp_path / "sim"), "--frames", "33", "--size", "96",
        "96", "--seed", "3", "--quiet")  # fmt: skip
    bag = tmp_path / "bag"
    run("remote", "convert", "--format", "simcol", str(tmp_path / "sim"), str(bag), "--quiet")
    seq = read_sequence(bag)
    x, y, z, qw, qx, qy, qz = pose_to_vec(seq.poses[0])

    node = start(
        "tracker_node", "--ros-args", "-r", "image:=/camera/image_raw",
        "-p", f"checkpoint:={checkpoint}", "-p", "torch_threads:=1", "-p", "backend:=torch",
        "-p", f"initial_pose:=[{x}, {y}, {z}, {qx}, {qy}, {qz}, {qw}]",
    )  # fmt: skip
    recorded = tmp_path / "recorded"
    recorder = start(
        "pose_recorder",
        "-o",
        str(recorded),
        "--topics",
        f"{POSE_TOPIC}=geometry_msgs/msg/PoseStamped",
    )
    try:
        # A quarter of real time leaves the node ~0.5 s per keyframe: no keyframe is dropped.
        player = start(
            "bag_player", str(bag), "--topics", "/camera/image_raw", "--rate", "0.25",
            "--wait-for-subscribers", "1", "--wait-timeout", "120", "--delay", "1.0",
        )  # fmt: skip
        code, output = finish(player, 240.0)
        assert code == 0, output
        time.sleep(2.0)
    finally:
        recorder_code, recorder_output = stop(recorder, signal.SIGINT)
        node_code, node_output = stop(node, signal.SIGINT)
    assert recorder_code == 0, recorder_output
    assert node_code == 0 and "Traceback" not in node_output, node_output

    (mcap_file,) = recorded.glob("*.mcap")
    messages = [m.ros_msg for m in read_ros2_messages(str(mcap_file), topics=[POSE_TOPIC])]
    got_stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in messages])
    got = np.array([pose_fields(m.pose) for m in messages])

    evaluated = tmp_path / "evaluate"
    run("remote", "evaluate", str(bag), "--checkpoint", str(checkpoint), "--out", str(evaluated),
        "--no-bag", "--backend", "torch")  # fmt: skip
    want_stamps, want_poses = read_tum(evaluated / "estimate.tum")
    assert len(want_stamps) == 9  # frames 0, 4, ..., 32
    np.testing.assert_array_equal(got_stamps, want_stamps)
    assert set(got_stamps.tolist()) <= set(seq.stamps_ns.tolist())
    want = pose_to_vec(want_poses)
    got[:, 3:] *= np.sign(got[:, 3:4])  # the same rotation either quaternion sign
    np.testing.assert_allclose(got, want, atol=1e-6)
