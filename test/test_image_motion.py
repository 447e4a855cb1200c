"""Sparse Lucas-Kanade tracks (`remote_core.image_motion`) against the simulator's exact flow,
and the image check on them (`remote_core.consistency.track_explanation_ratio`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from remote_core.consistency import (
    MIN_CANDIDATES,
    MIN_SUPPORT,
    image_check_ratio,
    track_explanation_ratio,
)
from remote_core.fusion import FusionSettings, image_inflation
from remote_core.geometry import relative_pose
from remote_core.image_motion import SparseTracks, to_grey, track_points
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.sim import SimConfig
from remote_core.sim.simulation import Simulation


@pytest.fixture(scope="module")
def nasal() -> Simulation:
    return Simulation(SimConfig(seed=11, frames=9, scene="nasal", size=(128, 128)))


def _grey(sim: Simulation, i: int) -> np.ndarray:
    rgb = sim.frame(i).rgb.astype(np.float32) / 255.0
    return to_grey(rgb.transpose(2, 0, 1))


def test_tracks_follow_the_exact_flow_to_a_tenth_of_a_pixel(nasal) -> None:
    flow, valid = nasal.flow(0, 4)
    tracks = track_points(_grey(nasal, 0), _grey(nasal, 4), valid)
    assert len(tracks.start) >= 30
    x, y = tracks.start[:, 0].astype(int), tracks.start[:, 1].astype(int)
    error = np.linalg.norm(tracks.displacement - flow[y, x], axis=1)
    assert np.median(error) < 0.1, np.median(error)
    assert tracks.median_motion_px() == pytest.approx(
        float(np.median(np.linalg.norm(flow[y, x], axis=1))), abs=0.1
    )


def test_the_image_check_tells_the_true_motion_from_a_wrong_one(nasal) -> None:
    tracks = track_points(_grey(nasal, 0), _grey(nasal, 4), nasal.flow(0, 4)[1])
    truth = relative_pose(nasal.poses[0], nasal.poses[4])
    K = nasal.K
    good = track_explanation_ratio(tracks.start, tracks.displacement, truth, K)
    wrong = pose_to_motion(truth)
    wrong[3:] = -3.0 * wrong[3:] + [0.0, 0.01, 0.0]
    bad = track_explanation_ratio(tracks.start, tracks.displacement, motion_to_pose(wrong), K)
    assert good < 0.4 < bad, (good, bad)
    assert track_explanation_ratio(tracks.start, tracks.displacement, np.eye(4), K) == 1.0


def test_highlights_and_invalid_pixels_give_no_points() -> None:
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 200, (64, 64)).astype(np.uint8)
    assert len(track_points(grey, grey, np.zeros((64, 64), bool)).start) == 0
    white = np.full((64, 64), 250, np.uint8)
    assert len(track_points(white, white).start) == 0
    still = track_points(grey, grey)
    assert len(still.start) > 16 and still.median_motion_px() < 1e-3


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="two \\[H, W\\] of one shape"):
        track_points(np.zeros((8, 8), np.uint8), np.zeros((8, 9), np.uint8))
    with pytest.raises(ValueError, match="image: expected"):
        to_grey(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="start and displacement"):
        track_explanation_ratio(np.zeros((20, 2)), np.zeros((19, 2)), np.eye(4), np.eye(3))
    assert math.isnan(SparseTracks(np.zeros((0, 2)), np.zeros((0, 2))).median_motion_px())


def test_images_that_do_not_match_are_unexplained_and_the_filter_falls_back() -> None:
    rng = np.random.default_rng(1)
    a, b = (rng.integers(0, 220, (128, 128)).astype(np.uint8) for _ in range(2))
    tracks = track_points(a, b)
    assert tracks.candidates >= MIN_CANDIDATES and tracks.support < MIN_SUPPORT
    K = np.array([[64.0, 0, 64], [0, 64.0, 64], [0, 0, 1]])
    assert image_check_ratio(tracks, np.eye(4), K) == math.inf
    settings = FusionSettings()
    assert image_inflation(math.inf, settings) == settings.max_inflation
    assert image_inflation(math.nan, settings) == 1.0
    same = track_points(a, a)
    assert same.support > 0.9 and math.isnan(image_check_ratio(same, np.eye(4), K))
