"""How well the published covariance matches the errors on a labelled sequence.

`remote evaluate`'s metrics JSON (``covariance``, via `remote_core.evaluate.prior_report`)
and ``bench/fit_covariance.py`` read the tracked pairs (`remote_core.evaluate.Trajectory`'s
``pair_checks``) against the ground truth, two ways:

* per pair: the chained pair motion's error over its published std (translation m, rotation
  vector rad, the anchor's camera frame);
* per pose: the chained pose's body-frame error ``log(inv(T_est) T_true)`` over the published
  pose covariance's std (`remote_core.tracked_pose.TrackedPose.covariance`).

Each gives the mean square per component: 1 where the covariance is calibrated, above 1 where it
is too narrow (the navigation stack trusts the pose too much).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from remote_core.covariance_calibration import CalibrationPair
from remote_core.geometry import relative_pose
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.pair_error import COMPONENTS

if TYPE_CHECKING:
    from remote_core.evaluate import Trajectory


def calibration_pairs(trajectory: Trajectory, seq) -> list[CalibrationPair]:
    """The tracked pairs of ``trajectory`` with a published variance, both ends with valid
    ground truth in ``seq``, and the pose scored at the pair's frame."""
    return [pair for _check, pair in _labelled(trajectory, seq)]


def covariance_report(trajectory: Trajectory, seq) -> dict[str, Any]:
    """``pairs`` and ``normalised_error_variance`` (per component, per pair), ``poses`` and
    ``pose_normalised_error_variance`` (per component, per scored pose with a published
    covariance); None where there is none."""
    pair_z, pose_z = [], []
    for check, pair in _labelled(trajectory, seq):
        pair_z.append(pair.pair_error / np.sqrt(pair.variance))
        if check.get("pose_covariance") is not None:
            std = np.sqrt(np.diag(np.asarray(check["pose_covariance"], dtype=np.float64)))
            pose_z.append(pair.pose_error / std)
    return {
        "pairs": len(pair_z),
        "normalised_error_variance": _per_component(pair_z),
        "poses": len(pose_z),
        "pose_normalised_error_variance": _per_component(pose_z),
    }


def _labelled(trajectory: Trajectory, seq) -> Iterator[tuple[dict[str, Any], CalibrationPair]]:
    """(pair check, its `CalibrationPair`) for the checks `calibration_pairs` keeps."""
    gt = np.asarray(seq.poses, dtype=np.float64)
    valid = np.asarray(seq.valid, dtype=bool)
    estimate = dict(zip(trajectory.indices.tolist(), trajectory.estimate, strict=True))
    for check in trajectory.pair_checks:
        a, b = check["anchor"], check["frame"]
        if check["variance"] is None or not (valid[a] and valid[b]) or b not in estimate:
            continue
        motion = np.asarray(check["motion"], dtype=np.float64)
        yield (
            check,
            CalibrationPair(
                relative=motion_to_pose(motion),
                variance=np.asarray(check["variance"], dtype=np.float64),
                span=float(b - a),
                pair_error=motion - pose_to_motion(relative_pose(gt[a], gt[b])),
                pose_error=pose_to_motion(relative_pose(estimate[b], gt[b])),
            ),
        )


def _per_component(z: list[np.ndarray]) -> dict[str, float | None] | None:
    if not z:
        return None
    means = np.mean(np.square(z), axis=0)
    return {
        name: float(v) if math.isfinite(v) else None
        for name, v in zip(COMPONENTS, means, strict=True)
    }
