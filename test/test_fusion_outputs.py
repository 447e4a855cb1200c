"""The fused covariance and the label-free figures as the node publishes them (in-process)."""

from __future__ import annotations

import numpy as np

from remote_core.fusion import MotionFilter
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.pose_covariance import adjoint, world_covariance
from remote_core.tracked_pose import TrackedPose, TrackState
from remote_ros.node_diagnostics import NodeStats

POSE = motion_to_pose([0.1, -0.2, 0.3, 0.2, -0.4, 0.1])
BASE_CAM = motion_to_pose([0.0, 0.05, 0.1, 0.0, 0.3, 0.0])


def test_adjoint_moves_a_perturbation_across_the_pose() -> None:
    # To first order (the perturbations are small; the rest is O(|delta|^2) = 1e-10).
    delta = np.array([1e-5, -2e-5, 5e-6, 2e-5, 1e-5, -3e-5])
    left = motion_to_pose(adjoint(POSE) @ delta) @ POSE
    np.testing.assert_allclose(POSE @ motion_to_pose(delta), left, atol=1e-9)
    assert np.abs(POSE @ motion_to_pose(delta) - POSE).max() > 1e-5


def test_world_covariance_matches_sampled_poses_of_the_base() -> None:
    rng = np.random.default_rng(0)
    covariance = np.diag([1e-6, 4e-6, 9e-6, 1e-4, 4e-4, 1e-4])
    world = world_covariance(covariance, POSE, BASE_CAM)
    nominal = POSE @ np.linalg.inv(BASE_CAM)
    noise = rng.multivariate_normal(np.zeros(6), covariance, 4000)
    sampled = POSE @ motion_to_pose(noise) @ np.linalg.inv(BASE_CAM)
    # ROS reads position error along the world axes and rotation error about them.
    position = sampled[:, :3, 3] - nominal[:3, 3]
    rotation = pose_to_motion(sampled @ np.linalg.inv(nominal))[:, 3:]
    np.testing.assert_allclose(np.cov(position.T), world[:3, :3], rtol=0.15, atol=2e-7)
    np.testing.assert_allclose(np.cov(rotation.T), world[3:, 3:], rtol=0.15, atol=2e-5)


def test_diagnostics_carry_the_label_free_figures_and_the_pose_std() -> None:
    stats = NodeStats(rate_warning_ratio=0.5)
    motion_filter = MotionFilter(None)
    fused = motion_filter.update(np.zeros(6), np.full(6, 1e-6), 4.0)
    covariance = np.diag([1e-6, 1e-6, 2e-6, 1e-4, 1e-4, 1e-4])
    for i, ratio in enumerate((0.2, 0.4, 0.3)):
        answer = TrackedPose(
            stamp_ns=i + 1,
            pose=np.eye(4),
            state=TrackState.TRACKING,
            chain_length=i + 1,
            processing_s=0.01,
            relative=np.eye(4),
            anchor_stamp_ns=i,
            fusion=fused,
            covariance=covariance,
            image_ratio=ratio,
            consistency=(0.25, 0.05) if i == 2 else None,
        )
        stats.on_answer(answer, 0.01, 0.01)
    values = stats.report({}).values
    assert values["label_free_image_ratio_median"] == "0.3"
    assert values["label_free_consistency_translation_median"] == "0.25"
    assert values["label_free_consistency_pairs"] == "1"
    assert float(values["pose_std_position_m"]) == np.sqrt(4e-6)
    stats.on_reset()
    assert stats.report({}).values["label_free_image_ratio_median"] == ""
