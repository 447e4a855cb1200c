"""tracker_node over real DDS: the node runs in its own process, started as `ros2 run` does.

The frames come from this test process (an in-test rclpy node) or from
remote_ros/testing/frame_publisher.py processes; a tiny randomly initialised REMOTE checkpoint
(64x64) keeps inference fast, and an offline Tracker on the same checkpoint gives the poses the
node must publish.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from msg_bridge.image import rgb_to_compressed, rgb_to_image
from msg_bridge.pose import matrix_to_pose_stamped, pose_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.geometry import make_pose, quat_to_rot
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.ros_util import (
    Collector,
    diagnostic_values,
    executable,
    finish,
    ros_node,
    spin_until,
    start,
    stop,
)

TOPIC = "/camera/image_raw"
PUBLISHER = "remote_ros.testing.frame_publisher"  # run as python -m
NODE = "/remote_tracker"
PERIOD = 50_000_000  # stamps at 20 Hz
START = 2_000_000_000
FRAME_H, FRAME_W = 72, 96
START_TIMEOUT_S = 90.0
TYPES = rclpy_types()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A randomly initialised REMOTE net at 64x64, saved as a checkpoint (fp16 weights)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, build_model(get_config("remote", input_size=(64, 64))), {}, half=True)
    return path


def start_node(checkpoint: Path, *params: str) -> object:
    """tracker_node on `image:=TOPIC` with one torch thread on torch (no int8 build), one pair
    at a time unless ``pair_workers`` is given, and extra ``name:=value`` params."""
    args = ["--ros-args", "-r", f"image:={TOPIC}", "-p", f"checkpoint:={checkpoint}"]
    args += ["-p", "torch_threads:=1", "-p", "backend:=torch"]
    if not any(param.startswith("pair_workers:=") for param in params):
        args += ["-p", "pair_workers:=1"]
    for param in params:
        args += ["-p", param]
    return start("tracker_node", *args)


@pytest.fixture
def node_process(request: pytest.FixtureRequest) -> Iterator[list]:
    """Processes the test starts; any still running at the end are stopped (and reported)."""
    processes: list = []
    yield processes
    for proc in processes:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def offline_poses(checkpoint: Path, frames: list[tuple[np.ndarray, int]], **options) -> list:
    """What an offline Tracker on the same checkpoint publishes: (stamp, pose) of estimates."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tracker = load_tracker(checkpoint, **options).tracker
        return [(a.stamp_ns, a.pose) for a in tracker.run(frames) if a.is_estimate]
    finally:
        torch.set_num_threads(threads)


def sliding_frames(indices: range) -> list[tuple[np.ndarray, int]]:
    return [(synthetic_frame(i, FRAME_H, FRAME_W), START + i * PERIOD) for i in indices]


def publish(executor, publisher, frames, interval_s: float = 0.03) -> None:
    """Publish frames ``interval_s`` apart (wall time), spinning the test node meanwhile."""
    for rgb, stamp in frames:
        publisher.publish(rgb_to_image(rgb, stamp, "camera_optical", TYPES))
        spin_until(executor, lambda: False, interval_s)


def publish_in_step(executor, publisher, frames, poses: Collector, keyframes: set[int]) -> None:
    """Publish frames, waiting after each keyframe (by stamp) until its pose is out, so a slow
    or busy machine never makes the node drop a keyframe (between-keyframe frames may drop)."""
    for rgb, stamp in frames:
        publisher.publish(rgb_to_image(rgb, stamp, "camera_optical", TYPES))
        if stamp in keyframes:
            published = lambda stamp=stamp: any(  # noqa: E731
                stamp_to_ns(m.header.stamp) == stamp for m in poses.messages
            )
            assert spin_until(executor, published, 30.0), f"no pose for stamp {stamp}"
        else:
            spin_until(executor, lambda: False, 0.01)


def test_executable_resolves_through_the_ament_index() -> None:
    prefix = Path(get_package_prefix("remote_ros"))
    assert str(prefix) in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)
    exe = Path(executable("tracker_node"))
    assert exe == prefix / "lib" / "remote_ros" / "tracker_node"
    assert os.access(exe, os.X_OK)


@pytest.mark.e2e
@pytest.mark.slow  # in-process sibling: test_tracker_node_in_process.py
@pytest.mark.parametrize("pair_workers", [1, 2])
def test_poses_path_odom_reset_and_initial_pose(
    checkpoint: Path, node_process: list, pair_workers: int
) -> None:
    """Also with the pairs-in-flight code path (pair_workers 2): the same poses, the reset and
    initial pose between them. This test waits for each keyframe's pose, so its pairs do not
    overlap; test_two_pairs_overlap_over_dds sends without waiting."""
    start_pose = make_pose(quat_to_rot([0.9, 0.2, -0.1, 0.3]), [0.5, -0.25, 1.0])
    x, y, z = start_pose[:3, 3]
    qw, qx, qy, qz = [0.9, 0.2, -0.1, 0.3] / np.linalg.norm([0.9, 0.2, -0.1, 0.3])
    proc = start_node(
        checkpoint,
        "frame_stride:=2",
        "path_max_size:=3",
        "qos:=reliable",
        "world_frame:=world",
        "fusion:=false",  # the parameters' random-walk covariance (the fused one: test_fusion*)
        "position_variance_per_pair:=0.001",
        "diagnostics_period:=0.5",
        f"initial_pose:=[{x}, {y}, {z}, {qx}, {qy}, {qz}, {qw}]",
        f"pair_workers:={pair_workers}",
    )
    node_process.append(proc)
    frames = sliding_frames(range(9))
    expected = offline_poses(
        checkpoint, frames, frame_stride=2, initial_pose=start_pose, fusion=False
    )
    assert len(expected) == 5

    with ros_node("node_test") as (node, executor):
        image_pub = node.create_publisher(
            Image, TOPIC, QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        )
        poses = Collector(node, PoseStamped, f"{NODE}/pose")
        paths = Collector(node, PathMsg, f"{NODE}/path")
        odoms = Collector(node, Odometry, f"{NODE}/odom")
        diagnostics = Collector(node, DiagnosticArray, "/diagnostics")
        reset = node.create_client(Trigger, f"{NODE}/reset")
        initial_pub = node.create_publisher(PoseStamped, f"{NODE}/initial_pose", 10)
        ready = spin_until(
            executor,
            lambda: image_pub.get_subscription_count() > 0 and poses.matched() and odoms.matched(),
            START_TIMEOUT_S,
        )
        assert ready, f"node did not come up: {stop(proc)[1]}"

        bad = rgb_to_image(frames[0][0], START - 10 * PERIOD, "camera_optical", TYPES)
        bad.encoding = "yuv422_weird"
        short = rgb_to_image(frames[0][0], START - 5 * PERIOD, "camera_optical", TYPES)
        short.data = short.data[:100]
        image_pub.publish(bad)
        image_pub.publish(short)
        publish_in_step(executor, image_pub, frames, poses, {stamp for stamp, _ in expected})

        got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in poses.messages]
        assert [s for s, _ in got] == [s for s, _ in expected]
        for (_, pose), (_, want) in zip(got, expected, strict=True):
            np.testing.assert_allclose(pose, want, atol=1e-6)
        assert {m.header.frame_id for m in poses.messages} == {"world"}

        assert spin_until(executor, lambda: len(paths.messages) >= 5, 5.0)
        assert [len(p.poses) for p in paths.messages] == [1, 2, 3, 3, 3]
        last_path = paths.messages[-1]
        assert [stamp_to_ns(p.header.stamp) for p in last_path.poses] == [
            s for s, _ in expected[-3:]
        ]
        assert stamp_to_ns(last_path.header.stamp) == expected[-1][0]

        assert spin_until(executor, lambda: len(odoms.messages) >= 5, 5.0)
        odom = odoms.messages[-1]
        assert (odom.header.frame_id, odom.child_frame_id) == ("world", "camera_optical")
        assert stamp_to_ns(odom.header.stamp) == expected[-1][0]
        covariance = np.asarray(odom.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(np.diag(covariance)[:3], 1e-8 + 4 * 0.001)  # floor + 4 pairs

        def counters() -> dict[str, str]:
            return diagnostic_values(diagnostics.messages[-1]) if diagnostics.messages else {}

        assert spin_until(executor, lambda: counters().get("published") == "5", 5.0), counters()
        values = counters()
        assert values["received"] == "11" and values["bad"] == "2", values
        assert values["bad_UnsupportedEncodingError"] == "1"
        assert values["bad_TruncatedImageError"] == "1"
        assert int(values["processed"]) == 11 - 2 - int(values["dropped"])
        assert int(values["processed"]) == sum(
            int(values[k]) for k in ("skipped", "published", "lost", "reanchored", "out_of_order")
        )
        assert values["subscription_reliability"] == "reliable"

        # ~/reset: time may start over; the first frame is at the initial pose again.
        assert reset.wait_for_service(timeout_sec=10.0)
        future = reset.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10.0)
        assert future.result().success
        poses.messages.clear()
        publish_in_step(executor, image_pub, frames[:3], poses, {frames[0][1], frames[2][1]})
        np.testing.assert_allclose(pose_to_matrix(poses.messages[0]), start_pose, atol=1e-9)
        np.testing.assert_allclose(pose_to_matrix(poses.messages[1]), expected[1][1], atol=1e-6)

        # ~/initial_pose refuses a pose in another frame (the track goes on), then restarts
        # from a pose in world_frame.
        elsewhere = make_pose(np.eye(3), [-7.0, 0.0, 0.0])
        initial_pub.publish(matrix_to_pose_stamped(elsewhere, 0, "odom", TYPES))
        spin_until(executor, lambda: False, 1.0)
        poses.messages.clear()
        publish_in_step(executor, image_pub, frames[3:5], poses, {frames[4][1]})
        np.testing.assert_allclose(pose_to_matrix(poses.messages[0]), expected[2][1], atol=1e-6)
        moved = make_pose(np.eye(3), [3.0, 2.0, 1.0])
        initial_pub.publish(matrix_to_pose_stamped(moved, 0, "world", TYPES))
        spin_until(executor, lambda: False, 1.0)
        poses.messages.clear()
        publish_in_step(executor, image_pub, frames[:1], poses, {frames[0][1]})
        np.testing.assert_allclose(pose_to_matrix(poses.messages[0]), moved, atol=1e-9)

    code, output = stop(proc, signal.SIGINT)
    assert code == 0, output
    assert "Traceback" not in output
    assert "ignored ~/initial_pose: its frame_id 'odom' is not world_frame 'world'" in output
    assert f"{pair_workers} pair(s) in flight" in output


@pytest.mark.e2e
@pytest.mark.slow
def test_two_pairs_overlap_over_dds(checkpoint: Path, node_process: list) -> None:
    """Review item 7: frames come one every 0.15 s (stride 2: a keyframe every 0.3 s) in
    bursts of two keyframe pairs, without waiting for a pose inside a burst, and each pair
    takes at least 0.36 s on its worker (the ``pair_delay`` test hook), so the second pair of
    a burst starts while the first runs; /diagnostics shows two pairs in flight at once, and
    the poses are still the offline tracker's (no frame_period: it is estimated from the
    stamps, 20 Hz). The
    deterministic in-process sibling (a head that blocks until the second pair starts) is in
    test_tracker_node_inproc.py."""
    proc = start_node(
        checkpoint, "frame_stride:=2", "qos:=reliable", "qos_depth:=50", "pair_workers:=2",
        "pair_delay:=0.36", "diagnostics_period:=0.5",
    )  # fmt: skip
    node_process.append(proc)
    frames = sliding_frames(range(13))
    expected = offline_poses(checkpoint, frames, frame_stride=2)
    with ros_node("overlap_test") as (node, executor):
        image_pub = node.create_publisher(
            Image, TOPIC, QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        )
        poses = Collector(node, PoseStamped, f"{NODE}/pose")
        diagnostics = Collector(node, DiagnosticArray, "/diagnostics")
        assert spin_until(
            executor,
            lambda: image_pub.get_subscription_count() > 0 and poses.matched(),
            START_TIMEOUT_S,
        ), stop(proc)[1]

        def values() -> dict[str, str]:
            return diagnostic_values(diagnostics.messages[-1]) if diagnostics.messages else {}

        # Two keyframe pairs per burst, then their poses: never a third pair in flight, so the
        # worker never waits and no keyframe drops, however slow the machine.
        for burst in (frames[:5], frames[5:9], frames[9:]):
            publish(executor, image_pub, burst, interval_s=0.15)
            count = len([s for s, _ in expected if s <= burst[-1][1]])
            assert spin_until(executor, lambda n=count: len(poses.messages) >= n, 30.0), values()
        # The last /diagnostics may predate the last frame: wait for one that counts it.
        assert spin_until(executor, lambda: values().get("received") == "13", 10.0), values()
    assert int(values()["pairs_in_flight_max"]) >= 2, values()
    # Frames between keyframes may drop while the worker is busy; the poses below show that no
    # keyframe did.
    assert values()["errors"] == "0", values()
    got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in poses.messages]
    assert [s for s, _ in got] == [s for s, _ in expected]
    for (_, pose), (_, want) in zip(got, expected, strict=True):
        np.testing.assert_allclose(pose, want, atol=1e-6)
    code, output = stop(proc, signal.SIGINT)
    assert code == 0 and "Traceback" not in output, output


@pytest.mark.e2e
@pytest.mark.slow  # in-process sibling: test_tracker_node_in_process.py
def test_a_slow_node_drops_frames_and_says_so(checkpoint: Path, node_process: list) -> None:
    delay_s = 0.25
    proc = start_node(
        checkpoint,
        "qos:=reliable",
        # A reader history that holds the whole burst: frames may only be dropped by the worker.
        "qos_depth:=50",
        "frame_stride:=4",
        "pairing_tolerance:=10.0",
        f"processing_delay:={delay_s}",
        "diagnostics_period:=0.5",
    )
    node_process.append(proc)
    frames = sliding_frames(range(40))
    with ros_node("slow_test") as (node, executor):
        image_pub = node.create_publisher(
            Image, TOPIC, QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        )
        poses = Collector(node, PoseStamped, f"{NODE}/pose")
        diagnostics = Collector(node, DiagnosticArray, "/diagnostics")
        assert spin_until(
            executor,
            lambda: image_pub.get_subscription_count() > 0 and poses.matched(),
            START_TIMEOUT_S,
        ), stop(proc)[1]
        publish(executor, image_pub, frames, interval_s=PERIOD * 1e-9)
        published_at = time.monotonic()
        spin_until(executor, lambda: False, 4 * delay_s + 1.0)
        settled = len(poses.messages)
        spin_until(executor, lambda: False, 1.5)
        assert len(poses.messages) == settled, "poses still coming: the node lags behind"
        assert time.monotonic() - published_at < 10.0

    values = diagnostic_values(diagnostics.messages[-1])
    received, dropped = int(values["received"]), int(values["dropped"])
    assert received == 40
    assert dropped >= 20, values
    assert int(values["processed"]) + dropped == received
    assert values["bad"] == "0" and values["errors"] == "0"
    assert int(values["published"]) == settled >= 3
    assert float(values["latency_ms_max"] or 0) < 3000 * (delay_s + 0.5)
    stamps = [stamp_to_ns(m.header.stamp) for m in poses.messages]
    assert stamps == sorted(stamps) and stamps[-1] >= frames[-8][1], "last poses are stale"
    warned = [
        m.status[0]
        for m in diagnostics.messages
        if m.status[0].level == DiagnosticStatus.WARN and "dropping" in m.status[0].message
    ]
    assert warned, [m.status[0].message for m in diagnostics.messages]
    code, output = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in output, output


@pytest.mark.e2e
@pytest.mark.slow
def test_full_hd_frames_arrive_from_reliable_and_best_effort_publishers(
    checkpoint: Path, node_process: list
) -> None:
    """1920x1080 rgb8 at 10 Hz from another process; the node's QoS follows each publisher."""
    proc = start_node(checkpoint, "diagnostics_period:=0.5", "qos_check_period:=0.5")
    node_process.append(proc)
    count = 20
    with ros_node("full_hd_test") as (node, executor):
        diagnostics = Collector(node, DiagnosticArray, "/diagnostics")
        assert spin_until(executor, diagnostics.matched, START_TIMEOUT_S), stop(proc)[1]
        received_before = 0
        for reliability in ("reliable", "best_effort"):
            publisher = [
                sys.executable, "-m", PUBLISHER, "--topic", TOPIC, "--width", "1920",
                "--height", "1080", "--count", str(count), "--rate", "10",
                "--reliability", reliability, "--start-ns", str(START + received_before * PERIOD),
                "--period-ns", str(PERIOD),
            ]  # fmt: skip
            pub = subprocess.Popen(
                publisher, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            node_process.append(pub)
            pub_code, pub_output = finish(pub, 90.0)
            assert pub_code == 0, pub_output

            def values() -> dict[str, str]:
                return diagnostic_values(diagnostics.messages[-1]) if diagnostics.messages else {}

            want = str(received_before + count)
            spin_until(executor, lambda want=want: values().get("received") == want, 5.0)
            assert values().get("received") == want, (reliability, values())
            assert values()["subscription_reliability"] == reliability
            received_before += count
    code, output = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in output, output


def _garbage(tmp: Path) -> Path:
    path = tmp / "garbage.pt"
    path.write_bytes(b"not a checkpoint")
    return path


@pytest.mark.parametrize(
    ("make_checkpoint", "params", "expect"),
    [
        (lambda tmp: tmp / "missing.pt", [], "missing.pt"),
        (_garbage, [], "garbage.pt"),
        (_garbage, ["frame_stride:=-1"], "frame_stride"),
    ],
    ids=["missing", "garbage", "bad-parameter"],
)
def test_start_up_errors_are_one_clear_line(tmp_path, make_checkpoint, params, expect) -> None:
    args = ["--ros-args", "-p", f"checkpoint:={make_checkpoint(tmp_path)}"]
    for param in params:
        args += ["-p", param]
    code, output = finish(start("tracker_node", *args), 90.0)
    assert code == 1, output
    assert "Traceback" not in output
    errors = [line for line in output.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and expect in errors[0], output


@pytest.mark.slow
@pytest.mark.e2e
def test_compressed_images_with_image_transport_compressed(
    checkpoint: Path, node_process: list
) -> None:
    proc = start_node(checkpoint, "image_transport:=compressed", "frame_stride:=2")
    node_process.append(proc)
    frames = sliding_frames(range(5))
    expected = offline_poses(checkpoint, frames, frame_stride=2)  # png is lossless
    with ros_node("compressed_test") as (node, executor):
        image_pub = node.create_publisher(
            CompressedImage, TOPIC, QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        )
        poses = Collector(node, PoseStamped, f"{NODE}/pose")
        assert spin_until(
            executor,
            lambda: image_pub.get_subscription_count() > 0 and poses.matched(),
            START_TIMEOUT_S,
        ), stop(proc)[1]
        spin_until(executor, lambda: False, 1.5)  # auto QoS: let it switch to reliable
        for rgb, stamp in frames:
            image_pub.publish(rgb_to_compressed(rgb, stamp, "camera_optical", TYPES, fmt="png"))
            if stamp in {s for s, _ in expected}:
                assert spin_until(
                    executor,
                    lambda stamp=stamp: any(
                        stamp_to_ns(m.header.stamp) == stamp for m in poses.messages
                    ),
                    30.0,
                )
    got = [pose_to_matrix(m) for m in poses.messages]
    np.testing.assert_allclose(np.stack(got), np.stack([p for _, p in expected]), atol=1e-6)
    code, output = stop(proc)
    assert code == 0 and "Traceback" not in output, output
