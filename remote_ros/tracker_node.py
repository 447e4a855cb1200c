"""tracker_node: the REMOTE tracker on a live image topic (``ros2 run remote_ros tracker_node``).

A managed (lifecycle) node: configure loads the checkpoint and creates the publishers, activate
subscribes ``image`` (sensor_msgs/Image, or CompressedImage with ``image_transport:=compressed``),
the ``camera_info`` beside it, ``initialpose`` (PoseWithCovarianceStamped, as RViz and Nav2
send it) and ``~/initial_pose`` (PoseStamped), deactivate unsubscribes and stops publishing,
cleanup frees it all. With ``autostart`` (default) it configures and activates itself. It
publishes ``~/pose`` (PoseStamped), ``~/path`` (Path, bounded), ``~/odom`` (Odometry), /tf
(world -> camera, or world -> base with the extrinsic on /tf_static) and ``/diagnostics``;
``~/reset`` (std_srvs/Trigger) restarts the trajectory. Every output carries the input image's
stamp. Inference runs on a worker thread fed through a one-message slot, so a slow model drops
(and counts) frames instead of lagging. With ``pair_workers`` > 1 (the default on a CPU with
cores to spare) that thread hands each keyframe pair to one of that many threads
(`remote_core.pipeline.PairsInFlight`) and takes the next frame at once: the next keyframe's
pair runs on another core while the last one's is still busy, and the answers, the same as one
pair at a time, are published in order as each pair is done. Parameters: ``tracker_node
--help`` and docs/node.md.

The node's parts: `remote_ros.node_lifecycle` (the lifecycle node and its executor-thread
callbacks), `remote_ros.node_startup` (its tracker from the parameters), `remote_ros.node_decode`
(image messages to frames), `remote_ros.node_pairs` (the worker loop), `remote_ros.node_pending`
(run-time changes handed to the worker), `remote_ros.node_worker` (the slot and its thread);
this module is the executable.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.utilities import remove_ros_args

from remote_ros.node_lifecycle import NODE_NAME, TrackerNode
from remote_ros.node_log import LOG_INTERVAL_S
from remote_ros.node_params import describe_parameters
from remote_ros.node_startup import StartupError

__all__ = ["LOG_INTERVAL_S", "NODE_NAME", "StartupError", "TrackerNode", "main"]


def _usage() -> str:
    return (
        "usage: ros2 run remote_ros tracker_node [--ros-args -p NAME:=VALUE ... "
        "-r image:=/camera/image_raw]\n\n"
        "tracker_node (managed node remote_tracker): REMOTE endoscope ego-motion from video.\n"
        "Subscribes image, camera_info, initialpose, ~/initial_pose; publishes ~/pose, ~/path,\n"
        "~/odom, /tf, /tf_static, /diagnostics; service ~/reset; lifecycle services.\n"
        "Parameters (configure: read when the node is configured; run time: ros2 param set):\n"
        + describe_parameters()
    )


def _start(node: TrackerNode) -> None:
    """Configure and activate (``autostart``); StartupError with the reason if configure fails."""
    if not node.settings.autostart:
        node.get_logger().info(
            f"autostart is off: waiting for `ros2 lifecycle set {node.get_fully_qualified_name()} "
            "configure`, then activate"
        )
        return
    node.quiet_configure = True
    result = node.trigger_configure()
    node.quiet_configure = False
    if result != TransitionCallbackReturn.SUCCESS:
        raise StartupError(node.configure_error or f"configure returned {result.name}")
    node.trigger_activate()


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit 0); 1 on a start-up error, 2 on bad arguments."""
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="tracker_node", usage=argparse.SUPPRESS, add_help=False)
    parser.add_argument("-h", "--help", action="store_true")
    options, unknown = parser.parse_known_args(remove_ros_args(argv)[1:])
    if options.help:
        print(_usage())
        return 0
    if unknown:
        print(f"tracker_node: error: unknown arguments {unknown}\n\n{_usage()}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    node = None
    try:
        node = TrackerNode()
        _start(node)
        rclpy.spin(node)
    except StartupError as exc:
        print(f"tracker_node: error: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # The signal shut the context down under a running callback (a timer's publish raced
        # it): the stop the signal asked for, not an error.
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
