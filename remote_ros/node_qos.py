"""QoS of the tracker node: the image subscription matches the publishers' reliability, as
``ros2 bag record`` does; the outputs are reliable (`OUTPUT_QOS`).

A RELIABLE subscription never matches a BEST_EFFORT publisher, and a BEST_EFFORT subscription
to a RELIABLE publisher of large images loses most frames over UDP (docs/node.md, "Large
images"). So in ``auto`` mode the subscription is RELIABLE when every publisher on the topic is
reliable, and BEST_EFFORT when any is best effort or none is known yet; the node re-checks the
publishers periodically and re-creates the subscription when the choice changes.
"""

from __future__ import annotations

from collections.abc import Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo


def choose_reliability(mode: str, publishers: Iterable[TopicEndpointInfo]) -> ReliabilityPolicy:
    """The image subscription's reliability for ``mode`` (auto|reliable|best_effort)."""
    if mode == "reliable":
        return ReliabilityPolicy.RELIABLE
    if mode == "best_effort":
        return ReliabilityPolicy.BEST_EFFORT
    policies = [info.qos_profile.reliability for info in publishers]
    if policies and all(policy == ReliabilityPolicy.RELIABLE for policy in policies):
        return ReliabilityPolicy.RELIABLE
    return ReliabilityPolicy.BEST_EFFORT


def image_qos(reliability: ReliabilityPolicy, depth: int) -> QoSProfile:
    """Keep-last ``depth``, volatile (matches volatile and transient-local publishers)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=DurabilityPolicy.VOLATILE,
    )


def reliability_name(reliability: ReliabilityPolicy) -> str:
    """``reliable`` or ``best_effort``."""
    return "reliable" if reliability == ReliabilityPolicy.RELIABLE else "best_effort"


OUTPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""~/pose, ~/path, ~/odom, /diagnostics: reliable, volatile, keep last 10 (rclpy's default
profile, spelled out: a reliable writer reaches reliable and best-effort readers alike)."""

CAMERA_INFO_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
"""The camera_info subscription: only the newest message matters."""
