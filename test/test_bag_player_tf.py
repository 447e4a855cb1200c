"""bag_player replays a user's /tf and /tf_static (tf2_msgs from `make setup`).

The bag records no QoS offers (as converted ROS 1 bags do), so the player must make /tf_static
latched on its own: a subscriber that joins after the static message went out still gets it,
and with --start-offset the static message recorded before the offset is not skipped. Checked
with the player as its own process over real DDS (slow set) and with `BagPlayer` playing in a
thread of the test process (the default set's sibling).
"""

from __future__ import annotations

import threading
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from msg_bridge.bag import open_bag
from msg_bridge.pose import matrix_to_transform_stamped, transform_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rosbags_types
from remote_core.geometry import make_pose, quat_to_rot
from remote_ros import bag_player
from remote_ros.testing.ros_util import (
    JAZZY,
    Collector,
    finish,
    ros_node,
    spin_until,
    start,
    write_bag,
)

TF = "tf2_msgs/msg/TFMessage"
S = 1_000_000_000
BAG_START_NS = 1_700_000_000 * S
TYPES = rosbags_types()
EXTRINSIC = make_pose(quat_to_rot([0.9, 0.1, 0.3, -0.2]), [0.01, 0.02, 0.15])
LATCHED = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def tf_message(transforms: list) -> object:
    return JAZZY.types[TF](transforms=transforms)


def tool_pose(t_s: float) -> np.ndarray:
    return make_pose(np.eye(3), [t_s, 0.0, 0.5])


MOVES = [0.0, 0.6, 1.0, 2.5]
"""Seconds after the bag's start of the /tf messages (the /tf_static one is at 0)."""


def tf_bag(path: Path) -> Path:
    """A bag without QoS offers: /tf_static (tool0 -> camera_optical) at its start and /tf
    (world -> tool0) at MOVES."""
    static = tf_message(
        [matrix_to_transform_stamped(EXTRINSIC, BAG_START_NS, "tool0", "camera_optical", TYPES)]
    )
    messages = [("/tf_static", TF, BAG_START_NS, static)]
    for t_s in MOVES:
        stamp = BAG_START_NS + round(t_s * S)
        transform = matrix_to_transform_stamped(tool_pose(t_s), stamp, "world", "tool0", TYPES)
        messages.append(("/tf", TF, stamp, tf_message([transform])))
    return write_bag(path, sorted(messages, key=lambda m: m[2]))


def check_replayed(static_messages: list, dynamic_messages: list) -> None:
    """The late /tf_static subscriber got the extrinsic; /tf got the moves after 0.5 s."""
    (extrinsic,) = static_messages[0].transforms
    assert (extrinsic.header.frame_id, extrinsic.child_frame_id) == ("tool0", "camera_optical")
    np.testing.assert_allclose(transform_to_matrix(extrinsic), EXTRINSIC, atol=1e-12)
    played = [t for m in dynamic_messages for t in m.transforms]
    assert [stamp_to_ns(t.header.stamp) for t in played] == [
        BAG_START_NS + round(t_s * S) for t_s in MOVES[1:]
    ]
    for transform, t_s in zip(played, MOVES[1:], strict=True):
        assert (transform.header.frame_id, transform.child_frame_id) == ("world", "tool0")
        np.testing.assert_allclose(transform_to_matrix(transform), tool_pose(t_s), atol=1e-12)


@pytest.mark.slow  # a player process over DDS; in the default set: test_..._in_process below
@pytest.mark.e2e
def test_tf_and_latched_tf_static_are_replayed(tmp_path: Path) -> None:
    bag = tf_bag(tmp_path / "tf_bag")
    with ros_node("tf_replay_test") as (node, executor):
        dynamic = Collector(node, TFMessage, "/tf", 50)
        player = start(
            "bag_player", str(bag), "--start-offset", "0.5",
            "--wait-for-subscribers", "1", "--wait-topics", "/tf", "--wait-timeout", "60",
        )  # fmt: skip
        assert spin_until(executor, lambda: len(dynamic.messages) >= 1, 60.0), finish(player)[1]
        # Joins after the static message went out (at the start of the pass).
        late = Collector(node, TFMessage, "/tf_static", LATCHED)
        assert spin_until(executor, lambda: len(late.messages) >= 1, 10.0)
        assert spin_until(executor, lambda: len(dynamic.messages) >= 3, 10.0)
        code, output = finish(player, 30.0)
    assert code == 0, output
    assert "/tf_static [tf2_msgs/msg/TFMessage]: 1 messages, offering reliable/transient_local" in (
        output
    )
    check_replayed(late.messages, dynamic.messages)


def test_tf_and_latched_tf_static_are_replayed_in_process(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """The same bag and options, `BagPlayer` in a thread of this process (no second process,
    no timing asserted): the late subscriber joins once the whole pass has been played."""
    bag = tf_bag(tmp_path / "tf_bag")
    options = bag_player.PlayOptions(
        rate=4.0, start_offset_s=0.5, wait_for_subscribers=1, wait_topics=("/tf",)
    )
    rclpy.init()
    try:
        node = rclpy.create_node("tf_replay_test")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        dynamic = Collector(node, TFMessage, "/tf", 50)
        stop = threading.Event()
        with closing(open_bag(bag)) as reader:
            topics, _ = bag_player.select_topics(reader)
            player = bag_player.BagPlayer(topics, options)
            sent: dict = {}

            def play() -> None:
                player.wait_for_subscribers(stop)
                sent.update(player.play(reader, stop))

            thread = threading.Thread(target=play, daemon=True)
            thread.start()
            finished = spin_until(executor, lambda: not thread.is_alive(), 60.0)
            stop.set()
            thread.join()
        assert finished
        assert sent == {"/tf_static": 1, "/tf": 3}
        late = Collector(node, TFMessage, "/tf_static", LATCHED)
        assert spin_until(executor, lambda: len(late.messages) >= 1, 10.0)
        assert spin_until(executor, lambda: len(dynamic.messages) >= 3, 10.0)
        player.destroy_node()
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    log = capfd.readouterr().err
    assert "/tf_static [tf2_msgs/msg/TFMessage]: 1 messages, offering reliable/transient_local" in (
        log
    )
    check_replayed(late.messages, dynamic.messages)
