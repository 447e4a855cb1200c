"""remote_core.tracker: pairing by stamp, stride, gaps, bad frames, reset, determinism, caching.

A real (randomly initialised) REMOTE network at 64x64 runs every pair; frames are a camera
sliding over a random texture (remote_ros/testing/frame_publisher.py).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from remote_core.frames import FrameError, prepare_frame
from remote_core.geometry import chain_poses, make_pose, quat_to_rot, vec_to_pose
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import CheckpointError, save_checkpoint
from remote_core.motion_prior import motion_to_pose
from remote_core.tracked_pose import PoseError, TrackState
from remote_core.tracker import Tracker
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame

SIZE = 64
PERIOD = 100_000_000  # 10 Hz
START = 5_000_000_000


@pytest.fixture(scope="module")
def model() -> Iterator[torch.nn.Module]:
    """A random REMOTE net at 64x64, run on one thread (the cores are shared; restored after)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield build_model(get_config("remote", input_size=(SIZE, SIZE))).eval()
    torch.set_num_threads(threads)


def frames(indices: list[int], height: int = 80, width: int = 96) -> list[tuple[np.ndarray, int]]:
    """(rgb, stamp) of the sliding camera's frames ``indices`` at 10 Hz."""
    return [(synthetic_frame(i, height, width), START + i * PERIOD) for i in indices]


def answers(tracker: Tracker, indices: list[int], **kw) -> dict[int, object]:
    """Frame index -> the tracker's answer (None for frames between keyframes)."""
    pushed = frames(indices, **kw)
    return {i: tracker.push(rgb, stamp) for i, (rgb, stamp) in zip(indices, pushed, strict=True)}


def index_of(stamp_ns: int | None) -> int | None:
    return None if stamp_ns is None else (stamp_ns - START) // PERIOD


def test_stride_gives_a_pose_for_every_kth_frame_paired_by_stamp(model) -> None:
    got = answers(Tracker(model, frame_stride=4), list(range(13)))
    acted = {i: a for i, a in got.items() if a is not None}
    assert sorted(acted) == [0, 4, 8, 12]
    assert acted[0].state is TrackState.INITIALIZED
    assert np.array_equal(acted[0].pose, np.eye(4))
    for i in (4, 8, 12):
        assert acted[i].state is TrackState.TRACKING
        assert index_of(acted[i].anchor_stamp_ns) == i - 4
        assert acted[i].chain_length == i // 4
        assert acted[i].stamp_ns == START + i * PERIOD


def _network_chain(model) -> tuple[np.ndarray, np.ndarray]:
    """(relative poses [3, 4, 4] of frames 0-2-4-6 by the network itself, their chain)."""
    keyframes = frames([0, 2, 4, 6])
    inputs = [torch.from_numpy(prepare_frame(rgb, (SIZE, SIZE)))[None] for rgb, _ in keyframes]
    with torch.inference_mode():
        vectors = [model(a, b)[0].double().numpy() for a, b in itertools.pairwise(inputs)]
    relatives = vec_to_pose(np.stack(vectors))
    return relatives, chain_poses(np.eye(4), relatives)[1:]


def test_poses_chain_the_networks_relative_poses(model) -> None:
    # fusion off: the paper's raw chain; the reference path, exactly.
    tracker = Tracker(model, frame_stride=2, precision="fp32", fusion=False)
    results = [a for a in tracker.run(frames(list(range(7)))) if a.state is TrackState.TRACKING]
    relatives, expected = _network_chain(model)
    np.testing.assert_allclose(np.stack([r.pose for r in results]), expected, atol=1e-6)
    np.testing.assert_allclose(results[0].relative, expected[0], atol=1e-6)
    np.testing.assert_allclose(results[1].network_relative, relatives[1], atol=1e-6)


def test_fusion_chains_the_fused_motion_and_keeps_the_networks(model) -> None:
    tracker = Tracker(model, frame_stride=2, precision="fp32")
    results = [a for a in tracker.run(frames(list(range(7)))) if a.state is TrackState.TRACKING]
    relatives, expected = _network_chain(model)
    for answer, network in zip(results, relatives, strict=True):
        np.testing.assert_allclose(answer.network_relative, network, atol=1e-6)
        assert answer.fusion is not None
        np.testing.assert_allclose(motion_to_pose(answer.fusion.motion), answer.relative)
        assert answer.covariance is not None and np.all(np.linalg.eigvalsh(answer.covariance) > 0)
    # The first pair: the prior's variance is S + a^2 P0 + q S with P0 = S (no training prior),
    # and the network's weight C / (C + R).
    settings, first = tracker.motion_filter.settings, results[0].fusion
    persistence = np.repeat([settings.velocity_persistence, settings.rotation_persistence], 3)
    share = 1.0 + persistence**2 + settings.velocity_change
    np.testing.assert_allclose(first.prior_variance, share * tracker.motion_filter.jitter(2.0))
    c, r = first.prior_variance, first.network_variance
    np.testing.assert_allclose(first.network_weight, c / (c + r))
    chained = chain_poses(np.eye(4), np.stack([a.relative for a in results]))[1:]
    np.testing.assert_allclose(np.stack([a.pose for a in results]), chained, atol=1e-9)
    assert np.abs(np.stack([a.pose for a in results]) - expected).max() > 1e-5
    # The covariance grows along the chain.
    traces = [np.trace(a.covariance) for a in results]
    assert traces == sorted(traces)


def test_dropped_frames_between_keyframes_do_not_shift_the_pairing(model) -> None:
    # Frames 2, 3 and 6 never arrive: an arrival count would pair 0 with 5; stamps pair 0 with 4.
    indices = [0, 1, 4, 5, 7, 8]
    got = answers(Tracker(model, frame_stride=4), indices)
    assert {i for i, a in got.items() if a is not None} == {0, 4, 8}
    assert index_of(got[4].anchor_stamp_ns) == 0
    assert index_of(got[8].anchor_stamp_ns) == 4


def test_a_dropped_keyframe_is_bridged_within_the_tolerance(model) -> None:
    indices = [0, 1, 2, 3, 5, 6, 7, 8, 9]
    got = answers(Tracker(model, frame_stride=4, pairing_tolerance=1.0), indices)
    assert got[5].state is TrackState.TRACKING and index_of(got[5].anchor_stamp_ns) == 0
    assert got[9].state is TrackState.TRACKING and index_of(got[9].anchor_stamp_ns) == 5
    assert got[8] is None


def test_a_keyframe_one_period_late_is_bridged_despite_stamp_jitter(model) -> None:
    # 30 fps stamps rounded to the nanosecond, and a late keyframe 2 ms later still: its span is
    # 5.06 periods, which rounds to the 5 that stride 4 + tolerance 1 allows.
    period = 33_333_333
    jittered = {0: 0, 1: period, 2: 2 * period, 3: 3 * period, 5: 5 * period + 2_000_000}
    tracker = Tracker(model, frame_stride=4, pairing_tolerance=1.0, frame_period_ns=period)
    got = {i: tracker.push(synthetic_frame(i, 80, 96), START + t) for i, t in jittered.items()}
    assert got[5].state is TrackState.TRACKING and got[5].anchor_stamp_ns == START
    late = tracker.push(synthetic_frame(11, 80, 96), START + 11 * period - 2_000_000)
    assert (late.state, late.reason) == (TrackState.REANCHORED, "gap")  # 5.88 periods: 6


def test_a_gap_beyond_the_tolerance_reanchors_and_holds_the_pose(model) -> None:
    tracker = Tracker(model, frame_stride=4, pairing_tolerance=0.5)
    got = answers(tracker, [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13])
    assert got[4].state is TrackState.TRACKING
    gap = got[9]
    assert gap.state is TrackState.REANCHORED and "gap" in gap.detail
    np.testing.assert_array_equal(gap.pose, got[4].pose)
    assert not gap.is_estimate
    assert got[13].state is TrackState.TRACKING and index_of(got[13].anchor_stamp_ns) == 9


def test_period_from_parameter_overrides_the_stamps(model) -> None:
    # Stamps 100 ms apart, but the camera is declared at 50 ms: stride 4 = 200 ms = every 2nd.
    tracker = Tracker(model, frame_stride=4, frame_period_ns=PERIOD // 2)
    got = answers(tracker, list(range(5)))
    assert {i for i, a in got.items() if a is not None} == {0, 2, 4}


def test_observed_stamps_of_dropped_frames_keep_the_period_of_the_camera(model) -> None:
    # A node processing only every 2nd frame feeds all stamps: the period stays 100 ms.
    tracker = Tracker(model, frame_stride=4)
    for i in range(9):
        tracker.observe_stamp(START + i * PERIOD)
    got = answers(tracker, [0, 2, 4, 6, 8])
    assert tracker.frame_period_ns == PERIOD
    assert {i for i, a in got.items() if a is not None} == {0, 4, 8}


def test_identical_input_gives_identical_poses(model) -> None:
    sequence = frames(list(range(9)))
    first = [a.pose for a in Tracker(model, frame_stride=4).run(sequence)]
    second = [a.pose for a in Tracker(model, frame_stride=4).run(sequence)]
    assert len(first) == 3
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


def test_cached_features_give_the_uncached_poses(model) -> None:
    sequence = frames(list(range(9)))
    cached = [a.pose for a in Tracker(model, frame_stride=2).run(sequence)]
    uncached = [a.pose for a in Tracker(model, frame_stride=2, reuse_features=False).run(sequence)]
    assert len(cached) == 5
    np.testing.assert_allclose(np.stack(cached), np.stack(uncached), atol=1e-6)


def test_reset_and_initial_pose(model) -> None:
    start = make_pose(quat_to_rot([0.9, 0.1, 0.3, 0.2]), [0.1, -0.2, 0.3])
    tracker = Tracker(model, frame_stride=2, initial_pose=start)
    first = list(tracker.run(frames([0, 1, 2])))
    assert first[0].state is TrackState.INITIALIZED
    np.testing.assert_array_equal(first[0].pose, start)
    assert not np.allclose(first[1].pose, start)

    tracker.reset()
    again = list(tracker.run(frames([0, 1, 2])))  # time may start over after a reset
    assert again[0].state is TrackState.INITIALIZED
    np.testing.assert_array_equal(again[0].pose, start)
    np.testing.assert_array_equal(again[1].pose, first[1].pose)

    moved = make_pose(np.eye(3), [1.0, 2.0, 3.0])
    tracker.reset(initial_pose=moved)
    np.testing.assert_array_equal(tracker.pose, moved)
    np.testing.assert_array_equal(tracker.initial_pose, moved)


def test_a_reset_to_a_new_pose_chains_on_from_it(model) -> None:
    tracker = Tracker(model, frame_stride=2)
    list(tracker.run(frames([0, 1, 2])))
    there = make_pose(np.eye(3), [5.0, 0.0, 0.0])
    tracker.reset(initial_pose=there)
    answers = list(tracker.run(frames([3, 4, 5])))
    assert [a.state for a in answers] == [TrackState.INITIALIZED, TrackState.TRACKING]
    np.testing.assert_allclose(answers[0].pose, there)
    np.testing.assert_allclose(answers[1].pose, there @ answers[1].relative)
    with pytest.raises(PoseError, match="rotation"):
        tracker.reset(initial_pose=np.diag([2.0, 1.0, 1.0, 1.0]))


@pytest.mark.parametrize("level", [0, 255], ids=["black", "saturated"])
def test_a_bad_keyframe_is_skipped_and_the_next_frame_pairs_with_the_anchor(model, level) -> None:
    tracker = Tracker(model, frame_stride=2)
    good = frames(list(range(8)))
    answers_ = [tracker.push(*good[i]) for i in range(3)]
    held = answers_[2].pose
    bad = np.full_like(good[4][0], level)
    rejected = tracker.push(bad, good[4][1])
    assert rejected.state is TrackState.REJECTED and not rejected.is_estimate
    assert rejected.reason == ("dark" if level == 0 else "saturated")
    np.testing.assert_array_equal(rejected.pose, held)
    assert tracker.anchor_stamp_ns == good[2][1]
    # Frame 5 is 3 periods after the anchor: within stride 2 + tolerance 1, so it is tracked.
    paired = tracker.push(*good[5])
    assert paired.state is TrackState.TRACKING and index_of(paired.anchor_stamp_ns) == 2
    np.testing.assert_allclose(paired.pose, held @ paired.relative, atol=1e-12)
    assert tracker.push(*good[6]) is None
    resumed = tracker.push(*good[7])
    assert resumed.state is TrackState.TRACKING and index_of(resumed.anchor_stamp_ns) == 5


def test_bad_frames_that_outlast_the_pairing_window_lose_tracking(model) -> None:
    tracker = Tracker(model, frame_stride=2, pairing_tolerance=1.0)
    good = frames(list(range(8)))
    for i in range(3):
        tracker.push(*good[i])
    held = tracker.pose
    black = np.zeros_like(good[0][0])
    got = [tracker.push(black, good[i][1]) for i in (4, 5, 6)]
    # Spans 2 and 3 from the anchor (frame 2) are within the window; span 4 is beyond it.
    assert [a.state for a in got] == [TrackState.REJECTED, TrackState.REJECTED, TrackState.LOST]
    assert tracker.anchor_stamp_ns is None
    recovered = tracker.push(*good[7])
    assert (recovered.state, recovered.reason) == (TrackState.REANCHORED, "recovered")
    np.testing.assert_array_equal(recovered.pose, held)


def test_bad_frames_before_the_first_good_one_leave_it_the_initial_pose(model) -> None:
    start = make_pose(np.eye(3), [0.1, 0.2, 0.3])
    tracker = Tracker(model, frame_stride=1, initial_pose=start)
    good = frames(list(range(3)))
    black = tracker.push(np.zeros_like(good[0][0]), good[0][1])
    assert (black.state, black.reason) == (TrackState.REJECTED, "dark")
    assert "first good frame" in black.detail
    first = tracker.push(*good[1])
    assert first.state is TrackState.INITIALIZED and first.is_estimate
    np.testing.assert_array_equal(first.pose, start)
    assert tracker.push(*good[2]).state is TrackState.TRACKING


def test_non_finite_network_output_is_never_chained(model) -> None:
    broken = build_model(get_config("remote", input_size=(SIZE, SIZE))).eval()
    broken.load_state_dict(model.state_dict())
    with torch.no_grad():
        next(broken.pose_decoder.parameters()).fill_(float("nan"))
    tracker = Tracker(broken, frame_stride=1)
    first, second = tracker.run(frames([0, 1]))
    assert (second.state, second.reason) == (TrackState.REJECTED, "bad_output")
    assert "network output not finite" in second.detail
    np.testing.assert_array_equal(second.pose, np.eye(4))
    assert tracker.anchor_stamp_ns == first.stamp_ns


def test_out_of_order_and_duplicate_stamps_are_ignored(model) -> None:
    tracker = Tracker(model, frame_stride=1)
    (rgb0, t0), (rgb1, t1), (rgb2, t2) = frames([0, 1, 2])
    tracker.push(rgb0, t0)
    tracker.push(rgb1, t1)
    pose = tracker.pose
    assert tracker.push(rgb1, t1).state is TrackState.OUT_OF_ORDER
    assert tracker.push(rgb2, t0).state is TrackState.OUT_OF_ORDER
    np.testing.assert_array_equal(tracker.pose, pose)
    assert tracker.push(rgb2, t2).state is TrackState.TRACKING


def test_a_change_of_resolution_reanchors_once_the_next_frame_confirms_it(model) -> None:
    tracker = Tracker(model, frame_stride=1)
    tracker.push(*frames([0])[0])
    first, second, third = frames([1, 2, 3], height=64, width=64)
    held = tracker.push(*first)
    assert (held.state, held.reason) == (TrackState.REJECTED, "size_change")
    assert "confirms" in held.detail
    confirmed = tracker.push(*second)
    assert (confirmed.state, confirmed.reason) == (TrackState.REANCHORED, "size_change")
    assert "(80, 96) to (64, 64)" in confirmed.detail
    assert tracker.push(*third).state is TrackState.TRACKING


def test_one_frame_of_another_size_costs_that_frame_only(model) -> None:
    tracker = Tracker(model, frame_stride=2)
    sequence = frames(list(range(8)))
    ((odd, _),) = frames([4], height=48, width=64)
    sequence[4] = (odd, sequence[4][1])
    got = [tracker.push(rgb, stamp) for rgb, stamp in sequence]
    assert [a and a.state for a in got] == [
        TrackState.INITIALIZED, None, TrackState.TRACKING, None,
        TrackState.REJECTED, TrackState.TRACKING, None, TrackState.TRACKING,
    ]  # fmt: skip
    assert got[4].reason == "size_change"
    # Frame 5 (the old size) pairs with the anchor at frame 2; the stream goes on from it.
    assert index_of(got[5].anchor_stamp_ns) == 2 and index_of(got[7].anchor_stamp_ns) == 5


@pytest.mark.parametrize(
    ("shape", "text"),
    [((8, 96), "a side under 16 px"), ((20, 400), "aspect ratio 20.0 above 8")],
    ids=["thin", "wide"],
)
def test_frames_of_absurd_geometry_are_skipped(model, shape, text: str) -> None:
    tracker = Tracker(model, frame_stride=2)
    (rgb0, t0), (_, t1), (_, t2), (rgb3, t3) = frames([0, 1, 2, 3])
    tracker.push(rgb0, t0)
    odd = synthetic_frame(1, *shape)
    for stamp in (t1, t2):  # twice: a repeated absurd shape is no confirmed size change
        answer = tracker.push(odd, stamp)
        assert (answer.state, answer.reason) == (TrackState.REJECTED, "geometry")
        assert text in answer.detail
    paired = tracker.push(rgb3, t3)
    assert paired.state is TrackState.TRACKING and paired.anchor_stamp_ns == t0


def test_prepare_frame_crops_then_resizes_to_height_width() -> None:
    rgb = np.zeros((120, 200, 3), np.uint8)
    rgb[10:70, 50:110] = 200  # the crop below, exactly
    image = prepare_frame(rgb, (32, 48), crop=(50, 10, 60, 60))
    assert image.shape == (3, 32, 48) and image.dtype == np.float32
    np.testing.assert_allclose(image, 200 / 255, atol=1e-6)


@pytest.mark.parametrize(
    ("rgb", "crop", "message"),
    [
        (np.zeros((8, 8), np.uint8), None, "HxWx3 uint8"),
        (np.zeros((8, 8, 3), np.float32), None, "HxWx3 uint8"),
        (np.zeros((0, 8, 3), np.uint8), None, "empty"),
        (np.zeros((8, 8, 3), np.uint8), (4, 0, 8, 8), "does not fit"),
    ],
)
def test_bad_frames_raise_frame_error(model, rgb, crop, message: str) -> None:
    tracker = Tracker(model, crop=crop)
    with pytest.raises(FrameError, match=message):
        tracker.push(rgb, START)


def test_a_tracker_from_a_checkpoint_and_a_bad_checkpoint(model, tmp_path) -> None:
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, model, {"purpose": "test"})
    sequence = frames(list(range(5)))
    loaded = [a.pose for a in load_tracker(path, frame_stride=4).tracker.run(sequence)]
    direct = [a.pose for a in Tracker(model, frame_stride=4).run(sequence)]
    np.testing.assert_allclose(np.stack(loaded), np.stack(direct), atol=1e-6)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match=r"truncated\.pt"):
        load_tracker(truncated)
