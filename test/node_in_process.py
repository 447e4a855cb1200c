"""tracker_node in the test process: the fast sibling of the tests that run it as a process.

`tracker_node_in_process` builds `TrackerNode` on its own rclpy context in this process, with
the parameters `start_tracker_node` gives the process, configures and activates it as the
executable's main does, and yields it with a `NodeLink` (image publisher and collectors of the
node's outputs) whose executor spins both nodes. The messages still go through rclpy and the
middleware, only without the start-up of a second process and its discovery over the network.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node

from remote_ros.testing.node_harness import TOPIC, NodeLink, tracker_node_args
from remote_ros.tracker_node import TrackerNode


@contextmanager
def tracker_node_in_process(
    checkpoint: Path, *params: str, pair_workers: int = 2, image_topic: str = TOPIC
) -> Iterator[tuple[TrackerNode, NodeLink]]:
    """An active tracker_node on ``image:=image_topic`` (the harness's parameters: torch on one
    thread, reliable images, deep history; and ``pair_workers``) with extra ``name:=value``
    ``params``, and a link to it (whose Image publisher is on TOPIC: one process cannot
    publish another type on a topic, so a test of CompressedImage gives the node another
    ``image_topic``)."""
    args = [
        "tracker_node",
        *tracker_node_args(checkpoint, f"pair_workers:={pair_workers}", *params),
    ]
    args[args.index(f"image:={TOPIC}")] = f"image:={image_topic}"
    context = rclpy.Context()
    rclpy.init(context=context, args=args)
    executor = SingleThreadedExecutor(context=context)
    node = TrackerNode(context=context)
    test_node = Node("in_process_test", context=context)
    try:
        result = node.trigger_configure()
        assert result == TransitionCallbackReturn.SUCCESS, node.configure_error
        node.trigger_activate()
        executor.add_node(node)
        executor.add_node(test_node)
        yield node, NodeLink(test_node, executor)
    finally:
        executor.shutdown()
        node.close()
        node.destroy_node()
        test_node.destroy_node()
        context.try_shutdown()
