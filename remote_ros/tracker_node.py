"""tracker_node: the REMOTE tracker on a live image topic (``ros2 run remote_ros tracker_node``).

Subscribes ``image`` (sensor_msgs/Image, or CompressedImage with ``image_transport:=compressed``)
and publishes ``~/pose`` (PoseStamped), ``~/path`` (Path, bounded), ``~/odom`` (Odometry) and
``/diagnostics``; ``~/reset`` (std_srvs/Trigger) and ``~/initial_pose`` (PoseStamped) restart the
trajectory. Every output carries the input image's stamp. Inference runs on a worker thread fed
through a one-message slot, so a slow model drops (and counts) frames instead of lagging.
Parameters: ``tracker_node --help`` and docs/node.md.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from msg_bridge.image import compressed_to_rgb, image_to_rgb
from msg_bridge.pose import (
    matrix_to_odometry,
    matrix_to_pose,
    matrix_to_pose_stamped,
    pose_to_matrix,
)
from msg_bridge.stamp import make_header, stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.models.checkpoint import CheckpointError
from remote_core.tracker import (
    FrameCheck,
    TrackedPose,
    Tracker,
    TrackState,
    check_frame,
    check_pose,
)
from remote_ros.assets import MissingAssetError, default_checkpoint
from remote_ros.node_diagnostics import NodeStats, diagnostic_array
from remote_ros.node_params import (
    NodeSettings,
    SettingsError,
    declare_parameters,
    describe_parameters,
    read_settings,
)
from remote_ros.node_qos import choose_reliability, image_qos, reliability_name
from remote_ros.node_worker import LatestSlot, SlotWorker

NODE_NAME = "remote_tracker"
FALLBACK_CAMERA_FRAME = "camera"
# Seconds between two log lines about the same kind of problem.
LOG_INTERVAL_S = 5.0
OUTPUT_QOS_DEPTH = 10


@dataclass(frozen=True)
class _Frame:
    """A decoded image on its way from the executor thread to the worker."""

    rgb: np.ndarray
    stamp_ns: int
    frame_id: str
    received_at: float
    """time.monotonic() at receipt, seconds."""


class StartupError(Exception):
    """The node cannot start (bad parameter, missing or bad checkpoint): one line for the user."""


class TrackerNode(Node):
    """The REMOTE tracker as a ROS 2 node (default name ``remote_tracker``)."""

    def __init__(self, node_name: str = NODE_NAME, **node_options: Any) -> None:
        super().__init__(node_name, **node_options)
        try:
            declare_parameters(self)
            self.settings = read_settings(self)
        except SettingsError as exc:
            raise StartupError(str(exc)) from None
        self._types = rclpy_types()
        self._tracker, self._checkpoint = self._load_tracker(self.settings)
        self._stats = NodeStats(self.settings.rate_warning_ratio)
        self._last_log: dict[str, float] = {}
        self._pending_lock = threading.Lock()
        self._pending_resets: list[np.ndarray | None] = []
        self._path: deque[PoseStamped] = deque(maxlen=self.settings.path_max_size)

        self._pose_pub = self.create_publisher(PoseStamped, "~/pose", OUTPUT_QOS_DEPTH)
        self._path_pub = self.create_publisher(PathMsg, "~/path", OUTPUT_QOS_DEPTH)
        self._odom_pub = self.create_publisher(Odometry, "~/odom", OUTPUT_QOS_DEPTH)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, "/diagnostics", OUTPUT_QOS_DEPTH
        )
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_subscription(
            PoseStamped, "~/initial_pose", self._on_initial_pose, OUTPUT_QOS_DEPTH
        )

        compressed = self.settings.image_transport == "compressed"
        self._image_type = CompressedImage if compressed else Image
        self._decode = compressed_to_rgb if compressed else image_to_rgb
        self._image_topic = self.resolve_topic_name("image")
        self._image_publishers = 0
        self._subscription = None
        self._reliability = None
        self._update_subscription()

        self._slot: LatestSlot[_Frame] = LatestSlot()
        self._worker = SlotWorker(self._slot, self._process, name="remote_tracker_worker")
        self._worker.start()
        self.create_timer(self.settings.qos_check_period, self._update_subscription)
        self.create_timer(self.settings.diagnostics_period, self._publish_diagnostics)
        self.get_logger().info(
            f"tracking {self._image_topic} with {self._checkpoint} on {self._tracker.device} "
            f"({self._tracker.precision}, stride {self._tracker.frame_stride}, "
            f"input {self._tracker.input_size} HxW); "
            f"starting from the initial pose {_pose_text(self._tracker.initial_pose)}"
        )

    def close(self) -> None:
        """Stop the worker thread (waits for the frame in progress)."""
        self._worker.stop()

    # -- start-up ---------------------------------------------------------------------------

    def _load_tracker(self, settings: NodeSettings) -> tuple[Tracker, Path]:
        try:
            path = Path(settings.checkpoint) if settings.checkpoint else default_checkpoint()
        except MissingAssetError as exc:
            raise StartupError(str(exc)) from None
        x, y, z, qx, qy, qz, qw = settings.initial_pose
        pose_msg = self._types.Pose(
            position=self._types.Point(x=x, y=y, z=z),
            orientation=self._types.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )
        try:
            initial_pose = pose_to_matrix(pose_msg)
        except ValueError as exc:
            raise StartupError(f"parameter initial_pose: {exc}") from None
        device = _resolve_device(settings.device)
        if settings.torch_threads:
            torch.set_num_threads(settings.torch_threads)
        try:
            tracker = Tracker.from_checkpoint(
                path,
                device=device,
                precision=settings.precision,
                frame_stride=settings.frame_stride,
                input_size=settings.input_size,
                crop=settings.crop,
                initial_pose=initial_pose,
                pairing_tolerance=settings.pairing_tolerance,
                frame_period_ns=settings.frame_period_ns,
                frame_check=FrameCheck(
                    settings.dark_level, settings.bright_level, settings.min_contrast
                ),
            )
        except CheckpointError as exc:
            raise StartupError(str(exc)) from None
        except ValueError as exc:
            raise StartupError(f"checkpoint {path}: {exc}") from None
        return tracker, path

    # -- executor thread --------------------------------------------------------------------

    def _update_subscription(self) -> None:
        """(Re)create the image subscription when the reliability it should have changes."""
        type_name = f"sensor_msgs/msg/{self._image_type.__name__}"
        publishers = [
            info
            for info in self.get_publishers_info_by_topic(self._image_topic)
            if info.topic_type == type_name
        ]
        self._image_publishers = len(publishers)
        reliability = choose_reliability(self.settings.qos, publishers)
        if self._subscription is not None and reliability == self._reliability:
            return
        if self._subscription is not None:
            self.destroy_subscription(self._subscription)
            self._stats.on_subscription_replaced()
        self._subscription = self.create_subscription(
            self._image_type,
            "image",
            self._on_image,
            image_qos(reliability, self.settings.qos_depth),
            event_callbacks=SubscriptionEventCallbacks(message_lost=self._on_message_lost),
        )
        self._reliability = reliability
        self.get_logger().info(
            f"subscribed to {self._image_topic} ({type_name}, {reliability_name(reliability)}; "
            f"{len(publishers)} publisher(s), qos mode {self.settings.qos})"
        )

    def _on_image(self, msg: Any) -> None:
        """Decode and check the message here, so a bad one never displaces a good frame."""
        received_at = time.monotonic()
        try:
            stamp_ns = stamp_to_ns(msg.header.stamp)
            rgb = self._decode(msg)
            check_frame(rgb, self._tracker.crop)
        except Exception as exc:  # msg_bridge raises ValueErrors; anything else must not kill us
            kind = type(exc).__name__
            self._stats.on_received(dropped_previous=False)
            self._stats.on_bad(kind)
            self._warn_throttled(kind, f"image message rejected ({kind}): {exc}")
            return
        self._tracker.observe_stamp(stamp_ns)
        frame = _Frame(rgb, stamp_ns, msg.header.frame_id, received_at)
        self._stats.on_received(dropped_previous=self._slot.put(frame))

    def _on_message_lost(self, status: Any) -> None:
        self._stats.on_transport_lost(int(status.total_count))

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Any:
        self._request_reset(None)
        response.success = True
        response.message = "tracker reset: the next frame starts from the initial pose"
        return response

    def _on_initial_pose(self, msg: PoseStamped) -> None:
        try:
            pose = check_pose(pose_to_matrix(msg), "~/initial_pose")
        except ValueError as exc:
            self._warn_throttled("initial_pose", f"ignored ~/initial_pose: {exc}")
            return
        self._request_reset(pose)

    def _request_reset(self, initial_pose: np.ndarray | None) -> None:
        """Queue a reset for the worker (applied before its next frame)."""
        with self._pending_lock:
            self._pending_resets.append(initial_pose)
        what = "the initial pose" if initial_pose is None else "a new initial pose"
        self.get_logger().info(f"reset requested: restarting from {what}")

    def _publish_diagnostics(self) -> None:
        period = self._tracker.frame_period_ns
        report = self._stats.report(
            {
                "image_topic": self._image_topic,
                "image_publishers": str(self._image_publishers),
                "subscription_reliability": reliability_name(self._reliability),
                "frame_period_s": "" if period is None else f"{period * 1e-9:.6f}",
                "frame_stride": str(self._tracker.frame_stride),
                "checkpoint": str(self._checkpoint),
                "initial_pose": _pose_text(self._tracker.initial_pose),
            }
        )
        stamp_ns = self._stats.last_stamp_ns
        if stamp_ns is None:
            stamp_ns = self.get_clock().now().nanoseconds
        header = make_header(stamp_ns, "", self._types)
        name = f"{self.get_name()}: tracking"
        self._diagnostics_pub.publish(
            diagnostic_array(report, name, self.get_fully_qualified_name(), header)
        )
        if report.kind in ("transport", "dropping"):
            self._warn_throttled(f"diagnostics {report.kind}", report.message)

    # -- worker thread ----------------------------------------------------------------------

    def _process(self, frame: _Frame) -> None:
        """Track and publish one frame; never raises."""
        self._apply_pending_resets()
        started = time.perf_counter()
        try:
            if self.settings.processing_delay:
                time.sleep(self.settings.processing_delay)
            answer = self._tracker.push(frame.rgb, frame.stamp_ns)
            if answer is not None and answer.is_estimate:
                self._publish(answer, frame.frame_id)
        except Exception as exc:  # a surgical-robot node must outlive any single frame
            kind = type(exc).__name__
            self._stats.on_error(kind)
            self._warn_throttled(kind, f"internal error on a frame: {kind}: {exc}")
            return
        processing_s = time.perf_counter() - started
        self._stats.on_answer(answer, time.monotonic() - frame.received_at, processing_s)
        if answer is not None and not answer.is_estimate:
            kind = f"{answer.state.value} {answer.reason}"
            self._warn_throttled(kind, f"{kind}: {answer.detail}")
        elif answer is not None and answer.state is TrackState.INITIALIZED:
            self.get_logger().info(
                f"first frame (stamp {answer.stamp_ns} ns) is at the initial pose "
                f"{_pose_text(answer.pose)}; tracking from there"
            )

    def _apply_pending_resets(self) -> None:
        with self._pending_lock:
            pending, self._pending_resets = self._pending_resets, []
        for initial_pose in pending:
            self._tracker.reset(initial_pose)
            self._path.clear()
            self._stats.on_reset()

    def _publish(self, answer: TrackedPose, image_frame: str) -> None:
        """Publish pose, odometry and path of an estimate, all stamped with the image's stamp."""
        world = self.settings.world_frame
        camera = self.settings.camera_frame or image_frame or FALLBACK_CAMERA_FRAME
        pose_msg = matrix_to_pose_stamped(answer.pose, answer.stamp_ns, world, self._types)
        self._pose_pub.publish(pose_msg)
        self._odom_pub.publish(
            matrix_to_odometry(
                answer.pose,
                answer.stamp_ns,
                world,
                camera,
                self._types,
                pose_covariance=self._pose_covariance(answer.chain_length),
            )
        )
        self._path.append(pose_msg)
        # Converting the bounded path costs ~5 us per pose (docs/benchmarks.md, node overhead):
        # only when someone would receive it (a volatile topic: no one else could).
        if self._path_pub.get_subscription_count() > 0:
            path = PathMsg(header=make_header(answer.stamp_ns, world, self._types))
            path.poses = list(self._path)
            self._path_pub.publish(path)

    def _pose_covariance(self, chain_length: int) -> np.ndarray:
        """6x6 covariance (x, y, z, rot x, rot y, rot z): per-pair variances times pairs."""
        per_pair = [self.settings.position_variance_per_pair] * 3
        per_pair += [self.settings.orientation_variance_per_pair] * 3
        return np.diag(per_pair) * chain_length

    def _warn_throttled(self, kind: str, message: str) -> None:
        """Log ``message`` unless the same kind was logged in the last LOG_INTERVAL_S."""
        now = time.monotonic()
        if now - self._last_log.get(kind, -LOG_INTERVAL_S) >= LOG_INTERVAL_S:
            self._last_log[kind] = now
            self.get_logger().warning(message)


def _pose_text(T: np.ndarray) -> str:
    """A pose as ``x y z (m), qx qy qz qw``, ROS order, for the log."""
    pose = matrix_to_pose(T, rclpy_types())
    p, q = pose.position, pose.orientation
    return f"[{p.x:.4f} {p.y:.4f} {p.z:.4f} m, q {q.x:.4f} {q.y:.4f} {q.z:.4f} {q.w:.4f}]"


def _resolve_device(name: str) -> str:
    """``name`` as a torch device string (``auto``: cuda when available); StartupError if not."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError) as exc:
        raise StartupError(f"parameter device: {name!r} is not a torch device ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise StartupError(f"parameter device: {name!r} requested but CUDA is not available")
    return name


def _usage() -> str:
    return (
        "usage: ros2 run remote_ros tracker_node [--ros-args -p NAME:=VALUE ... "
        "-r image:=/camera/image_raw]\n\n"
        "tracker_node (node remote_tracker): REMOTE endoscope ego-motion from video.\n"
        "Subscribes image; publishes ~/pose, ~/path, ~/odom, /diagnostics; services ~/reset;\n"
        "topic ~/initial_pose. Parameters:\n" + describe_parameters()
    )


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
        rclpy.spin(node)
    except StartupError as exc:
        print(f"tracker_node: error: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
