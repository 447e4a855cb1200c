"""What the tracker answers per frame (`remote_core.tracker`): its states, the per-frame
result and the check on poses handed to it.

Poses are 4x4 float64 ``T_world_cam`` (metres, camera optical frame: z forward, x right, y
down).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.fusion import FusedMotion


class PoseError(ValueError):
    """A pose handed to the tracker is not a finite 4x4 rigid transform."""


class TrackState(enum.StrEnum):
    """What the tracker did with a frame it acted on."""

    INITIALIZED = "initialized"
    """First frame after start or reset: it gets the initial pose and becomes the anchor."""
    TRACKING = "tracking"
    """A keyframe: pose chained from the anchor with the network's relative pose."""
    REANCHORED = "reanchored"
    """A gap, a confirmed size change or time jump, or recovery from LOST: pose held, the frame
    is the new anchor."""
    REJECTED = "rejected"
    """The frame failed the frame check, its size change is not confirmed yet, or the network's
    output for it was not finite: skipped, pose held, the anchor kept for the next good frame."""
    LOST = "lost"
    """A frame failed while the anchor was out of reach (beyond the pairing window, or gone):
    pose held, no anchor until a good frame re-anchors."""
    OUT_OF_ORDER = "out_of_order"
    """The stamp is not after the previous frame's: the frame is ignored."""


@dataclass(frozen=True)
class TrackedPose:
    """The tracker's answer for one frame it acted on."""

    stamp_ns: int
    """The frame's stamp (integer nanoseconds), copied to every output."""
    pose: NDArray[np.float64]
    """T_world_cam [4, 4] after this frame (held, unchanged, unless the state is TRACKING)."""
    state: TrackState
    chain_length: int
    """Relative poses chained since the last start or reset (grows the pose uncertainty)."""
    processing_s: float
    """Wall time ``push`` spent on this frame, seconds."""
    relative: NDArray[np.float64] | None = None
    """TRACKING only: the relative pose anchor -> frame, ``inv(T_anchor) @ T_frame``."""
    anchor_stamp_ns: int | None = None
    """TRACKING only: the stamp of the frame it was paired with."""
    detail: str = ""
    """Why, in words, for REANCHORED, REJECTED, LOST and OUT_OF_ORDER (INITIALIZED: where it
    starts)."""
    reason: str = ""
    """Why, as a short name to count and log by: REJECTED and LOST ``dark``, ``saturated``,
    ``uniform``, ``geometry``, ``size_change``, ``bad_output``; OUT_OF_ORDER ``stale``,
    ``time_jump``; REANCHORED ``gap``, ``size_change``, ``recovered``, ``time_jump``; empty
    otherwise."""
    network_relative: NDArray[np.float64] | None = None
    """TRACKING only: the network's own relative pose (``relative`` is the fused one when
    fusion is on, this one otherwise)."""
    fusion: FusedMotion | None = None
    """TRACKING only: what the fusion filter made of the pair (prior, weights, variances)."""
    covariance: NDArray[np.float64] | None = None
    """The pose's 6x6 covariance over [t (m), rotation vector (rad)] perturbations in the
    current camera frame, the pair errors' correlation included (`remote_core.pose_covariance`);
    None when no pair variance is known."""
    image_ratio: float = math.nan
    """TRACKING only: the label-free image check's ratio (`remote_core.consistency`; NaN when
    not run)."""
    image_motion_px: float = math.nan
    """TRACKING only: the median measured image motion of the pair (pixels at the network
    input, `remote_core.image_motion`; NaN when the image check did not run): below about a
    pixel the network has little to see (NOTES §6)."""
    consistency: tuple[float, float] | None = None
    """TRACKING only, every ``consistency_interval``-th pair: (translation disagreement relative
    to the direct pair's translation, rotation disagreement in degrees)."""

    @property
    def is_estimate(self) -> bool:
        """True when ``pose`` is a pose of this frame (INITIALIZED or TRACKING), so publishable."""
        return self.state in (TrackState.INITIALIZED, TrackState.TRACKING)


def check_pose(pose: ArrayLike, name: str = "pose") -> NDArray[np.float64]:
    """``pose`` as a float64 4x4 copy; PoseError unless it is finite and rigid (R orthonormal)."""
    T = np.array(pose, dtype=np.float64)
    if T.shape != (4, 4):
        raise PoseError(f"{name}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise PoseError(f"{name}: contains non-finite values")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise PoseError(f"{name}: the rotation block is not a rotation matrix")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise PoseError(f"{name}: the last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T
