"""The tracker node's log helpers: one line per kind of problem per interval, poses as text."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from msg_bridge.pose import matrix_to_pose
from msg_bridge.types import rclpy_types

LOG_INTERVAL_S = 5.0
"""Seconds between two log lines about the same kind of problem."""


class ThrottledLog:
    """``warn(kind, message)`` logs through ``warning`` unless the same kind was logged in the
    last LOG_INTERVAL_S (thread-safe: the executor and the worker both warn)."""

    def __init__(self, warning: Callable[[str], object]) -> None:
        self._warning = warning
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(kind, -LOG_INTERVAL_S) < LOG_INTERVAL_S:
                return
            self._last[kind] = now
        self._warning(message)


def pose_text(T: np.ndarray) -> str:
    """A pose as ``x y z (m), qx qy qz qw``, ROS order, for the log."""
    pose = matrix_to_pose(T, rclpy_types())
    p, q = pose.position, pose.orientation
    return f"[{p.x:.4f} {p.y:.4f} {p.z:.4f} m, q {q.x:.4f} {q.y:.4f} {q.z:.4f} {q.w:.4f}]"
