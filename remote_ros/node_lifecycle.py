"""The REMOTE tracker as a managed (lifecycle) ROS 2 node: `TrackerNode`.

The executor thread's side: the lifecycle transitions (configure loads the checkpoint and
creates the publishers, the ``~/reset`` service, the worker and the timers; activate subscribes;
deactivate unsubscribes; cleanup frees it all), the subscriptions' callbacks (images decoded and
checked here, `remote_ros.node_decode`; camera_info; initial poses), run-time parameter changes
and /diagnostics. The tracking itself runs on the worker thread (`remote_ros.node_pairs`); what
the executor asks of it goes through `remote_ros.node_pending`. ``remote_ros.tracker_node``
is the executable.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.subscription import Subscription
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger

from msg_bridge.camera_info import CameraInfoError
from msg_bridge.pose import pose_to_matrix
from msg_bridge.stamp import make_header
from msg_bridge.types import rclpy_types
from remote_core.covariance_calibration import describe_calibration
from remote_core.keyframes import describe_rule
from remote_core.pipeline import PairsInFlight
from remote_core.tracked_pose import check_pose
from remote_core.tracker import Tracker
from remote_ros.node_camera_info import (
    FovCheck,
    describe_fields_of_view,
    sibling_camera_info,
    training_fields_of_view,
)
from remote_ros.node_decode import DecodedFrame, ImageDecoder
from remote_ros.node_diagnostics import NodeStats, diagnostic_array
from remote_ros.node_frames import FrameSetup
from remote_ros.node_log import ThrottledLog, pose_text
from remote_ros.node_outputs import Outputs
from remote_ros.node_pairs import Taken, TrackingLoop
from remote_ros.node_params import (
    NodeSettings,
    SettingsError,
    check_change,
    declare_parameters,
    read_settings,
)
from remote_ros.node_qos import (
    CAMERA_INFO_QOS,
    OUTPUT_QOS,
    choose_reliability,
    image_qos,
    reliability_name,
)
from remote_ros.node_startup import StartupError, load_node_tracker
from remote_ros.node_worker import LatestSlot, SlotWorker

NODE_NAME = "remote_tracker"


class TrackerNode(LifecycleNode):
    """The REMOTE tracker as a managed ROS 2 node (default name ``remote_tracker``)."""

    def __init__(self, node_name: str = NODE_NAME, **node_options: Any) -> None:
        super().__init__(node_name, **node_options)
        try:
            declare_parameters(self)
            self.settings = read_settings(self)
        except SettingsError as exc:
            raise StartupError(str(exc)) from None
        """The settings of the parameters as set (the worker's may lag: `TrackingLoop`)."""
        self._types = rclpy_types()
        self._log = ThrottledLog(self.get_logger().warning)
        self._configured = False
        self._subscriptions_active: list[Subscription] = []
        self._subscription: Subscription | None = None
        self._reliability: ReliabilityPolicy | None = None
        """The image subscription's reliability (None before the subscription exists)."""
        self._image_publishers = 0
        self._errors_reported = 0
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
        self.settings = settings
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
        self._decoder = ImageDecoder(settings.image_transport)
        self._image_topic = self.resolve_topic_name("image")
        camera_info = self.resolve_topic_name("camera_info")
        if camera_info == self.resolve_topic_name("camera_info", only_expand=True):
            camera_info = sibling_camera_info(self._image_topic, self._decoder.compressed)
        self._camera_info_topic = camera_info
        self._slot: LatestSlot[DecodedFrame] = LatestSlot()
        pairs: PairsInFlight[Taken] | None = None
        if workers > 1:
            pairs = PairsInFlight(tracker, workers, on_done=self._slot.poke)
        self._loop = TrackingLoop(
            tracker, pairs, self._outputs, self._stats, settings, self._log,
            self.get_logger().info,
        )  # fmt: skip
        self._worker = SlotWorker(
            self._slot, self._loop.process, "remote_tracker_worker", self._loop.on_worker_error
        )
        self._worker.start()
        self._timers = [
            self.create_timer(settings.qos_check_period, self._update_subscription),
            self.create_timer(settings.diagnostics_period, self._publish_diagnostics),
        ]
        self._configured = True
        self._stats.on_lifecycle("inactive", "configured, not activated yet")
        self.get_logger().info(
            f"configured: {self._checkpoint} on {tracker.device} ({tracker.precision}, "
            f"{describe_rule(tracker.keyframe_rule)}, input {tracker.input_size} HxW, "
            f"{workers} pair(s) in "
            f"flight); starting from the initial "
            f"pose {pose_text(frames.tracked_pose(tracker.initial_pose))} of "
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
        if self._loop.pairs is not None:
            self._loop.pairs.close()
        for timer in self._timers:
            self.destroy_timer(timer)
        self.destroy_service(self._reset_service)
        self.destroy_publisher(self._diagnostics_pub)
        self._outputs.close()
        del self._tracker, self._loop  # the network's memory goes with them
        self._configured = False

    def _load_tracker(
        self, settings: NodeSettings, start_pose: np.ndarray
    ) -> tuple[Tracker, Path, dict, int]:
        """`load_node_tracker` (a method, so a test's node can wrap the tracker it gets)."""
        return load_node_tracker(settings, start_pose, self.get_logger().info)

    # -- parameters (executor thread) -------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        settings, reason = check_change(self, parameters, self._configured)
        if settings is None:
            self._log.warn(f"parameter {reason}", f"parameter change refused: {reason}")
        return SetParametersResult(successful=settings is not None, reason=reason)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        """The new values apply here at once; the worker takes them at its next pair boundary
        (answers in flight are published with the settings they were taken with)."""
        self.settings = read_settings(self)
        if self._configured:
            self._loop.pending.set_settings(self.settings)
            self._slot.poke()
        names = ", ".join(f"{p.name}={p.value!r}" for p in parameters)
        self.get_logger().info(f"parameters set: {names}")

    # -- executor thread --------------------------------------------------------------------

    def _update_subscription(self) -> None:
        """(Re)create the image subscription when the reliability it should have changes."""
        if not self._outputs.active:
            return
        type_name = self._decoder.type_name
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
            self._decoder.message_type,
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
        try:
            frame = self._decoder.decode(msg, self._tracker.crop)
        except Exception as exc:  # msg_bridge raises ValueErrors; anything else must not kill us
            kind = type(exc).__name__
            self._stats.on_received(dropped_previous=False)
            self._stats.on_bad(kind)
            self._log.warn(kind, f"image message rejected ({kind}): {exc}")
            return
        pairs = self._loop.pairs
        if pairs is None:
            self._tracker.observe_stamp(frame.tag.stamp_ns)
        else:
            pairs.observe_stamp(frame.tag.stamp_ns)
        self._stats.on_received(dropped_previous=self._slot.put(frame))

    def _on_message_lost(self, status: QoSMessageLostInfo) -> None:
        self._stats.on_transport_lost(int(status.total_count))

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            warning = self._fov.observe(msg, self.settings.fov_tolerance)
        except CameraInfoError as exc:
            self._log.warn("camera_info", f"camera_info ignored: {exc}")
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
            self._log.warn(
                f"{topic} frame",
                f"ignored {topic}: its frame_id {msg.header.frame_id!r} is not world_frame "
                f"{world!r}, and this node does not look up transforms; send the pose in "
                f"{world!r} (or set world_frame to the frame you use)",
            )
            return
        try:
            pose = check_pose(pose_to_matrix(msg), topic)
        except ValueError as exc:
            self._log.warn(topic, f"ignored {topic}: {exc}")
            return
        self._request_reset(pose)

    def _request_reset(self, tracked_pose: np.ndarray | None) -> None:
        """Queue a reset for the worker (applied before its next frame)."""
        self._loop.pending.request_reset(tracked_pose)
        self._slot.poke()
        what = "the initial pose" if tracked_pose is None else "a new initial pose"
        self.get_logger().info(f"reset requested: restarting from {what}")

    def _publish_diagnostics(self) -> None:
        if not self.context.ok():
            return  # shutting down (SIGINT/SIGTERM): the publisher is gone with the context
        period = self._tracker.frame_period_ns
        live, trained = self._fov.live, self._fov.trained
        loop = self._loop
        frames = loop.frames
        report = self._stats.report(
            {
                "image_topic": self._image_topic,
                "image_publishers": str(self._image_publishers),
                "subscription_reliability": (
                    "" if self._reliability is None else reliability_name(self._reliability)
                ),
                "frame_period_s": "" if period is None else f"{period * 1e-9:.6f}",
                "frame_stride": str(self._tracker.frame_stride),
                "keyframe_rule": describe_rule(self._tracker.keyframe_rule),
                "covariance_calibration": describe_calibration(
                    self._tracker.covariance_calibration
                ),
                "checkpoint": str(self._checkpoint),
                "initial_pose": pose_text(frames.tracked_pose(loop.start_camera_pose())),
                "world_frame": frames.world,
                "tracked_frame": frames.base or frames.camera or "(image frame id)",
                "publish_when_lost": loop.settings.publish_when_lost,
                "camera_info_topic": self._camera_info_topic,
                "camera_fov_deg": "" if live is None else f"{live[0]:.2f} x {live[1]:.2f}",
                "training_fov_deg": "" if trained is None else describe_fields_of_view(trained),
                "fov_mismatch": str(self._fov.mismatch).lower(),
            }
            | loop.report_values()
        )
        errors = loop.error_count()
        if errors > self._errors_reported:
            last = report.values["last_error"]
            report = dataclasses.replace(
                report,
                level=DiagnosticStatus.ERROR,
                kind="error",
                message=f"{errors - self._errors_reported} internal error(s), last: {last} "
                "(the node goes on)",
            )
            self._errors_reported = errors
        stamp_ns = self._stats.last_stamp_ns
        if stamp_ns is None:
            stamp_ns = self.get_clock().now().nanoseconds
        header = make_header(stamp_ns, "", self._types)
        name = f"{self.get_name()}: tracking"
        self._diagnostics_pub.publish(
            diagnostic_array(report, name, self.get_fully_qualified_name(), header)
        )
        if report.kind in ("transport", "dropping"):
            self._log.warn(f"diagnostics {report.kind}", report.message)
