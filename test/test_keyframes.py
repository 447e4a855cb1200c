"""Keyframes by measured image motion (issue 21 §4): the rule, the tracker, pairs in flight.

Frames are a smooth random texture translated by a known sub-pixel amount per frame at the
network's input size (no crop, no resize), so the image motion between any two frames is known.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from torch import nn

from remote_core.keyframes import KeyframeRule, describe_rule
from remote_core.pipeline import answers
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker
from remote_core.tracker_options import TrackerOptions

SIZE = 64
PERIOD = 100_000_000


@pytest.fixture(scope="module")
def model(remote64) -> nn.Module:
    return remote64


def _texture(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (3 * SIZE, 3 * SIZE, 3)).astype(np.float32)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def moving_frames(count: int, px_per_frame: float) -> list[tuple[np.ndarray, int]]:
    """(rgb, stamp) of ``count`` frames at 10 Hz, the texture shifted ``px_per_frame`` pixels
    along x per frame (stretched to full contrast, so the frame check passes)."""
    texture = _texture()
    lo, hi = float(texture.min()), float(texture.max())
    out = []
    for i in range(count):
        shift = np.float32([[1, 0, -SIZE - i * px_per_frame], [0, 1, -SIZE]])
        frame = cv2.warpAffine(texture, shift, (SIZE, SIZE), flags=cv2.INTER_CUBIC)
        rgb = np.clip((frame - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)
        out.append((rgb, 1_000_000_000 + i * PERIOD))
    return out


def _spans(tracker: Tracker, frames: list[tuple[np.ndarray, int]]) -> list[int]:
    """Frame periods between consecutive tracked keyframes."""
    tracked = [a for a in tracker.run(frames) if a.state is TrackState.TRACKING]
    return [round((a.stamp_ns - a.anchor_stamp_ns) / PERIOD) for a in tracked]


def _tracker(model: nn.Module, **rule: float) -> Tracker:
    return Tracker(model, frame_stride=4, precision="fp32", frame_period_ns=PERIOD, **rule)


def test_the_rule_decides_by_span_and_measured_motion() -> None:
    fixed = KeyframeRule(stride=4)
    assert not fixed.adaptive and fixed.latest_span == 4
    assert fixed.ready(4.0, 0.0) and fixed.ready(4.0, math.nan)
    rule = KeyframeRule(stride=4, motion_px=1.5, max_span=16)
    assert rule.adaptive and rule.latest_span == 16
    assert not rule.ready(4.0, 1.49) and rule.ready(4.0, 1.5) and rule.ready(9.0, 3.0)
    assert not rule.ready(12.0, math.nan)  # unmeasurable motion waits for the latest span
    assert rule.ready(15.6, 0.0) and rule.ready(16.0, math.nan) and not rule.ready(15.4, 0.0)
    assert describe_rule(fixed) == "stride 4"
    assert (
        describe_rule(rule) == "keyframes at 1.5 px of image motion, frames 4 to 16 after the last"
    )


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ({"motion_px": -0.5}, "keyframe_motion_px must be >= 0"),
        ({"motion_px": math.inf}, "keyframe_motion_px must be >= 0"),
        ({"motion_px": 1.0, "max_span": 3}, "keyframe_max_span must be >= frame_stride 4"),
        ({"stride": 0}, "frame_stride must be >= 1"),
    ],
)
def test_bad_rules_are_refused_by_name(rule: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        KeyframeRule(**{"stride": 4, **rule})


def test_keyframes_come_once_the_image_has_moved_enough(model) -> None:
    # 0.25 px per frame: 1.5 px after six frames, so each keyframe comes at span 6 (or 7
    # where the tracks' median reads a little under the true shift), never at the stride.
    spans = _spans(_tracker(model, keyframe_motion_px=1.5), moving_frames(40, 0.25))
    assert len(spans) >= 4 and all(s in (6, 7) for s in spans), spans


def test_fast_motion_keeps_the_stride_and_a_still_image_the_latest_span(model) -> None:
    fast = _spans(_tracker(model, keyframe_motion_px=1.5), moving_frames(17, 1.0))
    assert fast == [4, 4, 4, 4]
    still = _spans(_tracker(model, keyframe_motion_px=1.5, keyframe_max_span=10),
                   moving_frames(31, 0.0))  # fmt: skip
    assert still == [10, 10, 10]
    fixed = _spans(_tracker(model), moving_frames(17, 0.25))
    assert fixed == [4, 4, 4, 4]  # the paper's fixed stride, whatever the motion


def test_a_gap_beyond_the_latest_span_reanchors_and_names_it(model) -> None:
    frames = moving_frames(30, 0.0)
    tracker = _tracker(model, keyframe_motion_px=1.5, keyframe_max_span=10)
    got = [tracker.push(*frames[0]), tracker.push(*frames[5]), tracker.push(*frames[12])]
    assert got[0].state is TrackState.INITIALIZED and got[1] is None
    assert got[2].state is TrackState.REANCHORED and got[2].reason == "gap"
    assert "keyframe_max_span 10 + tolerance 1.0" in got[2].detail


def test_pairs_in_flight_follow_the_same_rule(model) -> None:
    frames = moving_frames(40, 0.25)
    one = [(i, a.state, a.stamp_ns, a.pose) for i, a in
           answers(_tracker(model, keyframe_motion_px=1.5), frames, 1)]  # fmt: skip
    two = [(i, a.state, a.stamp_ns, a.pose) for i, a in
           answers(_tracker(model, keyframe_motion_px=1.5), frames, 2)]  # fmt: skip
    assert [g[:3] for g in two] == [e[:3] for e in one]
    assert sum(state is TrackState.TRACKING for _, state, _, _ in one) >= 4
    for (_, _, _, pose), (_, _, _, expected) in zip(two, one, strict=True):
        np.testing.assert_allclose(pose, expected, atol=1e-9, rtol=0)


def test_the_rule_comes_from_the_checkpoint_unless_overridden() -> None:
    metadata = {"keyframe_motion_px": 1.5, "keyframe_max_span": 12}
    options = TrackerOptions.resolve(metadata, {})
    assert (options.keyframe_motion_px, options.keyframe_max_span) == (1.5, 12)
    assert options.sources["keyframe_motion_px"] == "checkpoint"
    fixed = TrackerOptions.resolve(metadata, {"keyframe_motion_px": 0.0})
    assert fixed.keyframe_motion_px == 0.0 and fixed.sources["keyframe_motion_px"] == "override"
    with pytest.raises(ValueError, match=r"checkpoint metadata keyframe_motion_px: must be >= 0"):
        TrackerOptions.resolve({"keyframe_motion_px": -1.0}, {})
    with pytest.raises(ValueError, match=r"keyframe_max_span 3 \(override\) is below "
                       r"frame_stride 4 \(default\)"):  # fmt: skip
        TrackerOptions.resolve(metadata, {"keyframe_max_span": 3})
