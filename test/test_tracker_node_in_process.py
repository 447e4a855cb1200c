"""The fast siblings of test_tracker_node.py's DDS runs (slow there): the same node logic with
`TrackerNode` in the test process (`node_in_process.py`), no second process, no wall-clock
bounds. Poses must equal those of an offline Tracker on the same checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from node_in_process import tracker_node_in_process
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage
from std_srvs.srv import Trigger

from msg_bridge.image import rgb_to_compressed, rgb_to_image
from msg_bridge.pose import matrix_to_pose_stamped, pose_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.geometry import make_pose, quat_to_rot
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.node_harness import NODE, NodeLink

PERIOD = 50_000_000  # stamps at 20 Hz
START = 2_000_000_000
FRAME_H, FRAME_W = 72, 96
TYPES = rclpy_types()
COMPRESSED_TOPIC = "/camera/image_png"
WAIT_S = 60.0  # for a condition; never reached unless the test fails


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint_file: Path) -> Path:
    return tiny_checkpoint_file


def _frames(count: int) -> list[tuple[np.ndarray, int]]:
    return [(synthetic_frame(i, FRAME_H, FRAME_W), START + i * PERIOD) for i in range(count)]


def _offline(checkpoint: Path, frames, **options) -> list[tuple[int, np.ndarray]]:
    tracker = load_tracker(checkpoint, **options).tracker
    answers = [tracker.push(rgb, stamp) for rgb, stamp in frames]
    return [(a.stamp_ns, a.pose) for a in answers if a is not None and a.is_estimate]


def _publish_in_step(link: NodeLink, frames, keyframes: set[int]) -> None:
    """Publish each frame; after a keyframe wait for its pose, so that none is dropped."""
    for rgb, stamp in frames:
        link.publish(rgb_to_image(rgb, stamp, "camera_optical", TYPES))
        if stamp in keyframes:
            out = lambda stamp=stamp: any(  # noqa: E731
                stamp_to_ns(m.header.stamp) == stamp for m in link.poses.messages
            )
            assert link.wait_for(out, WAIT_S), f"no pose for stamp {stamp}"


def test_poses_path_odom_counters_reset_and_initial_pose(checkpoint: Path) -> None:
    quat = [0.9, 0.2, -0.1, 0.3]
    start_pose = make_pose(quat_to_rot(quat), [0.5, -0.25, 1.0])
    (x, y, z), (qw, qx, qy, qz) = start_pose[:3, 3], np.asarray(quat) / np.linalg.norm(quat)
    frames = _frames(9)
    expected = _offline(checkpoint, frames, frame_stride=2, initial_pose=start_pose, fusion=False)
    assert len(expected) == 5
    # fusion off: the parameters' random-walk covariance (the fused one: test_fusion_outputs.py)
    params = ("fusion:=false", "frame_stride:=2", "path_max_size:=3", "world_frame:=world",
              "position_variance_per_pair:=0.001", "diagnostics_period:=0.2",
              f"initial_pose:=[{x}, {y}, {z}, {qx}, {qy}, {qz}, {qw}]")  # fmt: skip
    with tracker_node_in_process(checkpoint, *params) as (_node, link):
        assert link.wait_ready(WAIT_S)
        bad = rgb_to_image(frames[0][0], START - 10 * PERIOD, "camera_optical", TYPES)
        bad.encoding = "yuv422_weird"
        short = rgb_to_image(frames[0][0], START - 5 * PERIOD, "camera_optical", TYPES)
        short.data = short.data[:100]
        for msg in (bad, short):
            link.publish(msg)
        _publish_in_step(link, frames, {stamp for stamp, _ in expected})
        got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in link.poses.messages]
        assert [s for s, _ in got] == [s for s, _ in expected]
        for (_, pose), (_, want) in zip(got, expected, strict=True):
            np.testing.assert_allclose(pose, want, atol=1e-6)
        assert {m.header.frame_id for m in link.poses.messages} == {"world"}

        assert link.wait_for(lambda: len(link.paths.messages) >= 5, WAIT_S)
        assert [len(p.poses) for p in link.paths.messages] == [1, 2, 3, 3, 3]
        assert [stamp_to_ns(p.header.stamp) for p in link.paths.messages[-1].poses] == [
            s for s, _ in expected[-3:]
        ]
        assert link.wait_for(lambda: len(link.odoms.messages) >= 5, WAIT_S)
        odom = link.odoms.messages[-1]
        assert (odom.header.frame_id, odom.child_frame_id) == ("world", "camera_optical")
        covariance = np.asarray(odom.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(np.diag(covariance)[:3], 1e-8 + 4 * 0.001)  # floor + 4 pairs

        assert link.wait_settled(WAIT_S), link.values()
        assert link.wait_for(lambda: link.values().get("published") == "5", WAIT_S)
        values = link.values()
        assert (values["received"], values["bad"]) == ("11", "2"), values
        assert values["bad_UnsupportedEncodingError"] == values["bad_TruncatedImageError"] == "1"
        assert int(values["processed"]) == sum(
            int(values[k]) for k in ("skipped", "published", "lost", "reanchored", "out_of_order")
        )

        # ~/reset: the first frame after it is at the initial pose again.
        test_node = link.executor.get_nodes()[1]
        client = test_node.create_client(Trigger, f"{NODE}/reset")
        assert client.wait_for_service(timeout_sec=WAIT_S)
        future = client.call_async(Trigger.Request())
        assert link.wait_for(future.done, WAIT_S) and future.result().success
        link.poses.messages.clear()
        _publish_in_step(link, frames[:3], {frames[0][1], frames[2][1]})
        np.testing.assert_allclose(pose_to_matrix(link.poses.messages[0]), start_pose, atol=1e-9)
        np.testing.assert_allclose(
            pose_to_matrix(link.poses.messages[1]), expected[1][1], atol=1e-6
        )

        # ~/initial_pose in another frame is refused; one in world_frame restarts the track
        # there: frames go on until a pose comes out at it, and none was ever at the refused one.
        initial = test_node.create_publisher(PoseStamped, f"{NODE}/initial_pose", 10)
        assert link.wait_for(lambda: initial.get_subscription_count() > 0, WAIT_S)
        elsewhere = make_pose(np.eye(3), [-7.0, 0.0, 0.0])
        moved = make_pose(np.eye(3), [3.0, 2.0, 1.0])
        initial.publish(matrix_to_pose_stamped(elsewhere, 0, "odom", TYPES))
        initial.publish(matrix_to_pose_stamped(moved, 0, "world", TYPES))
        link.poses.messages.clear()

        def at(pose: np.ndarray) -> bool:
            return any(np.allclose(pose_to_matrix(m), pose, atol=1e-9) for m in link.poses.messages)

        for index in range(3, 40):
            stamp = START + index * PERIOD
            link.publish(rgb_to_image(synthetic_frame(index, FRAME_H, FRAME_W), stamp,
                                      "camera_optical", TYPES))  # fmt: skip
            assert link.wait_settled(WAIT_S), link.values()  # the node has taken the frame
            if link.wait_for(lambda: at(moved), 0.0):
                break
        assert at(moved) and not at(elsewhere), [pose_to_matrix(m) for m in link.poses.messages]


def test_a_slow_node_drops_frames_keeps_the_newest_and_says_so(checkpoint: Path) -> None:
    frames = _frames(40)
    params = ("qos_depth:=50", "frame_stride:=4", "pairing_tolerance:=10.0",
              "processing_delay:=0.25", "diagnostics_period:=0.2")  # fmt: skip
    with tracker_node_in_process(checkpoint, *params, pair_workers=1) as (_node, link):
        assert link.wait_ready(WAIT_S)
        # A camera 8x faster than the node: 8 frames at once, then wait until the node has
        # taken one more (processed counts up) before the next 8.
        for chunk in range(0, len(frames), 8):
            for rgb, stamp in frames[chunk : chunk + 8]:
                link.publish(rgb_to_image(rgb, stamp, "camera_optical", TYPES))
            taken = chunk // 8 + 1
            assert link.wait_for(lambda taken=taken: link.count("processed") >= taken, WAIT_S)
        assert link.wait_settled(WAIT_S), link.values()
        assert link.wait_for(lambda: link.count("published") == len(link.poses.messages), WAIT_S)
        values = link.values()
    received, dropped = int(values["received"]), int(values["dropped"])
    assert received == 40 and dropped >= 20, values
    assert int(values["processed"]) + dropped == received
    assert values["bad"] == "0" and values["errors"] == "0"
    stamps = [stamp_to_ns(m.header.stamp) for m in link.poses.messages]
    assert stamps == sorted(stamps) and stamps[-1] >= frames[-8][1], "the last poses are stale"
    warned = [
        m.status[0].message
        for m in link.diagnostics.messages
        if m.status[0].level == DiagnosticStatus.WARN and "dropping" in m.status[0].message
    ]
    assert warned, [m.status[0].message for m in link.diagnostics.messages]


def test_compressed_images_with_image_transport_compressed(checkpoint: Path) -> None:
    frames = _frames(5)
    expected = _offline(checkpoint, frames, frame_stride=2)  # png is lossless
    with tracker_node_in_process(
        checkpoint,
        "image_transport:=compressed",
        "frame_stride:=2",
        pair_workers=1,
        image_topic=COMPRESSED_TOPIC,
    ) as (_node, link):
        test_node = link.executor.get_nodes()[1]
        images = test_node.create_publisher(
            CompressedImage,
            COMPRESSED_TOPIC,
            QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
        )
        assert link.wait_for(lambda: images.get_subscription_count() > 0, WAIT_S)
        for rgb, stamp in frames:
            images.publish(rgb_to_compressed(rgb, stamp, "camera_optical", TYPES, fmt="png"))
            if stamp in {s for s, _ in expected}:
                out = lambda stamp=stamp: any(  # noqa: E731
                    stamp_to_ns(m.header.stamp) == stamp for m in link.poses.messages
                )
                assert link.wait_for(out, WAIT_S), f"no pose for stamp {stamp}"
    got = [pose_to_matrix(m) for m in link.poses.messages]
    np.testing.assert_allclose(np.stack(got), np.stack([p for _, p in expected]), atol=1e-6)


def test_a_diagnostics_tick_after_the_context_shut_down_is_no_error(checkpoint: Path) -> None:
    """The shutdown race of a SIGINT: the context goes first, a queued timer tick still runs
    (it used to raise "publisher's context is invalid" out of spin: exit 1 and a traceback)."""
    with tracker_node_in_process(checkpoint) as (node, _link):
        node._publish_diagnostics()  # the live context: publishes
        node.context.shutdown()
        node._publish_diagnostics()
