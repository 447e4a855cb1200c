"""Fuzz tracker_node over real DDS with hundreds of malformed and hostile images (issue 8).

The node runs in its own process (as ``ros2 run`` starts it); this process publishes the plan of
remote_ros/testing/node_fuzz.py: valid frames of a sliding camera interleaved with messages that
must be rejected and frames that are decodable but hostile (black, saturated, tiny, odd shapes,
stamps duplicated, backwards, far off). The node must stay up, reject and count every bad message by
kind, answer every decodable frame exactly as an offline Tracker does (so hostile frames never
corrupt the trajectory), log each kind of problem rate-limited, and never publish a non-finite
position or a non-unit quaternion.
"""

from __future__ import annotations

import math
import re
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from msg_bridge.pose import pose_to_matrix
from msg_bridge.stamp import stamp_to_ns
from remote_core.tracked_pose import TrackState
from remote_ros.node_diagnostics import NodeStats
from remote_ros.testing.node_fuzz import (
    REJECTED_KINDS,
    build_plan,
    offline_answers,
    outcome_of,
    rejected_by_class,
    run_plan,
    tracked_frames,
)
from remote_ros.testing.node_harness import (
    NodeLink,
    output_problems,
    start_tracker_node,
)
from remote_ros.testing.ros_util import ros_node, stop
from remote_ros.tracker_node import LOG_INTERVAL_S

ROUNDS = 2


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint_file: Path) -> Path:
    return tiny_checkpoint_file


def test_the_plan_holds_every_hostile_kind_with_its_expected_rejection() -> None:
    plan = build_plan(rounds=1)
    outcomes = {step.kind: set() for step in plan}
    for step in plan:
        outcomes[step.kind].add(step.outcome)
    assert set(REJECTED_KINDS) <= set(outcomes)
    assert outcomes["short_data"] == outcomes["absurd_aspect"] == {"TruncatedImageError"}
    for kind in ("step_below_row", "empty_0x0", "zero_height", "absurd_size"):
        assert outcomes[kind] == {"ImageSizeError"}, kind
    for kind in ("unknown_encoding", "float32_nan", "unsupported_encoding"):
        assert outcomes[kind] == {"UnsupportedEncodingError"}, kind
    for kind in ("tiny_1x1", "wide_1x3000", "tall_3000x1"):
        assert outcomes[kind] == {"ImageGeometryError"}, kind
    assert all(outcome_of(step.msg) == step.outcome for step in plan)
    assert sum(not step.tracked for step in plan) >= 100


def reason_counts(answers: list) -> Counter[str]:
    """The per-reason diagnostics counters an offline run of the same frames gives."""
    stats = NodeStats(rate_warning_ratio=0.5)
    for answer in answers:
        stats.on_answer(answer, 0.0, 0.0)
    return stats.by_reason


def test_hostile_images_in_process_are_counted_and_the_valid_frames_tracked(
    checkpoint: Path,
) -> None:
    """The DDS test's logic (one round of the plan) with the node in this process
    (`node_in_process.py`): every message accounted for by kind, the offline tracker's poses."""
    from node_in_process import tracker_node_in_process

    plan = build_plan(rounds=1)
    answers = offline_answers(checkpoint, plan, frame_stride=1)
    expected = [(a.stamp_ns, a.pose) for a in answers if a is not None and a.is_estimate]
    params = ("frame_stride:=1", "diagnostics_period:=0.1")
    with tracker_node_in_process(checkpoint, *params) as (_node, link):
        assert link.wait_ready()
        run_plan(link, plan, answers)
        assert link.wait_settled(), link.values()
        assert link.wait_for(lambda: len(link.poses.messages) >= len(expected), 60.0)
        assert link.wait_for(lambda: link.count("published") == len(expected), 60.0)
        values = link.values()
    tracked = len(tracked_frames(plan))
    assert (int(values["received"]), int(values["processed"])) == (len(plan), tracked)
    assert values["dropped"] == "0" and values["errors"] == "0", values
    for kind, count in rejected_by_class(plan).items():
        assert int(values[f"bad_{kind}"]) == count, (kind, values)
    for name, count in reason_counts(answers).items():
        assert int(values[name]) == count, (name, values)
    got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in link.poses.messages]
    assert [s for s, _ in got] == [s for s, _ in expected]
    for (_, pose), (_, want) in zip(got, expected, strict=True):
        np.testing.assert_allclose(pose, want, atol=1e-6)
    checked, problems = output_problems(link)
    assert problems == [] and checked >= 3 * len(expected)


@pytest.mark.slow  # in-process sibling: the test above
@pytest.mark.e2e
def test_node_survives_hostile_images_and_tracks_the_valid_frames(checkpoint: Path) -> None:
    proc = start_tracker_node(checkpoint, "frame_stride:=1", "diagnostics_period:=0.1")
    try:
        plan = build_plan(rounds=ROUNDS)  # while the node starts
        answers = offline_answers(checkpoint, plan, frame_stride=1)
        expected = [(a.stamp_ns, a.pose) for a in answers if a is not None and a.is_estimate]
        states = Counter(a.state for a in answers if a is not None)
        assert states[TrackState.REJECTED] >= 6 * ROUNDS
        assert states[TrackState.OUT_OF_ORDER] >= 5 * ROUNDS
        assert states[TrackState.REANCHORED] >= 2 * ROUNDS
        with ros_node("fuzz_test") as (node, executor):
            link = NodeLink(node, executor)
            assert link.wait_ready(), f"node did not come up: {stop(proc)[1]}"
            began = time.monotonic()
            run_plan(link, plan, answers)
            assert link.wait_settled(), link.values()
            assert link.wait_for(lambda: len(link.poses.messages) >= len(expected), 10.0)
            link.spin(0.5)
            elapsed = time.monotonic() - began
            values = link.values()
            assert proc.poll() is None, "the node died"
    finally:
        code, log = stop(proc, signal.SIGINT)
    assert code == 0 and "Traceback" not in log, log

    # Every message is accounted for: rejected by kind, or processed; nothing dropped.
    tracked = len(tracked_frames(plan))
    assert int(values["received"]) == len(plan)
    assert int(values["processed"]) == tracked
    assert values["dropped"] == "0" and values["errors"] == "0", values
    rejected = rejected_by_class(plan)
    assert int(values["bad"]) == sum(rejected.values()) == len(plan) - tracked
    for kind, count in rejected.items():
        assert int(values[f"bad_{kind}"]) == count, (kind, values)
    for name, count in reason_counts(answers).items():
        assert int(values[name]) == count, (name, values)

    # The node's poses are the offline tracker's: same frames, same poses.
    got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in link.poses.messages]
    assert [s for s, _ in got] == [s for s, _ in expected]
    for (_, pose), (_, want) in zip(got, expected, strict=True):
        np.testing.assert_allclose(pose, want, atol=1e-6)
    assert int(values["published"]) == len(expected)
    checked, problems = output_problems(link)
    assert problems == [] and checked >= 3 * len(expected)

    # Each kind of problem is logged, at most once per LOG_INTERVAL_S.
    most = math.ceil(elapsed / LOG_INTERVAL_S) + 1
    for kind in rejected:
        lines = re.findall(rf"image message rejected \({kind}\)", log)
        assert 1 <= len(lines) <= most, (kind, len(lines), most)
    for kind in (
        "rejected dark",
        "rejected saturated",
        "rejected uniform",
        "out_of_order time_jump",
        "out_of_order stale",
        "rejected size_change",
        "reanchored size_change",
    ):
        lines = re.findall(rf"\]: {kind}: ", log)
        assert 1 <= len(lines) <= most, (kind, len(lines), most, log[-3000:])
