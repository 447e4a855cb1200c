"""Fusion and the label-free checks on the simulator (slow): the floor and the calibration.

The cases are bench/fusion_floor.py's (docs/results.md, "Priors and fusion"): held-out seeds,
an uninformative network (noise frames), sub-pixel motion (0.15x the hand-held profile) and the
randomised nasal scene the shipped file was trained for.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from remote_core.consistency import flow_explanation_ratio
from remote_core.covariance_calibration import CovarianceCalibration
from remote_core.evaluate import prior_report, track_sequence
from remote_core.geometry import relative_pose
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.sim import SimConfig, randomised_config, simulate
from remote_core.sim.simulation import Simulation
from remote_core.tracker_options import load_tracker
from remote_core.train.sources import InMemorySequence
from remote_ros.assets import default_checkpoint

FRAMES = 40
MARGIN = 1.1
"""Fused may be at most this much worse than the better prior (ATE, RTE)."""
FIXED_STRIDE = {"keyframe_motion_px": 0.0}
"""Unless a test says otherwise, the fusion figures below are the paper's fixed stride k = 4
(docs/results.md); ``keyframe_motion_px=None`` is the shipped file's own keyframe rule."""


def _sequence(
    case: str, seed: int = 7950, frames: int = FRAMES, lens_distortion: bool = False
) -> InMemorySequence:
    if case == "tiny":
        config = randomised_config("nasal", seed + 1, frames, (160, 160))
        config = dataclasses.replace(config, motion_scale=0.15)
    else:
        config = randomised_config(
            "nasal", seed, frames, (160, 160), lens_distortion=lens_distortion
        )
    rendered = list(simulate(config))
    images = [f.rgb for f in rendered]
    if case == "noise":
        rng = np.random.default_rng(seed)
        images = [rng.integers(0, 256, image.shape, dtype=np.uint8) for image in images]
    return InMemorySequence(
        name=case,
        frames=images,
        stamps_ns=np.array([f.stamp_ns for f in rendered], dtype=np.int64),
        poses=np.stack([f.pose for f in rendered]),
        K=config.intrinsics(),
    )


def _run(seq: InMemorySequence, fusion: bool, **options):
    """The shipped file's chain on ``seq`` (``options``: tracker options; default the fixed
    stride)."""
    torch.set_num_threads(1)
    options = options or FIXED_STRIDE
    loaded = load_tracker(
        default_checkpoint(), fusion=fusion, threads=1, precision="fp32", **options
    )
    loaded.tracker.set_intrinsics(seq.K)
    return track_sequence(loaded.tracker, seq)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("case", ["noise", "tiny"])
def test_fused_is_not_worse_than_the_better_prior_where_the_network_has_no_signal(case) -> None:
    """As a user runs the shipped file (its keyframe rule): noise 1.00 / 1.00 on ATE / RTE,
    tiny 0.37 / 0.47. (At the fixed stride the tiny case is 1.10 / 0.73 over these 40 frames
    and 1.27 / 1.05 over 120, docs/results.md: sub-pixel pairs are what the rule is for, so the
    fixed stride is not held to the margin.)"""
    seq = _sequence(case)
    report = prior_report(_run(seq, fusion=True, keyframe_motion_px=None), seq)
    ratios = report["ratio_to_best_prior"]
    assert ratios["ATE"] <= MARGIN and ratios["RTE"] <= MARGIN, report


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_shipped_keyframe_rule_gives_sub_pixel_motion_the_baseline_it_needs() -> None:
    """The tiny case (0.15x the hand-held translation) over 120 frames, as a user runs the
    shipped file (its keyframe rule: 1.5 px, at most 16 frames): measured 0.55 / 0.58 / 1.03
    the better prior (ATE / RTE / ROT) against 1.27 / 1.05 / 1.01 at the fixed stride."""
    seq = _sequence("tiny", frames=120)
    ruled = prior_report(_run(seq, fusion=True, keyframe_motion_px=None), seq)
    fixed = prior_report(_run(seq, fusion=True), seq)
    ratios, fixed_ratios = ruled["ratio_to_best_prior"], fixed["ratio_to_best_prior"]
    assert ratios["ATE"] <= 0.8 and ratios["RTE"] <= 0.8 and ratios["ROT"] <= 1.1, ruled
    assert ratios["ATE"] < fixed_ratios["ATE"] and ratios["RTE"] < fixed_ratios["RTE"]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_image_check_on_the_simulators_exact_flow() -> None:
    sim = Simulation(SimConfig(seed=3, frames=9, scene="colon", size=(96, 96)))
    flow, valid = sim.flow(0, 4)
    truth = relative_pose(sim.poses[0], sim.poses[4])
    assert flow_explanation_ratio(flow, truth, sim.K, valid) < 0.05
    wrong = pose_to_motion(truth)
    wrong[3:] = -wrong[3:]
    wrong[:3] = np.cross(wrong[:3], [0.0, 0.0, 1.0]) + wrong[:3]
    assert flow_explanation_ratio(flow, motion_to_pose(wrong), sim.K, valid) > 0.3


UNCALIBRATED = CovarianceCalibration((1.0,) * 6, (0.0,) * 6, 1, 1, "none")
"""Scale 1, pairs independent: the filter's own variance summed along the chain."""


def _covariance_figures(seeds: range, **options) -> tuple[np.ndarray, np.ndarray]:
    """The mean squares [6] of error / published std over the pairs and over the poses of the
    good case at ``seeds`` (120 frames, lens distortion), as a user runs the shipped file."""
    pairs, poses = np.zeros(6), np.zeros(6)
    pair_count = pose_count = 0
    for seed in seeds:
        seq = _sequence("good", seed=seed, frames=120, lens_distortion=True)
        report = prior_report(_run(seq, fusion=True, keyframe_motion_px=None, **options), seq)
        covariance = report["covariance"]
        pairs += covariance["pairs"] * np.array(
            list(covariance["normalised_error_variance"].values())
        )
        poses += covariance["poses"] * np.array(
            list(covariance["pose_normalised_error_variance"].values())
        )
        pair_count += covariance["pairs"]
        pose_count += covariance["poses"]
    return pairs / pair_count, poses / pose_count


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_fused_covariance_is_calibrated_on_held_out_seeds() -> None:
    """docs/results.md has the figures: over six held-out seeds (7960-7965, in neither the pair
    error's nor the calibration's fit) the mean square of error / published std is within
    [1/3, 3] per component and [0.5, 2] in geometric mean, per pair and per chained pose; the
    same chain without the calibration (the filter's variance, pairs independent) has the poses
    too narrow by 2x or more in geometric mean."""
    from remote_core.models.checkpoint import read_checkpoint

    metadata = read_checkpoint(default_checkpoint())["metadata"]
    assert metadata.get("covariance_calibration") is not None, "bench/fit_covariance.py"
    pairs, poses = _covariance_figures(range(7960, 7966))
    _raw_pairs, raw_poses = _covariance_figures(
        range(7960, 7966), covariance_calibration=UNCALIBRATED
    )
    for figure in (pairs, poses):
        assert np.all((figure >= 1 / 3) & (figure <= 3.0)), (pairs, poses)
        assert 0.5 <= float(np.exp(np.mean(np.log(figure)))) <= 2.0, (pairs, poses)
    assert float(np.exp(np.mean(np.log(raw_poses)))) >= 2.0, raw_poses
