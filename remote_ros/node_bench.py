"""The tracker node's own per-frame and per-pair work, timed through real rclpy messages.

What ``tracker_node`` does besides running the Tracker, step for step as its code does it:

* per received frame: rclpy's CDR deserialisation of the sensor_msgs/Image, then
  ``image_to_rgb`` and ``check_frame`` in the image callback (every frame is received, also
  the k-1 between keyframes);
* per tracked pair: PoseStamped and Odometry (with covariance) from the 4x4 pose, the bounded
  Path rebuilt from its deque, and the three publishes (serialisation into DDS, no
  subscriber).

``overhead_per_pair_ms`` = ``frame_stride`` x receive + publish: what the node adds to each
pair, to compare with the pipeline's per-pair time.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from numpy.typing import NDArray
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from msg_bridge.image import image_to_rgb, rgb_to_image
from msg_bridge.pose import matrix_to_odometry, matrix_to_pose_stamped
from msg_bridge.stamp import make_header
from msg_bridge.types import rclpy_types
from remote_core.perf.timing import measure
from remote_core.tracker import check_frame
from remote_ros.node_params import PARAMETERS

WORLD_FRAME, CAMERA_FRAME = "odom", "camera"
DEFAULT_PATH_LENGTH = next(p.default for p in PARAMETERS if p.name == "path_max_size")


def node_overhead(
    rgb: NDArray[np.uint8],
    frame_stride: int = 4,
    path_length: int = DEFAULT_PATH_LENGTH,
    repeats: int = 50,
    warmup: int = 5,
) -> dict[str, Any]:
    """Time the node's own work for frames like ``rgb`` (HxWx3 uint8, native size) with a full
    ``path_length``-pose path. Returns JSON-ready timings and ``overhead_per_pair_ms``."""
    types = rclpy_types()
    payload = serialize_message(rgb_to_image(rgb, 1, CAMERA_FRAME, types))

    def receive() -> None:
        check_frame(image_to_rgb(deserialize_message(payload, Image)))

    pose = np.eye(4)
    covariance = np.eye(6) * 1e-4
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("remote_bench_node_overhead", context=context)
        pose_pub = node.create_publisher(PoseStamped, "~/pose", 10)
        odom_pub = node.create_publisher(Odometry, "~/odom", 10)
        path_pub = node.create_publisher(PathMsg, "~/path", 10)
        path: deque = deque(
            (matrix_to_pose_stamped(pose, i, WORLD_FRAME, types) for i in range(path_length)),
            maxlen=path_length,
        )

        def publish() -> None:
            pose_msg = matrix_to_pose_stamped(pose, 2, WORLD_FRAME, types)
            pose_pub.publish(pose_msg)
            odom_pub.publish(
                matrix_to_odometry(pose, 2, WORLD_FRAME, CAMERA_FRAME, types,
                                   pose_covariance=covariance)
            )
            path.append(pose_msg)
            message = PathMsg(header=make_header(2, WORLD_FRAME, types))
            message.poses = list(path)
            path_pub.publish(message)

        received = measure(receive, repeats, warmup)
        published = measure(publish, repeats, warmup)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    per_pair = frame_stride * received.median_ms + published.median_ms
    return {
        "frame_hw": list(rgb.shape[:2]),
        "frame_stride": frame_stride,
        "path_length": path_length,
        "receive_per_frame": received.to_dict(),
        "publish_per_pair": published.to_dict(),
        "overhead_per_pair_ms": round(per_pair, 3),
    }
