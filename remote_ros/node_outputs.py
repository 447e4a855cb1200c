"""What the tracker node publishes for each answer: pose, path, odometry and TF.

Pose semantics (docs/node.md, "Outputs"):

- **Covariance.** The tracker's fused pose covariance (``TrackedPose.covariance``: each chained
  pair's fused variance carried along the chain with the pair errors' correlation,
  `remote_core.pose_covariance`) as position and rotation errors of B along the world axes
  (`remote_core.pose_covariance.world_covariance`), plus the floor on the diagonal. Where the
  tracker gives none (no pair variance: fusion off with a network without an uncertainty
  head), a random walk from parameters: diagonal, ``floor + n * per_pair`` (position m^2 on
  x y z, orientation rad^2 about x y z), n the pairs chained since the start or reset. The
  floor keeps the first pose's covariance above 0 (0 reads as certainty to a filter).
- **Twist**, in the tracked frame B (REP-105 odometry: the child frame): from the last pair,
  ``log(inv(T_anchor_B) @ T_B) / dt`` (v m/s, w rad/s), with variance ``(floor + per_pair) /
  dt^2``; when there is no pair (the first pose) it is unknown: zero with
  ``UNKNOWN_TWIST_VARIANCE``.
- **Lost** (``publish_when_lost``): ``held_pose`` publishes the held pose on ``~/odom`` with
  ``LOST_VARIANCE`` on the diagonal and an unknown twist, ``null_pose`` the identity with the
  same (rtabmap's convention), ``none`` nothing. ``~/pose``, ``~/path`` and /tf are not published
  while lost: a TF listener sees the transform age instead of a wrong one.

Every message carries the stamp of the image it was computed from. The publishers are lifecycle
publishers (pose, path, odometry) and TF publishers that the node only uses while active.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.lifecycle import LifecycleNode

from msg_bridge.pose import (
    matrix_to_odometry,
    matrix_to_pose_stamped,
    matrix_to_transform_stamped,
)
from msg_bridge.stamp import make_header
from msg_bridge.types import MessageTypes
from remote_core.geometry import quat_log, rot_to_quat
from remote_core.pose_covariance import world_covariance
from remote_core.tracked_pose import TrackedPose
from remote_ros.node_frames import FrameSetup
from remote_ros.node_params import NodeSettings
from remote_ros.node_qos import OUTPUT_QOS
from remote_ros.node_tf import TfOutput

LOST_VARIANCE = 9999.0
"""Pose variance (per axis) of a lost-state odometry message (rtabmap's value)."""


def published_covariance(
    answer: TrackedPose, T_base_cam: np.ndarray, settings: NodeSettings
) -> np.ndarray:
    """6x6 covariance (x, y, z, rot x, rot y, rot z) of the answer's pose of B: the fused one
    (module docstring) or, without it, the random walk of `pose_covariance`."""
    if answer.covariance is None:
        return pose_covariance(answer.chain_length, settings)
    floor = [settings.position_variance_floor] * 3 + [settings.orientation_variance_floor] * 3
    world = world_covariance(answer.covariance, answer.pose, T_base_cam)
    return 0.5 * (world + world.T) + np.diag(floor)


def pose_covariance(chain_length: int, settings: NodeSettings) -> np.ndarray:
    """6x6 covariance (x, y, z, rot x, rot y, rot z) after ``chain_length`` chained pairs."""
    position = settings.position_variance_floor + chain_length * settings.position_variance_per_pair
    rotation = (
        settings.orientation_variance_floor + chain_length * settings.orientation_variance_per_pair
    )
    return np.diag([position] * 3 + [rotation] * 3)


def twist_of(
    answer: TrackedPose, T_base_cam: np.ndarray, settings: NodeSettings
) -> tuple[np.ndarray, np.ndarray] | None:
    """(twist [vx vy vz wx wy wz] in B, 6x6 covariance) from the answer's pair; None without one.

    The relative motion of B over the pair is X @ relative @ inv(X) (X = T_base_cam); the twist
    is its translation and rotation vector over the pair's duration.
    """
    if answer.relative is None or answer.anchor_stamp_ns is None:
        return None
    dt = (answer.stamp_ns - answer.anchor_stamp_ns) * 1e-9
    if dt <= 0:
        return None
    motion = T_base_cam @ answer.relative @ np.linalg.inv(T_base_cam)
    rotation_vector = 2.0 * quat_log(rot_to_quat(motion[:3, :3]))
    twist = np.concatenate([motion[:3, 3], rotation_vector]) / dt
    linear = (settings.position_variance_floor + settings.position_variance_per_pair) / dt**2
    angular = (settings.orientation_variance_floor + settings.orientation_variance_per_pair) / dt**2
    return twist, np.diag([linear] * 3 + [angular] * 3)


class Outputs:
    """The node's pose, path, odometry and TF publishers and the bounded path they share."""

    def __init__(self, node: LifecycleNode, types: MessageTypes, settings: NodeSettings) -> None:
        self._node = node
        self._types = types
        self._lock = threading.Lock()
        self._pose_pub = node.create_lifecycle_publisher(PoseStamped, "~/pose", OUTPUT_QOS)
        self._path_pub = node.create_lifecycle_publisher(PathMsg, "~/path", OUTPUT_QOS)
        self._odom_pub = node.create_lifecycle_publisher(Odometry, "~/odom", OUTPUT_QOS)
        self.tf = TfOutput(node)
        self._path: deque[PoseStamped] = deque(maxlen=settings.path_max_size)
        self._sent_extrinsic: tuple | None = None
        self.active = False
        """Set by the node's activate/deactivate (`set_active`); nothing is published while
        False."""

    def close(self) -> None:
        """Destroy every publisher (lifecycle cleanup)."""
        for publisher in (self._pose_pub, self._path_pub, self._odom_pub):
            self._node.destroy_lifecycle_publisher(publisher)
        self.tf.close()

    def clear_path(self) -> None:
        with self._lock:
            self._path.clear()

    def resize_path(self, size: int) -> None:
        """Keep at most ``size`` poses from now on (the newest ones stay)."""
        with self._lock:
            if self._path.maxlen != size:
                self._path = deque(self._path, maxlen=size)

    def set_active(self, active: bool) -> None:
        """Start or stop publishing; on activation the extrinsic goes out again with the next
        pose."""
        self.active = active
        self._sent_extrinsic = None

    def _send_extrinsic(self, frames: FrameSetup, image_frame: str, stamp_ns: int) -> None:
        """base_frame -> camera_frame on /tf_static when it is new or changed (latched, so
        late subscribers get it too); nothing without a base frame."""
        camera = frames.camera_frame(image_frame)
        key = (frames.base, camera, frames.T_base_cam.tobytes())
        if not frames.base or key == self._sent_extrinsic:
            return
        self.tf.send_static(
            matrix_to_transform_stamped(
                frames.T_base_cam, stamp_ns, frames.base, camera, self._types
            )
        )
        self._sent_extrinsic = key

    def publish(
        self, answer: TrackedPose, image_frame: str, frames: FrameSetup, settings: NodeSettings
    ) -> None:
        """Pose, odometry, path and TF of an estimate (INITIALIZED or TRACKING)."""
        if not self.active:
            return
        T_world_B = frames.tracked_pose(answer.pose)
        child = frames.tracked_frame(image_frame)
        stamp, world = answer.stamp_ns, frames.world
        pose_msg = matrix_to_pose_stamped(T_world_B, stamp, world, self._types)
        twist = twist_of(answer, frames.T_base_cam, settings)
        self._pose_pub.publish(pose_msg)
        self._odom_pub.publish(
            matrix_to_odometry(
                T_world_B,
                stamp,
                world,
                child,
                self._types,
                pose_covariance=published_covariance(answer, frames.T_base_cam, settings),
                twist=None if twist is None else twist[0],
                twist_covariance=None if twist is None else twist[1],
            )
        )
        if settings.publish_tf:
            self._send_extrinsic(frames, image_frame, stamp)
            self.tf.send([matrix_to_transform_stamped(T_world_B, stamp, world, child, self._types)])
        with self._lock:
            self._path.append(pose_msg)
            # Converting the bounded path costs ~5 us per pose (docs/benchmarks.md, node
            # overhead): only when someone would receive it (a volatile topic: no one else could).
            if self._path_pub.get_subscription_count() > 0:
                path = PathMsg(header=make_header(stamp, world, self._types))
                path.poses = list(self._path)
                self._path_pub.publish(path)

    def publish_lost(
        self, answer: TrackedPose, image_frame: str, frames: FrameSetup, settings: NodeSettings
    ) -> None:
        """The ``publish_when_lost`` message for a LOST answer (held or null pose, or none)."""
        if not self.active or settings.publish_when_lost == "none":
            return
        pose = frames.tracked_pose(answer.pose)
        if settings.publish_when_lost == "null_pose":
            pose = np.eye(4)
        message: Odometry = matrix_to_odometry(
            pose,
            answer.stamp_ns,
            frames.world,
            frames.tracked_frame(image_frame),
            self._types,
            pose_covariance=np.eye(6) * LOST_VARIANCE,
        )
        self._odom_pub.publish(message)
