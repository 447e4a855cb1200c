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
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger

from msg_bridge.camera_info import CameraInfoError
from msg_bridge.image import compressed_to_frame, image_to_frame
from msg_bridge.pose import matrix_to_pose, pose_to_matrix
from msg_bridge.stamp import make_header, stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.frames import FrameCheck, check_frame
from remote_core.models.checkpoint import CheckpointError
from remote_core.perf.threads import auto_workers
from remote_core.pipeline import PairsInFlight, overlap_refusal
from remote_core.tracker import TrackedPose, Tracker, TrackState, check_pose
from remote_core.tracker_options import load_tracker
from remote_ros.assets import MissingAssetError, default_checkpoint
from remote_ros.node_camera_info import (
    FovCheck,
    describe_fields_of_view,
    sibling_camera_info,
    training_fields_of_view,
)
from remote_ros.node_diagnostics import NodeStats, diagnostic_array
from remote_ros.node_frames import FrameSetup
from remote_ros.node_outputs import Outputs
from remote_ros.node_params import (
    NodeSettings,
    SettingsError,
    check_change,
    declare_parameters,
    describe_parameters,
    read_settings,
    resolve_device,
)
from remote_ros.node_qos import OUTPUT_QOS, choose_reliability, image_qos, reliability_name
from remote_ros.node_worker import LatestSlot, SlotWorker

NODE_NAME = "remote_tracker"
# Seconds between two log lines about the same kind of problem.
LOG_INTERVAL_S = 5.0
CAMERA_INFO_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


@dataclass(frozen=True)
class _Frame:
    """A decoded image on its way from the executor thread to the worker."""

    rgb: np.ndarray
    stamp_ns: int
    frame_id: str
    received_at: float
    """time.monotonic() at receipt, seconds."""


_Taken = tuple[_Frame, float]
"""A frame and time.perf_counter() when the worker took it from the slot."""


class StartupError(Exception):
    """The node cannot start (bad parameter, missing or bad checkpoint): one line for the user."""


class TrackerNode(LifecycleNode):
    """The REMOTE tracker as a managed ROS 2 node (default name ``remote_tracker``)."""

    def __init__(self, node_name: str = NODE_NAME, **node_options: Any) -> None:
        super().__init__(node_name, **node_options)
        try:
            declare_parameters(self)
            self.settings = read_settings(self)
        except SettingsError as exc:
            raise StartupError(str(exc)) from None
        self._types = rclpy_types()
        self._frames = FrameSetup.from_settings(self.settings)
        self._last_log: dict[str, float] = {}
        self._pending_lock = threading.Lock()
        self._pending_resets: list[np.ndarray | None] = []
        self._pending_settings: NodeSettings | None = None
        self._configured = False
        self._subscriptions_active: list[Subscription] = []
        self._subscription: Subscription | None = None
        self._reliability: ReliabilityPolicy | None = None
        """The image subscription's reliability (None before the subscription exists)."""
        self._image_publishers = 0
        self.configure_error = ""
        """Why the last configure failed (empty after a success)."""
        self.quiet_configure = False
        """When True a failed configure is not logged (main prints it as the start-up error)."""
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    def close(self) -> None:
        """Release what configure created (stops the worker; waits for the frame in progress)."""
        if self._configured:
            self._deactivate()
            self._release()

    # -- lifecycle --------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Read the parameters, load the checkpoint, create publishers, services and worker."""
        try:
            settings = read_settings(self)
            frames = FrameSetup.from_settings(settings)
            start = frames.start_camera_pose(settings.world_axes, settings.initial_pose)
            tracker, checkpoint, metadata, workers = self._load_tracker(settings, start)
            trained_fov = training_fields_of_view(metadata)
        except (SettingsError, StartupError, ValueError) as exc:
            return self._configure_failed(str(exc))
        except Exception as exc:  # rclpy would swallow it: say what it was
            return self._configure_failed(f"internal error: {type(exc).__name__}: {exc}")
        self.configure_error = ""
        self.settings, self._frames = settings, frames
        self._tracker, self._checkpoint = tracker, checkpoint
        self._fov = FovCheck(trained_fov, tracker.crop)
        if trained_fov is None:
            self.get_logger().info(
                f"{checkpoint} records no training intrinsics: camera_info is not compared"
            )
        self._stats = NodeStats(settings.rate_warning_ratio)
        self._outputs = Outputs(self, self._types, settings)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_QOS)
        self._reset_service = self.create_service(Trigger, "~/reset", self._on_reset)
        compressed = settings.image_transport == "compressed"
        self._image_type = CompressedImage if compressed else Image
        self._decode = compressed_to_frame if compressed else image_to_frame
        self._image_topic = self.resolve_topic_name("image")
        camera_info = self.resolve_topic_name("camera_info")
        if camera_info == self.resolve_topic_name("camera_info", only_expand=True):
            camera_info = sibling_camera_info(self._image_topic, compressed)
        self._camera_info_topic = camera_info
        self._slot: LatestSlot[_Frame] = LatestSlot()
        self._pairs: PairsInFlight[_Taken] | None = None
        if workers > 1:
            self._pairs = PairsInFlight(tracker, workers, on_done=self._slot.poke)
        self._worker = SlotWorker(self._slot, self._process, name="remote_tracker_worker")
        self._worker.start()
        self._timers = [
            self.create_timer(settings.qos_check_period, self._update_subscription),
            self.create_timer(settings.diagnostics_period, self._publish_diagnostics),
        ]
        self._configured = True
        self._stats.on_lifecycle("inactive", "configured, not activated yet")
        self.get_logger().info(
            f"configured: {self._checkpoint} on {tracker.device} ({tracker.precision}, stride "
            f"{tracker.frame_stride}, input {tracker.input_size} HxW, {workers} pair(s) in "
            f"flight); starting from the initial "
            f"pose {_pose_text(frames.tracked_pose(tracker.initial_pose))} of "
            f"{frames.base or 'the camera'} in {frames.world} ({settings.world_axes} axes)"
        )
        return super().on_configure(state)

    def _configure_failed(self, reason: str) -> TransitionCallbackReturn:
        self.configure_error = reason
        if not self.quiet_configure:
            self.get_logger().error(f"configure failed: {reason}")
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Subscribe to the image, camera_info and initial poses; start publishing."""
        result = super().on_activate(state)
        self._outputs.set_active(True)
        self._update_subscription()
        self._subscriptions_active = [
            self.create_subscription(
                CameraInfo, self._camera_info_topic, self._on_camera_info, CAMERA_INFO_QOS
            ),
            self.create_subscription(
                PoseWithCovarianceStamped, "initialpose", self._on_initialpose, OUTPUT_QOS
            ),
            self.create_subscription(
                PoseStamped, "~/initial_pose", self._on_initial_pose, OUTPUT_QOS
            ),
        ]
        self._stats.on_lifecycle("waiting", "active: waiting for the next image")
        self.get_logger().info(
            f"active: tracking {self._image_topic} (camera_info {self._camera_info_topic})"
        )
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Unsubscribe and stop publishing (the track is kept: activate resumes it)."""
        self._deactivate()
        self.get_logger().info("inactive: unsubscribed, nothing is published")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the worker and free the tracker, publishers, services and timers."""
        self._release()
        self.get_logger().info("cleaned up: unconfigured (configure loads the checkpoint again)")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return super().on_shutdown(state)

    def _deactivate(self) -> None:
        if not self._outputs.active:
            return
        self._outputs.set_active(False)
        for subscription in [self._subscription, *self._subscriptions_active]:
            if subscription is not None:
                self.destroy_subscription(subscription)
        self._subscription, self._reliability, self._subscriptions_active = None, None, []
        self._stats.on_lifecycle("inactive", "deactivated: not subscribed, nothing published")

    def _release(self) -> None:
        self._worker.stop()
        if self._pairs is not None:
            self._pairs.close()
            self._pairs = None
        for timer in self._timers:
            self.destroy_timer(timer)
        self.destroy_service(self._reset_service)
        self.destroy_publisher(self._diagnostics_pub)
        self._outputs.close()
        del self._tracker  # the network's memory goes with it; configure loads a new one
        self._configured = False

    def _load_tracker(
        self, settings: NodeSettings, start_pose: np.ndarray
    ) -> tuple[Tracker, Path, dict, int]:
        """The tracker, its checkpoint path and metadata, and the keyframe pairs to keep in
        flight (``pair_workers``; 0: `auto_workers`, 1 where the tracker cannot)."""
        try:
            path = Path(settings.checkpoint) if settings.checkpoint else default_checkpoint()
        except MissingAssetError as exc:
            raise StartupError(str(exc)) from None
        device = resolve_device(settings.device)
        workers = settings.pair_workers or auto_workers(device)
        threads: int | str = settings.torch_threads or "auto"
        if workers > 1 and not settings.torch_threads:
            threads = 1  # each pair in flight runs its engine on one thread: no start-up probe
        try:
            tracker, options, metadata = load_tracker(
                path,
                device=device,
                initial_pose=check_pose(start_pose, "initial pose"),
                override_label="parameter",
                precision=settings.precision,
                backend=settings.backend,
                threads=threads,
                frame_stride=settings.frame_stride,
                input_size=settings.input_size,
                crop=settings.crop,
                pairing_tolerance=settings.pairing_tolerance,
                fusion=settings.fusion,
                frame_period_ns=settings.frame_period_ns,
                dark_level=settings.dark_level,
                bright_level=settings.bright_level,
                min_contrast=settings.min_contrast,
            )
        except (CheckpointError, ValueError) as exc:
            raise StartupError(str(exc)) from None
        refusal = overlap_refusal(tracker)
        if refusal is not None and settings.pair_workers > 1:
            raise StartupError(
                f"pair_workers {settings.pair_workers} {refusal} (set pair_workers to 1 or 0)"
            )
        workers = workers if refusal is None else 1
        self.get_logger().info(
            f"tracker options: {options.describe()}; running on {tracker.backend} "
            f"({tracker.precision}), {tracker.threads} CPU threads, {workers} pair(s) in flight"
        )
        return tracker, path, metadata, workers

    # -- parameters (executor thread) -------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        settings, reason = check_change(self, parameters, self._configured)
        if settings is None:
            self._warn_throttled(f"parameter {reason}", f"parameter change refused: {reason}")
        return SetParametersResult(successful=settings is not None, reason=reason)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        settings = read_settings(self)
        self.settings, self._frames = settings, FrameSetup.from_settings(settings)
        with self._pending_lock:
            self._pending_settings = settings
        names = ", ".join(f"{p.name}={p.value!r}" for p in parameters)
        self.get_logger().info(f"parameters set: {names}")

    # -- executor thread --------------------------------------------------------------------

    def _update_subscription(self) -> None:
        """(Re)create the image subscription when the reliability it should have changes."""
        if not self._outputs.active:
            return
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

    def _on_image(self, msg: Image | CompressedImage) -> None:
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
        if self._pairs is None:
            self._tracker.observe_stamp(stamp_ns)
        else:
            self._pairs.observe_stamp(stamp_ns)
        frame = _Frame(rgb, stamp_ns, msg.header.frame_id, received_at)
        self._stats.on_received(dropped_previous=self._slot.put(frame))

    def _on_message_lost(self, status: QoSMessageLostInfo) -> None:
        self._stats.on_transport_lost(int(status.total_count))

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            warning = self._fov.observe(msg, self.settings.fov_tolerance)
        except CameraInfoError as exc:
            self._warn_throttled("camera_info", f"camera_info ignored: {exc}")
            return
        if warning is not None:
            self.get_logger().warning(warning)

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._request_reset(None)
        response.success = True
        response.message = "tracker reset: the next frame starts from the initial pose"
        return response

    def _on_initial_pose(self, msg: PoseStamped) -> None:
        self._take_initial_pose(msg, "~/initial_pose")

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        self._take_initial_pose(msg, "initialpose")

    def _take_initial_pose(self, msg: PoseStamped | PoseWithCovarianceStamped, topic: str) -> None:
        """Restart from a pose of the tracked frame given in world_frame; refuse others."""
        world = self.settings.world_frame
        if msg.header.frame_id != world:
            self._warn_throttled(
                f"{topic} frame",
                f"ignored {topic}: its frame_id {msg.header.frame_id!r} is not world_frame "
                f"{world!r}, and this node does not look up transforms; send the pose in "
                f"{world!r} (or set world_frame to the frame you use)",
            )
            return
        try:
            pose = check_pose(pose_to_matrix(msg), topic)
        except ValueError as exc:
            self._warn_throttled(topic, f"ignored {topic}: {exc}")
            return
        self._request_reset(self._frames.camera_pose(pose))

    def _request_reset(self, camera_pose: np.ndarray | None) -> None:
        """Queue a reset for the worker (applied before its next frame)."""
        with self._pending_lock:
            self._pending_resets.append(camera_pose)
        what = "the initial pose" if camera_pose is None else "a new initial pose"
        self.get_logger().info(f"reset requested: restarting from {what}")

    def _publish_diagnostics(self) -> None:
        period = self._tracker.frame_period_ns
        live, trained = self._fov.live, self._fov.trained
        report = self._stats.report(
            {
                "image_topic": self._image_topic,
                "image_publishers": str(self._image_publishers),
                "subscription_reliability": (
                    "" if self._reliability is None else reliability_name(self._reliability)
                ),
                "frame_period_s": "" if period is None else f"{period * 1e-9:.6f}",
                "frame_stride": str(self._tracker.frame_stride),
                "checkpoint": str(self._checkpoint),
                "initial_pose": _pose_text(self._frames.tracked_pose(self._tracker.initial_pose)),
                "world_frame": self._frames.world,
                "tracked_frame": self._frames.base or self._frames.camera or "(image frame id)",
                "publish_when_lost": self.settings.publish_when_lost,
                "camera_info_topic": self._camera_info_topic,
                "camera_fov_deg": "" if live is None else f"{live[0]:.2f} x {live[1]:.2f}",
                "training_fov_deg": "" if trained is None else describe_fields_of_view(trained),
                "fov_mismatch": str(self._fov.mismatch).lower(),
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

    def _process(self, frame: _Frame | None) -> None:
        """Track and publish one frame (None: a pair in flight is done); never raises."""
        pairs = self._pairs
        self._apply_pending()
        if frame is not None:
            taken = time.perf_counter()
            if self.settings.processing_delay:
                time.sleep(self.settings.processing_delay)
            if pairs is None:
                self._finish(frame, taken, lambda: self._tracker.push(frame.rgb, frame.stamp_ns))
            else:
                try:
                    pairs.push(frame.rgb, frame.stamp_ns, (frame, taken))
                except Exception as exc:
                    self._on_internal_error(exc)
                while pairs.over_depth():
                    self._publish_oldest(pairs)
        if pairs is not None:
            self._publish_answers(pairs, wait=False)

    def _publish_answers(self, pairs: PairsInFlight[_Taken], wait: bool) -> None:
        """Publish the waiting frames' answers in order: all of them (``wait``), or as far as
        their pairs are done."""
        while pairs.waiting and (wait or pairs.oldest_ready()):
            self._publish_oldest(pairs)

    def _publish_oldest(self, pairs: PairsInFlight[_Taken]) -> None:
        frame, taken = pairs.oldest_tag
        self._finish(frame, taken, lambda: pairs.take_oldest()[1])

    def _finish(self, frame: _Frame, taken: float, track: Callable[[], TrackedPose | None]) -> None:
        """Publish what ``track()`` answers for ``frame`` (taken from the slot at ``taken``,
        perf_counter seconds) and count it; an exception is counted and logged."""
        settings, frames = self.settings, self._frames
        try:
            answer = track()
            if answer is not None and answer.is_estimate:
                self._outputs.publish(answer, frame.frame_id, frames, settings)
            elif answer is not None and answer.state is TrackState.LOST:
                self._outputs.publish_lost(answer, frame.frame_id, frames, settings)
        except Exception as exc:  # a surgical-robot node must outlive any single frame
            self._on_internal_error(exc)
            return
        processing_s = time.perf_counter() - taken
        self._stats.on_answer(answer, time.monotonic() - frame.received_at, processing_s)
        self._log_answer(answer, frames)

    def _on_internal_error(self, exc: Exception) -> None:
        kind = type(exc).__name__
        self._stats.on_error(kind)
        self._warn_throttled(kind, f"internal error on a frame: {kind}: {exc}")

    def _log_answer(self, answer: TrackedPose | None, frames: FrameSetup) -> None:
        if answer is not None and not answer.is_estimate:
            kind = f"{answer.state.value} {answer.reason}"
            self._warn_throttled(kind, f"{kind}: {answer.detail}")
        elif answer is not None and answer.state is TrackState.INITIALIZED:
            self.get_logger().info(
                f"first frame (stamp {answer.stamp_ns} ns) is at the initial pose "
                f"{_pose_text(frames.tracked_pose(answer.pose))}; tracking from there"
            )

    def _apply_pending(self) -> None:
        """Apply resets and run-time parameter changes queued by the executor thread. With
        pairs in flight the frames taken before are answered first (the old track keeps their
        poses) and the schedule is forked anew after."""
        with self._pending_lock:
            resets, self._pending_resets = self._pending_resets, []
            settings, self._pending_settings = self._pending_settings, None
        if settings is None and not resets:
            return
        if self._pairs is not None:
            self._publish_answers(self._pairs, wait=True)
        if settings is not None:
            self._tracker.frame_check = FrameCheck(
                settings.dark_level, settings.bright_level, settings.min_contrast
            )
            self._outputs.resize_path(settings.path_max_size)
        for camera_pose in resets:
            self._tracker.reset(camera_pose)
            self._outputs.clear_path()
            self._stats.on_reset()
        if self._pairs is not None:
            self._pairs.restart_schedule()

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
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
