"""The tracker node in this test process (issue 22 §5-6, the code review's items 2, 3, 4, 7).

A real `TrackerNode` is configured and activated on its own rclpy context with a tiny random
checkpoint; images go to its image callback as the executor would call it, parameters are set
with ``set_parameters`` (the same callbacks as ``ros2 param set``), and a listener node in the
same process receives what it publishes. The network is wrapped so that a test can make one
pair fail or hold it back, which is how an exception, a run-time change with answers in flight
and really overlapping pairs are brought about deterministically. The DDS multi-process
siblings are in test_tracker_node.py.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from msg_bridge.image import rgb_to_image
from msg_bridge.pose import pose_to_matrix, xyz_quaternion_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.frames import prepare_frame
from remote_core.tracker import Tracker
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.node_harness import tiny_checkpoint
from remote_ros.testing.ros_util import Collector, diagnostic_values, ros_node, spin_until
from remote_ros.tracker_node import TrackerNode

TYPES = rclpy_types()
PERIOD = 50_000_000
START = 2_000_000_000
WAIT_S = 30.0
"""Bound of every wait for the node (a hang fails the test; no timing is asserted)."""


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


class HookedNet:
    """The node's network with a hook before each pair head: ``before_head(index, cur)``
    (index: 0 for the head that starts first; cur: the pair's new frame) may block or raise."""

    def __init__(self, net, before_head: Callable[[int], None]) -> None:
        self.net, self.config = net, net.config
        self.before_head = before_head
        self._count = 0
        self._lock = threading.Lock()

    def encode_frame(self, frame):
        return self.net.encode_frame(frame)

    def pair_head(self, prev, cur, prev_cache, cur_cache):
        with self._lock:
            index, self._count = self._count, self._count + 1
        self.before_head(index, cur)
        return self.net.pair_head(prev, cur, prev_cache, cur_cache)

    def pair_head_detailed(self, prev, cur, prev_cache, cur_cache):
        """The head with uncertainty and flow (what fusion's image check reads), hooked too."""
        with self._lock:
            index, self._count = self._count, self._count + 1
        self.before_head(index, cur)
        return self.net.pair_head_detailed(prev, cur, prev_cache, cur_cache)

    def predict_pair(self, prev, cur, prev_cache=None):
        prev_cache = self.encode_frame(prev) if prev_cache is None else prev_cache
        cur_cache = self.encode_frame(cur)
        return self.pair_head(prev, cur, prev_cache, cur_cache), cur_cache

    def predict_detailed(self, prev, cur, prev_cache=None):
        prev_cache = self.encode_frame(prev) if prev_cache is None else prev_cache
        return self.pair_head_detailed(prev, cur, prev_cache, self.encode_frame(cur))


class HookedNode(TrackerNode):
    """A TrackerNode whose tracker runs `HookedNet`; ``on_tracker`` may change the tracker."""

    def __init__(self, before_head, on_tracker=None, **options) -> None:
        self._before_head, self._on_tracker = before_head, on_tracker
        super().__init__(**options)

    def _load_tracker(self, settings, start_pose):
        tracker, path, metadata, workers = super()._load_tracker(settings, start_pose)
        tracker.model = HookedNet(tracker.model, self._before_head)
        if self._on_tracker is not None:
            self._on_tracker(tracker)
        return tracker, path, metadata, workers


def _no_hook(_index: int, _cur: torch.Tensor) -> None:
    return None


@contextmanager
def running_node(
    checkpoint: Path, *params: tuple[str, object], before_head=_no_hook, on_tracker=None
) -> Iterator[tuple[HookedNode, object, object, dict[str, Collector]]]:
    """A configured, active node (fp32 torch, stride 2, one torch thread) and a listener in
    the same process collecting ~/pose, ~/path and /diagnostics."""
    values = {
        "checkpoint": str(checkpoint),
        "backend": "torch",
        "precision": "fp32",
        "torch_threads": 1,
        "frame_stride": 2,
        "diagnostics_period": 60.0,  # the test publishes one when it wants one
        "qos_check_period": 60.0,
    } | dict(params)
    threads = torch.get_num_threads()
    with ros_node("listener") as (listener, executor):
        node = HookedNode(
            before_head,
            on_tracker,
            context=listener.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
        )
        try:
            node.trigger_configure()
            assert node.configure_error == ""
            node.trigger_activate()
            out = {
                "pose": Collector(listener, PoseStamped, "/remote_tracker/pose"),
                "path": Collector(listener, PathMsg, "/remote_tracker/path"),
                "diagnostics": Collector(listener, DiagnosticArray, "/diagnostics"),
            }
            assert spin_until(executor, lambda: all(c.matched() for c in out.values()), WAIT_S)
            yield node, listener, executor, out
        finally:
            node.close()
            node.destroy_node()
            torch.set_num_threads(threads)


def feed(node: TrackerNode, frames, wait: bool = True) -> None:
    """Hand frames to the node's image callback; ``wait``: until the worker took each one
    (never for its pose), so no frame is replaced in the slot."""
    for rgb, stamp in frames:
        node._on_image(rgb_to_image(rgb, stamp, "camera_optical", TYPES))
        if wait:
            assert _until(lambda: node._slot._item is None), "the worker took no frame"


def _until(condition: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def frames_of(indices) -> list[tuple[np.ndarray, int]]:
    return [(synthetic_frame(i, 72, 96), START + i * PERIOD) for i in indices]


def stamps(collector: Collector) -> list[int]:
    return [stamp_to_ns(m.header.stamp) for m in collector.messages]


def wait_poses(executor, poses: Collector, count: int) -> None:
    got = spin_until(executor, lambda: len(poses.messages) >= count, WAIT_S)
    assert got, f"{len(poses.messages)} of {count} poses: the node stopped publishing"


def diagnostics_now(node: TrackerNode, executor, out) -> tuple[DiagnosticStatus, dict]:
    before = len(out["diagnostics"].messages)
    node._publish_diagnostics()
    assert spin_until(executor, lambda: len(out["diagnostics"].messages) > before, WAIT_S)
    status = out["diagnostics"].messages[-1].status[0]
    return status, diagnostic_values(out["diagnostics"].messages[-1])


def offline(checkpoint: Path, frames, **options) -> list[tuple[int, np.ndarray]]:
    tracker = load_tracker(checkpoint, frame_stride=2, precision="fp32", **options).tracker
    return [(a.stamp_ns, a.pose) for a in tracker.run(frames) if a.is_estimate]


@pytest.mark.parametrize("pair_workers", [1, 2])
def test_an_error_in_a_pair_or_in_the_worker_is_reported_and_publishing_goes_on(
    checkpoint: Path, pair_workers: int
) -> None:
    """Review item 2: the second pair's head raises once (that frame's error), then a reset
    raises once (an error outside any frame, which used to end the worker thread)."""

    frames = frames_of(range(7))
    failing_mean = float(prepare_frame(frames[4][0], (64, 64), None).mean())
    failed = []

    def before_head(_index: int, cur: torch.Tensor) -> None:
        if not failed and abs(float(cur.mean()) - failing_mean) < 1e-7:
            failed.append(True)
            raise RuntimeError("pair head failed on purpose")

    broken_reset = []

    def on_tracker(tracker: Tracker) -> None:
        reset = tracker.reset

        def reset_once(*args, **kwargs):
            if not broken_reset:
                broken_reset.append(True)
                raise RuntimeError("reset failed on purpose")
            return reset(*args, **kwargs)

        tracker.reset = reset_once

    params = [("pair_workers", pair_workers)]
    with running_node(checkpoint, *params, before_head=before_head, on_tracker=on_tracker) as (
        node,
        _listener,
        executor,
        out,
    ):
        feed(node, frames)
        wait_poses(executor, out["pose"], 3)  # frames 0, 2, then 5 pairs with 2: 4 failed
        assert stamps(out["pose"]) == [START + i * PERIOD for i in (0, 2, 5)]
        status, values = diagnostics_now(node, executor, out)
        assert status.level == DiagnosticStatus.ERROR
        assert "RuntimeError: pair head failed on purpose" in status.message
        assert values["errors"] == "1" and values["bad_RuntimeError"] == "1"

        node._on_reset(Trigger.Request(), Trigger.Response())
        assert _until(lambda: bool(broken_reset))
        feed(node, frames_of(range(7, 11)))
        wait_poses(executor, out["pose"], 5)  # the worker goes on (the track was not reset)
        assert stamps(out["pose"])[3:5] == [START + 7 * PERIOD, START + 9 * PERIOD]
        status, values = diagnostics_now(node, executor, out)
        assert status.level == DiagnosticStatus.ERROR
        assert values["worker_errors"] == "1"
        assert values["last_error"] == "RuntimeError: reset failed on purpose"
        assert "reset failed on purpose" in status.message
        assert node._worker.alive
        _, values = diagnostics_now(node, executor, out)
        assert values["worker_errors"] == "1"  # reported once, then the level is judged anew


def test_a_run_time_frame_change_applies_after_the_answers_in_flight(checkpoint: Path) -> None:
    """Review item 3: two pairs are held back while world_frame changes; their answers are
    published in the old world, later ones in the new; no path mixes the two."""
    release = threading.Event()

    def before_head(index: int, _cur: torch.Tensor) -> None:
        if index < 2:
            release.wait(WAIT_S)

    with running_node(checkpoint, ("pair_workers", 2), before_head=before_head) as (
        node,
        _listener,
        executor,
        out,
    ):
        feed(node, frames_of(range(5)))  # frame 0 at once; the pairs to 2 and 4 held
        wait_poses(executor, out["pose"], 1)
        result = node.set_parameters([Parameter("world_frame", value="map")])[0]
        assert result.successful
        release.set()
        feed(node, frames_of(range(5, 9)))
        wait_poses(executor, out["pose"], 5)
        frame_ids = [m.header.frame_id for m in out["pose"].messages]
        assert frame_ids == ["world", "world", "world", "map", "map"]
        assert spin_until(executor, lambda: len(out["path"].messages) >= 5, WAIT_S)
        for path in out["path"].messages:
            assert {p.header.frame_id for p in path.poses} == {path.header.frame_id}
        assert [len(p.poses) for p in out["path"].messages] == [1, 2, 3, 1, 2]


@pytest.mark.parametrize("pair_workers", [1, 2])
def test_a_reset_after_a_run_time_base_change_starts_at_the_initial_pose(
    checkpoint: Path, pair_workers: int
) -> None:
    """Review item 3: with base_frame and camera_to_base set at run time, ~/reset starts the
    tracked frame (now the base) at the initial_pose parameter."""
    initial = [0.5, -0.25, 1.0, 0.2, -0.1, 0.3, 0.9]
    initial[3:] = list(np.asarray(initial[3:]) / np.linalg.norm(initial[3:]))
    camera_to_base = [0.02, 0.0, 0.1, 0.0, 0.7071068, 0.0, 0.7071068]
    params = [("pair_workers", pair_workers), ("initial_pose", initial)]
    with running_node(checkpoint, *params) as (node, _listener, executor, out):
        feed(node, frames_of(range(3)))
        wait_poses(executor, out["pose"], 2)
        np.testing.assert_allclose(
            pose_to_matrix(out["pose"].messages[0]), xyz_quaternion_to_matrix(initial), atol=1e-9
        )
        changed = node.set_parameters(
            [
                Parameter("base_frame", value="tool0"),
                Parameter("camera_to_base", value=camera_to_base),
            ]
        )
        assert all(r.successful for r in changed)
        node._on_reset(Trigger.Request(), Trigger.Response())
        feed(node, frames_of(range(3, 4)))
        wait_poses(executor, out["pose"], 3)
        first_after = pose_to_matrix(out["pose"].messages[2])
        np.testing.assert_allclose(first_after, xyz_quaternion_to_matrix(initial), atol=1e-9)
        _, values = diagnostics_now(node, executor, out)
        assert values["tracked_frame"] == "tool0"


def test_two_pairs_really_overlap_in_the_node_with_an_estimated_period(checkpoint: Path) -> None:
    """Review item 7, the fast sibling of the DDS test: frames are sent without waiting for
    poses; the first pair's head blocks until the second pair's head starts, so the answers
    can only come if two pairs are in flight at once. No frame_period: it is estimated."""
    second_started = threading.Event()
    overlapped = []

    def before_head(index: int, _cur: torch.Tensor) -> None:
        if index == 0:
            overlapped.append(second_started.wait(WAIT_S))
        elif index == 1:
            second_started.set()

    frames = frames_of(range(9))
    expected = offline(checkpoint, frames)
    with running_node(checkpoint, ("pair_workers", 2), before_head=before_head) as (
        node,
        _listener,
        executor,
        out,
    ):
        feed(node, frames)
        wait_poses(executor, out["pose"], len(expected))
        _, values = diagnostics_now(node, executor, out)
    assert overlapped == [True]
    assert int(values["pairs_in_flight_max"]) >= 2
    assert values["frame_period_s"] == f"{PERIOD * 1e-9:.6f}"
    assert stamps(out["pose"]) == [s for s, _ in expected]
    for msg, (_, pose) in zip(out["pose"].messages, expected, strict=True):
        np.testing.assert_allclose(pose_to_matrix(msg), pose, atol=1e-6)


def test_waiting_frames_stay_within_max_frames_while_a_pair_is_stuck(checkpoint: Path) -> None:
    """Review item 4: the first pair is held while the lens is covered; the worker stops
    taking frames at ``max_frames`` waiting (newer ones are dropped in the slot and counted),
    so the pixels held stay bounded; once the pair is done, tracking goes on."""
    release = threading.Event()

    def before_head(index: int, _cur: torch.Tensor) -> None:
        if index == 0:
            release.wait(WAIT_S)

    height, width = 240, 320
    covered = np.zeros((height, width, 3), np.uint8)
    with running_node(checkpoint, ("pair_workers", 2), before_head=before_head) as (
        node,
        _listener,
        executor,
        out,
    ):
        pairs = node._loop.pairs
        feed(node, [(synthetic_frame(i, height, width), START + i * PERIOD) for i in range(3)])
        for i in range(3, 80):
            feed(node, [(covered, START + i * PERIOD)], wait=False)
            # Until the worker took it, or stopped taking frames (the bound).
            assert _until(lambda: node._slot._item is None or pairs.waiting >= pairs.max_frames)
            assert pairs.waiting <= pairs.max_frames + 1
            held_at_most = (pairs.max_frames + 1) * (covered.nbytes + 3 * 64 * 64 * 4)
            assert pairs.held_bytes() <= held_at_most
        _, values = diagnostics_now(node, executor, out)
        assert int(values["dropped"]) > 0
        assert int(values["frames_waiting"]) == pairs.max_frames  # the oldest is being taken
        release.set()
        feed(node, [(synthetic_frame(i, height, width), START + i * PERIOD) for i in range(80, 87)])
        wait_poses(executor, out["pose"], 3)


def test_the_node_pairs_frames_by_its_keyframe_rule_parameters(checkpoint: Path) -> None:
    """keyframe_motion_px / keyframe_max_span reach the node's tracker: with a motion the
    sliding camera never makes, every keyframe comes at the latest span (5 frame periods, not
    the stride 2), as offline with the same options; /diagnostics names the rule."""
    frames = frames_of(range(16))
    rule = {"keyframe_motion_px": 1000.0, "keyframe_max_span": 5}
    expected = offline(checkpoint, frames, **rule)
    assert [(s - START) // PERIOD for s, _ in expected] == [0, 5, 10, 15]
    with running_node(checkpoint, *rule.items()) as (node, _listener, executor, out):
        feed(node, frames)
        wait_poses(executor, out["pose"], len(expected))
        _, values = diagnostics_now(node, executor, out)
    assert stamps(out["pose"]) == [s for s, _ in expected]
    assert (
        values["keyframe_rule"]
        == "keyframes at 1000 px of image motion, frames 2 to 5 after the last"
    )
    # The test checkpoint has no covariance calibration: /diagnostics says what that means.
    assert values["covariance_calibration"] == "none (the filter's variance, pairs independent)"
