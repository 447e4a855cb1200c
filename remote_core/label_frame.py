"""Scoring in the labels' frame: the tracker runs in the camera's frame, the files and metrics are
in the frame the labels were given in (a tracker marker's, a robot tool's).

With X = T_tool_cam (``camera_to_tool``; T_world_cam = T_world_tool @ X):

- the tracker starts at the camera's first labelled pose, T_world_tool_0 @ X, and chains its
  own relative motions in the camera frame (``LabelFrame.camera_sequence``);
- the scored trajectory is mapped back (``LabelFrame.to_labels``): the ground truth is the
  labels as read, the estimate is the camera chain in the tool frame, T_world_tool_est_i =
  T_world_tool_0 @ X @ D_i @ inv(X), D_i = inv(T_cam_est_0) @ T_cam_est_i with its translation
  multiplied by ``translation_scale`` (a calibration's label metres per tracker metre; 1 without
  one). The estimate starts exactly at the labelled first pose.

Rotation errors per pair (ROT) are the same in both frames (the error rotation is conjugated by
X); ATE and RTE are measured at the tool's origin instead of the camera's, so they differ by
the lever. Metrics are the paper's (remote_core.metrics) on the mapped trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from remote_core.data.tool_frame import (
    camera_to_tool_to_list,
    check_camera_to_tool,
    label_poses,
    with_camera_to_tool,
)
from remote_core.geometry import invert_pose, rot_to_quat

if TYPE_CHECKING:
    from remote_core.evaluate import Trajectory

Array = NDArray[np.float64]

IDENTITY_SOURCE = "identity (no camera_to_tool given: the labels are taken as the camera's)"


@dataclass(frozen=True)
class LabelFrame:
    """X and where it came from; see the module docstring.

    ``camera_to_tool``: 4x4 X = T_tool_cam (metres). ``source``: e.g. ``"--camera-to-tool"``,
    ``"calibration:calib.yaml"``, ``"checkpoint:ckpt.pt"``, ``"bag metadata"`` or
    ``IDENTITY_SOURCE``. ``translation_scale``: factor on the tracker's relative translations
    (label metres per tracker metre) and ``scale_source`` what gave it (None: not applied).
    """

    camera_to_tool: Array = field(repr=False)
    source: str
    translation_scale: float = 1.0
    scale_source: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "camera_to_tool", check_camera_to_tool(self.camera_to_tool, self.source)
        )
        if not (np.isfinite(self.translation_scale) and self.translation_scale > 0):
            raise ValueError(
                f"{self.scale_source or self.source}: translation_scale must be a finite "
                f"positive number, got {self.translation_scale}"
            )

    @classmethod
    def identity(cls) -> LabelFrame:
        """Labels taken as the camera's poses (no X known)."""
        return cls(np.eye(4), IDENTITY_SOURCE)

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.camera_to_tool, np.eye(4)))

    def camera_sequence(self, seq: Any) -> Any:
        """``seq`` with its poses the camera's: its labels (``label_poses``) @ X."""
        return with_camera_to_tool(seq, self.camera_to_tool)

    def to_labels(self, trajectory: Trajectory, seq: Any) -> Trajectory:
        """``trajectory`` (tracked on ``camera_sequence(seq)``) in the labels' frame: ground
        truth = ``seq``'s labels at the scored frames, estimate as the module docstring says;
        the priors' chains (``prior_estimates``, chained in the camera frame beside the
        estimate, in the tracker's unit) are mapped the same way, and the relative estimates
        are conjugated by X (translations scaled) too."""
        X = self.camera_to_tool
        X_inv = invert_pose(X)
        labels = label_poses(seq)[trajectory.indices]

        def chain_in_labels(camera_poses: Array) -> Array:
            if not len(camera_poses):
                return np.empty_like(camera_poses)
            motion = invert_pose(camera_poses[0]) @ camera_poses
            motion[:, :3, 3] *= self.translation_scale
            poses = labels[0] @ X @ motion @ X_inv
            poses[0] = labels[0]
            return poses

        relatives = []
        for a, b, rel in trajectory.relative_estimates:
            scaled = np.array(rel, dtype=np.float64)
            scaled[:3, 3] *= self.translation_scale
            relatives.append((a, b, X @ scaled @ X_inv))
        return replace(
            trajectory,
            estimate=chain_in_labels(trajectory.estimate),
            ground_truth=labels,
            relative_estimates=relatives,
            prior_estimates={
                name: chain_in_labels(poses) for name, poses in trajectory.prior_estimates.items()
            },
        )

    def to_json(self) -> dict[str, Any]:
        """The metrics JSON's ``label_frame`` entry."""
        X = self.camera_to_tool
        frame = (
            "labels as given (no camera_to_tool: taken as the camera's)"
            if self.is_identity
            else "tool (the labels' frame; camera poses = tool poses @ camera_to_tool)"
        )
        return {
            "frame": frame,
            "trajectories": "estimate.tum and ground_truth.tum are in this frame; the estimate "
            "starts at the labelled first pose",
            "camera_to_tool": camera_to_tool_to_list(X),
            "camera_to_tool_translation_m": [float(v) for v in X[:3, 3]],
            "camera_to_tool_quaternion_wxyz": [float(v) for v in rot_to_quat(X[:3, :3])],
            "source": self.source,
            "translation_scale": float(self.translation_scale),
            "translation_scale_source": self.scale_source,
        }
