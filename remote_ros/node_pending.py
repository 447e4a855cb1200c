"""Changes the executor thread asks of the tracker node's worker, applied between pairs.

A ``ros2 param set`` of a run-time parameter, a ``~/reset`` and a new initial pose arrive on
the executor thread while the worker may have answers in flight. They are queued here and the
worker takes them before its next frame, after publishing every answer taken before (with the
settings those frames were taken with), so a change always applies at a pair boundary.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from remote_ros.node_params import NodeSettings


@dataclass
class Changes:
    """What was queued since the worker last looked."""

    settings: NodeSettings | None = None
    """The newest run-time settings (None: unchanged)."""
    resets: list[np.ndarray | None] = field(default_factory=list)
    """Restarts in order: None for the initial pose, else T_world_B of the tracked frame."""

    def __bool__(self) -> bool:
        return self.settings is not None or bool(self.resets)


class PendingChanges:
    """A thread-safe queue of `Changes` (executor thread in, worker thread out)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._changes = Changes()

    def request_reset(self, tracked_pose: np.ndarray | None) -> None:
        """Restart from ``tracked_pose`` (T_world_B, 4x4) or, None, from the initial pose."""
        with self._lock:
            self._changes.resets.append(tracked_pose)

    def set_settings(self, settings: NodeSettings) -> None:
        """New run-time settings (replacing any not yet taken)."""
        with self._lock:
            self._changes.settings = settings

    def take(self) -> Changes:
        """Everything queued so far (empty `Changes` when nothing was)."""
        with self._lock:
            changes, self._changes = self._changes, Changes()
        return changes
