"""Label-free checks of the network's per-pair motion on the user's own video.

Two checks, each a figure per pair and summarised over a run (``remote evaluate``'s JSON,
/diagnostics through the tracker's `remote_core.fusion.FusionStatus`):

* **Self-consistency** (`composition_disagreement`): the pairs (i, i+k) and (i+k, i+2k),
  composed, must give the pair (i, i+2k). The disagreement, relative to the predicted
  translation, measures the network's noise; a consistent bias passes it (NOTES §6).
* **The prediction against the image** (`flow_explanation_ratio` on a dense flow,
  `track_explanation_ratio` on sparse tracks, which the tracker uses): a relative motion (R, t)
  predicts where each pixel may move. Derotate the measured flow with R and the intrinsics; the
  rest is parallax along the epipolar line through the focus of expansion (the epipole of t),
  whatever the depth. The residual perpendicular to that line is what the predicted rotation and
  translation direction cannot explain. Its median over the valid pixels, divided by the median
  flow magnitude (the same residual under zero motion, where the flow itself is unexplained),
  is the ratio: well below 1 when the prediction explains the image, near or above 1 when it
  does not. A flow of random directions against a random line leaves about 2/pi = 0.64 of its
  magnitude perpendicular, so the ratio of an uninformative prediction is about 0.6-1.

Frames: the relative motion is ``inv(T_a) @ T_b`` (camera a's frame); the flow goes from image
a to image b, pixels ``[dx, dy]`` at the image size the intrinsics K [3, 3] describe.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import rotation_angle
from remote_core.image_motion import SparseTracks

_MIN_FLOW_PX = 1e-3
"""Below this median flow magnitude (pixels) the ratio is undefined (nothing moved)."""
MIN_CANDIDATES = 32
"""Fewer textured grid points than this: too little texture to judge the images' match."""
MIN_SUPPORT = 0.1
"""Below this fraction of textured points tracked there and back, images a and b do not show
the same surface (the simulator's uniform-noise frames: 0.02-0.04; its scenes: 0.24-0.87)."""


def default_intrinsics(height: int, width: int, fov_deg: float = 90.0) -> NDArray[np.float64]:
    """A pinhole K [3, 3] with the horizontal field of view ``fov_deg`` and the principal
    point at the image centre, for an image of ``height`` x ``width`` pixels."""
    focal = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def scale_intrinsics(
    K: ArrayLike, native_size: tuple[int, int], crop_box: tuple[int, int, int, int] | None,
    input_size: tuple[int, int],
) -> NDArray[np.float64]:  # fmt: skip
    """K [3, 3] of a native image (height, width) after cutting ``crop_box`` (x, y, width,
    height; None: none) and resizing to ``input_size`` (height, width)."""
    K = np.array(K, dtype=np.float64)
    x0, y0, w, h = crop_box if crop_box is not None else (0, 0, native_size[1], native_size[0])
    K[0, 2] -= x0
    K[1, 2] -= y0
    sx, sy = input_size[1] / w, input_size[0] / h
    # Pixel centres: (u + 0.5) scales, so u' = (u + 0.5) s - 0.5.
    K[0, 0] *= sx
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1] *= sy
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def flow_explanation_ratio(
    flow: ArrayLike,
    relative: ArrayLike,
    K: ArrayLike,
    valid: ArrayLike | None = None,
) -> float:
    """How much of the measured ``flow`` [H, W, 2] (pixels, image a -> b) the relative motion
    ``relative`` [4, 4] (``inv(T_a) @ T_b``) leaves unexplained, as a ratio to zero motion (the
    module docstring): median perpendicular epipolar residual / median flow magnitude over the
    ``valid`` [H, W] pixels (None: all). NaN when fewer than 16 pixels are valid or nothing
    moved (median flow under 1e-3 px)."""
    F = np.asarray(flow, dtype=np.float64)
    if F.ndim != 3 or F.shape[2] != 2:
        raise ValueError(f"flow: expected [H, W, 2] pixels, got shape {F.shape}")
    T = np.asarray(relative, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"relative: expected a 4x4 pose, got shape {T.shape}")
    K = np.asarray(K, dtype=np.float64)
    height, width = F.shape[:2]
    mask = np.ones((height, width), bool) if valid is None else np.asarray(valid, dtype=bool)
    mask = mask & np.all(np.isfinite(F), axis=2)
    if mask.sum() < 16:
        return math.nan
    rows, cols = np.nonzero(mask)
    start = np.stack([cols, rows], axis=1).astype(np.float64)
    return track_explanation_ratio(start, F[rows, cols], T, K)


def image_check_ratio(tracks: SparseTracks, relative: ArrayLike, K: ArrayLike) -> float:
    """The tracker's image check of one pair: `track_explanation_ratio` on ``tracks``; infinite
    when the images do not match (at least `MIN_CANDIDATES` textured points, under
    `MIN_SUPPORT` of them tracked: no motion of the network's can be explained by them); NaN
    when it cannot judge (too little texture, too few tracks, nothing moved)."""
    if tracks.candidates >= MIN_CANDIDATES and tracks.support < MIN_SUPPORT:
        return math.inf
    return track_explanation_ratio(tracks.start, tracks.displacement, relative, K)


def track_explanation_ratio(
    start: ArrayLike, displacement: ArrayLike, relative: ArrayLike, K: ArrayLike
) -> float:
    """`flow_explanation_ratio` on sparse tracks: points ``start`` [N, 2] (x, y pixels of
    image a) that moved by ``displacement`` [N, 2] (pixels; e.g.
    `remote_core.image_motion.track_points`). NaN with fewer than 16 points or when nothing
    moved (median displacement under 1e-3 px)."""
    points = np.asarray(start, dtype=np.float64).reshape(-1, 2)
    measured = np.asarray(displacement, dtype=np.float64).reshape(-1, 2)
    if len(points) != len(measured):
        raise ValueError(f"start and displacement: {len(points)} and {len(measured)} points")
    if len(points) < 16:
        return math.nan
    magnitude = float(np.median(np.linalg.norm(measured, axis=1)))
    if magnitude < _MIN_FLOW_PX:
        return math.nan
    p_a = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    T = np.asarray(relative, dtype=np.float64)
    residual = epipolar_residual(p_a, measured, T, np.asarray(K, dtype=np.float64))
    return float(np.median(np.abs(residual))) / magnitude


def epipolar_residual(
    pixels: NDArray[np.float64],
    flow: NDArray[np.float64],
    relative: NDArray[np.float64],
    K: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per pixel [N], the signed distance (pixels) of the flow's end point in image b from the
    epipolar line the motion allows: through the derotated start point and the epipole.
    ``pixels`` [N, 3] homogeneous image-a pixels, ``flow`` [N, 2]. With no translation the
    line degenerates to the point: the distance is the derotated flow's length."""
    R, t = relative[:3, :3], relative[:3, 3]
    # A point X_a in camera a is X_b = R^T (X_a - t) in camera b.
    H = K @ R.T @ np.linalg.inv(K)
    rotated = pixels @ H.T
    rotated = rotated[:, :2] / rotated[:, 2:3]
    end = pixels[:, :2] + flow
    epipole = K @ (-R.T @ t)
    if np.linalg.norm(t) < 1e-12:
        return np.linalg.norm(end - rotated, axis=1)
    start_h = np.concatenate([rotated, np.ones((len(rotated), 1))], axis=1)
    lines = np.cross(start_h, epipole[None, :])
    norm = np.linalg.norm(lines[:, :2], axis=1)
    end_h = np.concatenate([end, np.ones((len(end), 1))], axis=1)
    distance = (lines * end_h).sum(axis=1) / np.maximum(norm, 1e-12)
    # Where the start point is the epipole itself, any direction is allowed: no residual.
    return np.where(norm > 1e-9, distance, 0.0)


def composition_disagreement(
    first: ArrayLike, second: ArrayLike, direct: ArrayLike
) -> tuple[float, float]:
    """Self-consistency of three relative poses [4, 4]: ``first`` (i -> i+k), ``second``
    (i+k -> i+2k) and ``direct`` (i -> i+2k). Returns (translation disagreement |t(first @
    second) - t(direct)| relative to |t(direct)| (NaN for a zero translation), rotation
    disagreement in degrees)."""
    composed = np.asarray(first, dtype=np.float64) @ np.asarray(second, dtype=np.float64)
    direct = np.asarray(direct, dtype=np.float64)
    gap = float(np.linalg.norm(composed[:3, 3] - direct[:3, 3]))
    length = float(np.linalg.norm(direct[:3, 3]))
    relative = gap / length if length > 0 else math.nan
    angle = float(np.degrees(rotation_angle(np.linalg.inv(direct[:3, :3]) @ composed[:3, :3])))
    return relative, angle


class CheckHistory:
    """The label-free figures of the last ``size`` pairs, summarised for /diagnostics and
    ``remote evaluate``: medians of the image-check ratio and of the self-consistency
    disagreement, and the fusion's mean network weight and inflations."""

    def __init__(self, size: int = 200) -> None:
        self.size = int(size)
        self.clear()

    def clear(self) -> None:
        """Forget every pair."""
        self._ratios: deque[float] = deque(maxlen=self.size)
        self._translation: deque[float] = deque(maxlen=self.size)
        self._rotation: deque[float] = deque(maxlen=self.size)
        self._weights: deque[float] = deque(maxlen=self.size)
        self._inflation: deque[float] = deque(maxlen=self.size)
        self._motion: deque[float] = deque(maxlen=self.size)
        self._unmatched: deque[bool] = deque(maxlen=self.size)

    def add(
        self,
        ratio: float,
        consistency: tuple[float, float] | None,
        fused: Any | None = None,
        motion_px: float = math.nan,
    ) -> None:
        """One pair's image-check ratio (NaN: not run), consistency figures (None: not run),
        `remote_core.fusion.FusedMotion` (None: no filter) and measured image motion (median
        pixels at the network input; NaN: not measured)."""
        if math.isfinite(ratio):
            self._ratios.append(float(ratio))
        self._unmatched.append(ratio == math.inf)
        if math.isfinite(motion_px):
            self._motion.append(float(motion_px))
        if consistency is not None:
            translation, rotation = consistency
            if math.isfinite(translation):
                self._translation.append(float(translation))
            self._rotation.append(float(rotation))
        if fused is not None:
            self._weights.append(float(np.mean(fused.network_weight)))
            self._inflation.append(float(fused.image_inflation * fused.innovation_inflation))

    def summary(self) -> dict[str, float]:
        """``image_ratio_median`` (below 1: the predictions explain the measured flow),
        ``consistency_translation_median`` (relative to the predicted translation),
        ``consistency_rotation_median_deg``, ``image_unmatched_pairs`` (pairs whose images
        did not match, `image_check_ratio`), ``fusion_network_weight_mean`` (0: the prior,
        1: the network), ``fusion_inflation_median``, ``image_motion_px_median`` (the
        measured motion per pair, pixels at the network input), and the pair counts; NaN where
        no pair gave the figure."""

        def median(values: deque[float]) -> float:
            return float(np.median(values)) if values else math.nan

        return {
            "image_ratio_median": median(self._ratios),
            "image_ratio_pairs": len(self._ratios),
            "image_unmatched_pairs": sum(self._unmatched),
            "image_motion_px_median": median(self._motion),
            "consistency_translation_median": median(self._translation),
            "consistency_rotation_median_deg": median(self._rotation),
            "consistency_pairs": len(self._rotation),
            "fusion_network_weight_mean": (
                float(np.mean(self._weights)) if self._weights else math.nan
            ),
            "fusion_inflation_median": median(self._inflation),
        }
