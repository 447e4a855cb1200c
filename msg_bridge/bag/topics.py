"""Topic names, frame ids and QoS profiles of the bags `remote convert` writes (bags/README.md)."""

from __future__ import annotations

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_IMAGE_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
GROUND_TRUTH_TOPIC = "/ground_truth/pose"

CUSTOM_DATA_PREFIX = "remote."
"""Prefix of the keys `remote convert` writes into metadata.yaml's custom_data."""

CAMERA_FRAME = "camera_optical"
WORLD_FRAME = "world"

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED_TYPE = "geometry_msgs/msg/PoseStamped"
POSE_TYPES = (
    POSE_STAMPED_TYPE,
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)
"""Message types the bag reader accepts on the pose topic (all carry a header and a pose)."""

# rmw's "infinite" duration, as rosbag2 writes it into metadata.yaml.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def offered_qos(depth: int) -> Qos:
    """Reliable, volatile, keep-last ``depth``: what a camera driver typically offers.

    Reliable is the offer every subscriber can match (best-effort subscribers included), so
    `ros2 bag play`, which republishes with the recorded offer, reaches any subscriber.
    """
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )
