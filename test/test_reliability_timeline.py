"""Hostile and broken stamps: one far-off stamp never hijacks the time line (remote_core.stamps).

The tracker once took a single frame stamped far in the future as its newest stamp, so every later
frame was out of order until a reset. Now a jump counts only when the next frame confirms it.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from remote_core.models import build_model, get_config
from remote_core.stamps import (
    NS_PER_S,
    FramePeriodEstimator,
    StampTimeline,
    StampVerdict,
    jump_limit_ns,
)
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker
from remote_ros.testing.frame_publisher import synthetic_frame

PERIOD = 50_000_000  # 20 Hz
START = 7 * NS_PER_S
FAR_FUTURE = START + 3600 * NS_PER_S
LIMIT = NS_PER_S


def verdicts(stamps: list[int], limit_ns: int = LIMIT) -> list[str]:
    timeline = StampTimeline()
    return [timeline.step(stamp, limit_ns).verdict.value for stamp in stamps]


def test_timeline_holds_a_single_jump_until_the_next_stamp_confirms_it() -> None:
    t = [START + i * PERIOD for i in range(6)]
    assert verdicts([t[0], t[1], t[1], t[0], t[2]]) == ["next", "next", "stale", "stale", "next"]
    # One hostile stamp far ahead, then the stream carries on: only that stamp is lost.
    assert verdicts([t[0], t[1], FAR_FUTURE, t[2], t[3]]) == [
        "next", "next", "held", "next", "next",
    ]  # fmt: skip
    # The same stamp twice is no confirmation; a later one is.
    assert verdicts([t[0], FAR_FUTURE, FAR_FUTURE, t[1]]) == ["next", "held", "held", "next"]
    assert verdicts([t[0], FAR_FUTURE, FAR_FUTURE + PERIOD, FAR_FUTURE + 2 * PERIOD]) == [
        "next", "held", "jumped", "next",
    ]  # fmt: skip
    # Back in time (a restarted bag): a stray old stamp is held, two in a row are a new time line.
    late = t[5] + 10 * NS_PER_S
    assert verdicts([late, t[0], late + PERIOD]) == ["next", "held", "next"]
    assert verdicts([late, t[0], t[1], t[2]]) == ["next", "held", "jumped", "next"]
    # A stamp far before the held one drops it and is held in its place.
    assert verdicts([late, t[3], t[0], t[1]]) == ["next", "held", "held", "jumped"]


def test_timeline_step_reports_the_jump_and_restarts() -> None:
    timeline = StampTimeline()
    timeline.step(START, LIMIT)
    held = timeline.step(START - 30 * NS_PER_S, LIMIT)
    assert (held.verdict, held.jump_ns) == (StampVerdict.HELD, -30 * NS_PER_S)
    jumped = timeline.step(START - 30 * NS_PER_S + PERIOD, LIMIT)
    assert (jumped.verdict, jumped.jump_ns) == (StampVerdict.JUMPED, -30 * NS_PER_S)
    assert timeline.last_ns == START - 30 * NS_PER_S + PERIOD
    timeline.restart()
    assert timeline.step(0, LIMIT).verdict is StampVerdict.NEXT and timeline.last_ns == 0
    assert jump_limit_ns(None, 10) == NS_PER_S
    assert jump_limit_ns(PERIOD, 10) == NS_PER_S and jump_limit_ns(PERIOD, 100) == 100 * PERIOD


def test_period_estimate_survives_a_future_stamp_and_follows_the_camera_after_it() -> None:
    estimator = FramePeriodEstimator(window=9)
    stamps = [START + i * PERIOD for i in range(10)]
    for stamp in stamps:
        estimator.observe(stamp)
    estimator.observe(FAR_FUTURE)
    assert estimator.period_ns == PERIOD
    # The camera slows to 10 Hz after the hostile stamp; the estimate must follow it.
    for i in range(1, 12):
        estimator.observe(stamps[-1] + i * 2 * PERIOD)
    assert estimator.period_ns == 2 * PERIOD


def test_period_estimate_of_a_camera_slower_than_one_frame_per_second() -> None:
    estimator = FramePeriodEstimator()
    for i in range(4):
        estimator.observe(START + i * 2 * NS_PER_S)
    assert estimator.period_ns == 2 * NS_PER_S


@pytest.fixture(scope="module")
def model() -> Iterator[torch.nn.Module]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield build_model(get_config("remote", input_size=(64, 64))).eval()
    torch.set_num_threads(threads)


def frame(i: int) -> np.ndarray:
    return synthetic_frame(i, 48, 64)


def stamp(i: int) -> int:
    return START + i * PERIOD


def test_one_frame_far_in_the_future_costs_that_frame_only(model) -> None:
    reference = Tracker(model, frame_stride=2)
    want = [reference.push(frame(i), stamp(i)) for i in range(7)]
    tracker = Tracker(model, frame_stride=2)
    got = [tracker.push(frame(i), stamp(i)) for i in range(3)]
    hostile = tracker.push(frame(3), FAR_FUTURE)
    assert hostile.state is TrackState.OUT_OF_ORDER and hostile.reason == "time_jump"
    assert "+3599.900 s" in hostile.detail
    got += [tracker.push(frame(i), stamp(i)) for i in range(3, 7)]
    assert [a and a.state for a in got] == [a and a.state for a in want]
    for mine, theirs in zip(got, want, strict=True):
        if theirs is not None:
            np.testing.assert_allclose(mine.pose, theirs.pose, atol=1e-9)
    assert got[-1].state is TrackState.TRACKING


def test_a_bag_played_again_without_reset_resumes_tracking_with_the_pose_held(model) -> None:
    tracker = Tracker(model, frame_stride=1)
    first = list(tracker.run((frame(i), stamp(i)) for i in range(30, 33)))
    held = first[-1].pose
    # The stamps start over 1.6 s earlier (the player was restarted from the bag's start).
    again = [tracker.push(frame(i), stamp(i)) for i in range(0, 3)]
    assert [a.state for a in again] == [
        TrackState.OUT_OF_ORDER, TrackState.REANCHORED, TrackState.TRACKING,
    ]  # fmt: skip
    assert again[0].reason == "time_jump" and again[1].reason == "time_jump"
    assert "time jumped -1.600 s" in again[1].detail
    np.testing.assert_array_equal(again[1].pose, held)
    np.testing.assert_allclose(again[2].pose, held @ again[2].relative, atol=1e-12)
    assert again[2].anchor_stamp_ns == stamp(1)


@pytest.mark.parametrize(
    ("level", "reason"),
    [(0, "dark"), (255, "saturated"), (128, "uniform"), ((170, 20, 25), "uniform")],
    ids=["black", "white", "grey", "red"],
)
def test_bad_frames_say_why_by_name(model, level, reason: str) -> None:
    tracker = Tracker(model, frame_stride=1, frame_check=None)
    first = tracker.push(frame(0), stamp(0))
    assert first.state is TrackState.INITIALIZED and "initial pose" in first.detail
    flat = np.full((48, 64, 3), level, np.uint8)
    rejected = tracker.push(flat, stamp(1))
    assert (rejected.state, rejected.reason) == (TrackState.REJECTED, reason)
    lost = tracker.push(flat, stamp(3))  # 3 periods after the anchor: beyond 1 + tolerance 1
    assert (lost.state, lost.reason) == (TrackState.LOST, reason)
    recovered = tracker.push(frame(4), stamp(4))
    assert (recovered.state, recovered.reason) == (TrackState.REANCHORED, "recovered")
