"""The tracker node's worker loop: frames from the hand-off slot to published answers.

`TrackingLoop.process` runs on the node's one worker thread (`remote_ros.node_worker`), once
per frame taken from the slot and once per poke (a keyframe pair in flight is done). One pair
at a time it pushes the frame through the Tracker and publishes the answer. With pairs in
flight (`remote_core.pipeline.PairsInFlight`) it pushes the frame to the pairs and publishes
every answer whose pair is done, in order; it waits for the oldest answer only when one pair per
worker is in flight or ``max_frames`` frames wait (the memory bound).

The loop owns the settings and frames it publishes with. A run-time change, reset or initial
pose (`remote_ros.node_pending`) is applied before the next frame, after the answers of the
frames taken before are published with the settings they were taken with; a change of frames
clears ``~/path`` (it never mixes poses of two frames), and every restart starts at the initial
pose of the tracked frame in the frames in force then. An error is never the end of the loop:
one frame's error is counted for that frame, any other is counted as a worker error; both are
logged and named on /diagnostics (`report_values`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from remote_core.frames import FrameCheck
from remote_core.pipeline import PairsInFlight
from remote_core.tracked_pose import TrackedPose, TrackState
from remote_core.tracker import Tracker
from remote_ros.node_decode import DecodedFrame, FrameTag
from remote_ros.node_diagnostics import NodeStats
from remote_ros.node_frames import FrameSetup
from remote_ros.node_log import ThrottledLog, pose_text
from remote_ros.node_outputs import Outputs
from remote_ros.node_params import NodeSettings
from remote_ros.node_pending import Changes, PendingChanges

Taken = tuple[FrameTag, float]
"""A frame's tag and time.perf_counter() when the worker took it from the slot."""


class TrackingLoop:
    """The worker's side of the node (module docstring). ``pairs`` None: one pair at a time.
    ``info`` logs a line; ``log`` throttles warnings."""

    def __init__(
        self,
        tracker: Tracker,
        pairs: PairsInFlight[Taken] | None,
        outputs: Outputs,
        stats: NodeStats,
        settings: NodeSettings,
        log: ThrottledLog,
        info: Callable[[str], object],
    ) -> None:
        self.tracker = tracker
        self.pairs = pairs
        self.outputs = outputs
        self.stats = stats
        self.settings = settings
        self.frames = FrameSetup.from_settings(settings)
        self.pending = PendingChanges()
        self._log = log
        self._info = info
        self._start_pose: np.ndarray | None = None
        """T_world_B of the last initial pose received (None: the initial_pose parameter)."""
        self._lock = threading.Lock()
        self._errors = 0
        self._worker_errors = 0
        self._last_error = ""
        self._most_in_flight = 0

    # -- worker thread ----------------------------------------------------------------------

    def process(self, frame: DecodedFrame | None) -> None:
        """Track and publish one frame (None: a pair in flight is done). A frame's error is
        counted for it; anything else raises (the worker counts it: `on_worker_error`)."""
        pairs = self.pairs
        self._apply_pending()
        if frame is not None:
            taken = time.perf_counter()
            if self.settings.processing_delay:
                time.sleep(self.settings.processing_delay)
            if pairs is None:
                self._finish(
                    frame.tag, taken, lambda: self.tracker.push(frame.rgb, frame.tag.stamp_ns)
                )
            else:
                try:
                    pairs.push(frame.rgb, frame.tag.stamp_ns, (frame.tag, taken))
                except Exception as exc:
                    self._on_frame_error(exc)
                with self._lock:
                    self._most_in_flight = max(self._most_in_flight, pairs.busy)
                while pairs.must_take():
                    self._publish_oldest(pairs)
        if pairs is not None:
            self._publish_answers(pairs, wait=False)

    def on_worker_error(self, exc: Exception) -> None:
        """An error outside any one frame (applying a change, the pairs' schedule): logged,
        counted and named on /diagnostics; the worker goes on with the next frame."""
        kind = type(exc).__name__
        with self._lock:
            self._worker_errors += 1
            self._last_error = f"{kind}: {exc}"
        message = f"internal error in the worker (it goes on): {kind}: {exc}"
        self._log.warn(f"worker {kind}", message)

    def _publish_answers(self, pairs: PairsInFlight[Taken], wait: bool) -> None:
        """Publish the waiting frames' answers in order: all of them (``wait``), or as far as
        their pairs are done."""
        while pairs.waiting and (wait or pairs.oldest_ready()):
            self._publish_oldest(pairs)

    def _publish_oldest(self, pairs: PairsInFlight[Taken]) -> None:
        tag, taken = pairs.oldest_tag
        self._finish(tag, taken, lambda: pairs.take_oldest()[1])

    def _finish(self, tag: FrameTag, taken: float, track: Callable[[], TrackedPose | None]) -> None:
        """Publish what ``track()`` answers for the frame of ``tag`` (taken from the slot at
        ``taken``, perf_counter seconds) and count it; an exception is counted for the frame."""
        settings, frames = self.settings, self.frames
        try:
            answer = track()
            if answer is not None and answer.is_estimate:
                self.outputs.publish(answer, tag.frame_id, frames, settings)
            elif answer is not None and answer.state is TrackState.LOST:
                self.outputs.publish_lost(answer, tag.frame_id, frames, settings)
            processing_s = time.perf_counter() - taken
            self.stats.on_answer(answer, time.monotonic() - tag.received_at, processing_s)
            self._log_answer(answer, frames)
        except Exception as exc:  # a surgical-robot node must outlive any single frame
            self._on_frame_error(exc)

    def _on_frame_error(self, exc: Exception) -> None:
        kind = type(exc).__name__
        self.stats.on_error(kind)
        with self._lock:
            self._errors += 1
            self._last_error = f"{kind}: {exc}"
        self._log.warn(kind, f"internal error on a frame: {kind}: {exc}")

    def _log_answer(self, answer: TrackedPose | None, frames: FrameSetup) -> None:
        if answer is not None and not answer.is_estimate:
            kind = f"{answer.state.value} {answer.reason}"
            self._log.warn(kind, f"{kind}: {answer.detail}")
        elif answer is not None and answer.state is TrackState.INITIALIZED:
            self._info(
                f"first frame (stamp {answer.stamp_ns} ns) is at the initial pose "
                f"{pose_text(frames.tracked_pose(answer.pose))}; tracking from there"
            )

    def _apply_pending(self) -> None:
        """Apply what the executor queued (module docstring). With pairs in flight the frames
        taken before are answered first and the schedule is forked anew after."""
        changes = self.pending.take()
        if not changes:
            return
        if self.pairs is not None:
            self._publish_answers(self.pairs, wait=True)
        try:
            self._apply(changes)
        finally:
            if self.pairs is not None:
                self.pairs.restart_schedule()

    def _apply(self, changes: Changes) -> None:
        settings = changes.settings
        if settings is not None:
            frames = FrameSetup.from_settings(settings)
            if _frames_key(frames) != _frames_key(self.frames):
                self.outputs.clear_path()  # its poses are in the old frames
            self.settings, self.frames = settings, frames
            self.tracker.frame_check = FrameCheck(
                settings.dark_level, settings.bright_level, settings.min_contrast
            )
            self.outputs.resize_path(settings.path_max_size)
        for tracked_pose in changes.resets:
            if tracked_pose is not None:
                self._start_pose = tracked_pose
            self.tracker.reset(self.start_camera_pose())
            self.outputs.clear_path()
            self.stats.on_reset()

    # -- any thread -------------------------------------------------------------------------

    def start_camera_pose(self) -> np.ndarray:
        """T_world_cam of a (re)start in the frames in force: the last initial pose received,
        else the ``initial_pose`` parameter (with ``world_axes``)."""
        if self._start_pose is not None:
            return self.frames.camera_pose(self._start_pose)
        return self.frames.start_camera_pose(self.settings.world_axes, self.settings.initial_pose)

    def report_values(self) -> dict[str, str]:
        """Diagnostics entries: errors (frame and worker) with the last one named, and the
        pairs in flight (now, at most so far), waiting frames and the pixels they hold."""
        pairs = self.pairs
        with self._lock:
            values = {
                "worker_errors": str(self._worker_errors),
                "last_error": self._last_error,
                "pairs_in_flight_max": str(self._most_in_flight),
            }
        if pairs is not None:
            values |= {
                "pairs_in_flight": str(pairs.busy),
                "frames_waiting": str(pairs.waiting),
                "frames_waiting_bytes": str(pairs.held_bytes()),
                "dropped_pair_errors": str(sum(pairs.dropped_errors.values())),
                "last_dropped_pair_error": pairs.last_dropped_error,
            }
        return values

    def error_count(self) -> int:
        """Errors so far, of frames and of the worker."""
        with self._lock:
            return self._errors + self._worker_errors


def _frames_key(frames: FrameSetup) -> tuple[str, str, str, bytes]:
    return frames.world, frames.camera, frames.base, frames.T_base_cam.tobytes()
