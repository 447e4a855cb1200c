"""What `make demo` says about real time: keyframes dropped and latency, image to pose.

`StreamWatch` runs in the demo's own process on a thread: it subscribes to the camera images
(raw CDR, only the header stamp is read, so watching costs next to nothing) and to the node's
poses, and keeps for each stamp when (``time.monotonic()``, seconds) the image and its pose
were received here. `summarise` turns that into the figures the demo prints: the keyframes the
stream asked for (every ``frame_stride``-th image from the first), how many got no pose, and the
latency from receiving an image to receiving the pose with the same stamp (median, 90th
percentile), in milliseconds.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass

import numpy as np

CDR_HEADER_BYTES = 4
"""The encapsulation header in front of every serialised ROS 2 message."""


def header_stamp_ns(serialized: bytes) -> int:
    """The ``header.stamp`` (ns) of a serialised message whose first field is a
    std_msgs/Header (sensor_msgs/Image, CompressedImage): int32 sec, uint32 nanosec, in the byte
    order the encapsulation header names. ValueError for data too short to hold it."""
    if len(serialized) < CDR_HEADER_BYTES + 8:
        raise ValueError(f"a serialised message of {len(serialized)} bytes holds no header stamp")
    order = "<" if serialized[1] & 1 else ">"  # CDR_LE is 0x0001, CDR_BE 0x0000
    sec, nanosec = struct.unpack_from(f"{order}iI", serialized, CDR_HEADER_BYTES)
    return sec * 1_000_000_000 + nanosec


@dataclass(frozen=True)
class StreamTiming:
    """The demo's real-time figures (`summarise`)."""

    images: int
    """Images received by the watch."""
    keyframes: int
    """Keyframes the stream asked for: every ``frame_stride``-th received image from the first."""
    poses: int
    """Poses received for keyframes."""
    latency_ms_median: float | None
    latency_ms_p90: float | None

    @property
    def dropped(self) -> int:
        """Keyframes without a pose (a late frame standing in for a dropped keyframe counts as
        its pose)."""
        return max(0, self.keyframes - self.poses)

    @property
    def dropped_fraction(self) -> float:
        return self.dropped / self.keyframes if self.keyframes else 0.0

    def describe(self) -> str:
        """One line for the demo's output."""
        latency = (
            "no latency (no pose)"
            if self.latency_ms_median is None
            else f"latency image -> pose median {self.latency_ms_median:.0f} ms, "
            f"p90 {self.latency_ms_p90:.0f} ms"
        )
        return (
            f"{self.images} images, {self.keyframes} keyframes asked for, {self.poses} poses, "
            f"{self.dropped} keyframes dropped ({100 * self.dropped_fraction:.1f}%); {latency}"
        )


def summarise(
    image_times: dict[int, float], pose_times: dict[int, float], frame_stride: int
) -> StreamTiming:
    """Figures from ``image_times`` and ``pose_times`` (stamp ns -> receipt, seconds on one
    clock): the keyframes are every ``frame_stride``-th image in stamp order from the first;
    a pose counts when its stamp is an image's. The latencies are pose receipt minus image
    receipt, per pose."""
    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    stamps = sorted(image_times)
    keyframes = len(stamps[::frame_stride])
    latencies = [pose_times[s] - image_times[s] for s in stamps if s in pose_times]
    median = p90 = None
    if latencies:
        median = 1e3 * float(np.median(latencies))
        p90 = 1e3 * float(np.quantile(latencies, 0.9))
    return StreamTiming(len(stamps), keyframes, len(latencies), median, p90)


class StreamWatch:
    """Receipt times of the images on ``image_topic`` and the poses on ``pose_topic``, on its
    own rclpy context and thread (``start``, ``stop``)."""

    def __init__(self, image_topic: str, pose_topic: str) -> None:
        self.image_topic, self.pose_topic = image_topic, pose_topic
        self.image_times: dict[int, float] = {}
        self.pose_times: dict[int, float] = {}
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="demo_watch", daemon=True)
        self._error: BaseException | None = None

    def start(self, timeout_s: float = 30.0) -> None:
        """Start watching; RuntimeError when the subscriptions are not up in ``timeout_s``."""
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"the demo's stream watch did not start: {self._error}")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        import time

        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        from msg_bridge.stamp import stamp_to_ns

        context = rclpy.Context()
        try:
            rclpy.init(context=context)
            node = Node("demo_watch", context=context)
            best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)

            def on_image(raw: bytes) -> None:
                self.image_times.setdefault(header_stamp_ns(raw), time.monotonic())

            def on_pose(msg: PoseStamped) -> None:
                self.pose_times.setdefault(stamp_to_ns(msg.header.stamp), time.monotonic())

            node.create_subscription(Image, self.image_topic, on_image, best_effort, raw=True)
            node.create_subscription(PoseStamped, self.pose_topic, on_pose, 100)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
        except BaseException as exc:  # reported by start()
            self._error = exc
            context.try_shutdown()
            return
        self._ready.set()
        try:
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.shutdown()
            node.destroy_node()
            context.try_shutdown()
