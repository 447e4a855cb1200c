"""The demo's real-time figures (remote_ros.demo_timing): the header stamp read from raw CDR,
keyframes and drops, latency quantiles, and the watch receiving real messages in-process."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message

from msg_bridge.image import rgb_to_image
from msg_bridge.pose import matrix_to_pose_stamped
from msg_bridge.types import rclpy_types
from remote_ros.demo_timing import StreamWatch, header_stamp_ns, summarise


def test_the_header_stamp_is_read_from_a_serialised_image() -> None:
    types = rclpy_types()
    stamp = 1_700_000_123_456_789_012
    msg = rgb_to_image(np.zeros((16, 16, 3), np.uint8), stamp, "cam", types)
    assert header_stamp_ns(serialize_message(msg)) == stamp
    with pytest.raises(ValueError, match="holds no header stamp"):
        header_stamp_ns(b"\x00\x01\x00\x00")


def test_keyframes_drops_and_latency_from_receipt_times() -> None:
    period = 33_000_000
    images = {1_000 + i * period: 10.0 + i / 30 for i in range(9)}  # 9 images, stride 4: 3 keys
    stamps = sorted(images)
    poses = {stamps[0]: images[stamps[0]] + 0.1, stamps[4]: images[stamps[4]] + 0.3}
    timing = summarise(images, poses, 4)
    assert (timing.images, timing.keyframes, timing.poses, timing.dropped) == (9, 3, 2, 1)
    assert timing.dropped_fraction == pytest.approx(1 / 3)
    assert timing.latency_ms_median == pytest.approx(200.0)
    assert timing.latency_ms_p90 == pytest.approx(280.0)
    assert "1 keyframes dropped (33.3%)" in timing.describe()
    poses[99] = 50.0  # a stamp that is no image's is not a pose of the stream
    assert summarise(images, poses, 4).poses == 2
    empty = summarise(images, {}, 4)
    assert empty.latency_ms_median is None and "no pose" in empty.describe()
    with pytest.raises(ValueError, match="frame_stride"):
        summarise(images, poses, 0)


@pytest.mark.slow  # in-process DDS discovery: ~5 s on a loaded machine; the two above are fast
def test_the_watch_times_images_and_poses_it_receives() -> None:
    types = rclpy_types()
    watch = StreamWatch("/demo_test/image", "/demo_test/pose")
    watch.start()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("demo_timing_test", context=context)
    try:
        images = node.create_publisher(types.Image, "/demo_test/image", 10)
        poses = node.create_publisher(types.PoseStamped, "/demo_test/pose", 10)
        deadline = time.monotonic() + 20.0
        while images.get_subscription_count() < 1 or poses.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the watch did not subscribe"
            time.sleep(0.05)
        stamp = 5_000_000_123
        rgb = np.full((16, 16, 3), 7, np.uint8)
        while stamp not in watch.image_times or stamp not in watch.pose_times:
            assert time.monotonic() < deadline, "the watch received nothing"
            images.publish(rgb_to_image(rgb, stamp, "cam", types))
            poses.publish(matrix_to_pose_stamped(np.eye(4), stamp, "world", types))
            time.sleep(0.1)
        assert set(watch.image_times) == {stamp} == set(watch.pose_times)
    finally:
        node.destroy_node()
        context.try_shutdown()
        watch.stop()
