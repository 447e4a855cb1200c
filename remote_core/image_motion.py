"""Measured image motion between two network inputs: sparse Lucas-Kanade tracks.

What the label-free image check (`remote_core.consistency.track_explanation_ratio`) holds the
network's motion against, on every backend (the int8 ONNX Runtime graph gives no flow). Points on
a regular grid inside the field of view are tracked from image a to image b with OpenCV's
pyramidal Lucas-Kanade and back again; a point is kept when both passes converge on texture
(minimum-eigenvalue threshold) and the backward track returns within ``max_round_trip_px`` of
its start. Specular highlights are masked: the light sits at the scope's tip, so they move with
the camera and would read as no motion.

Pixels are those of the network input (the image the intrinsics `Tracker._intrinsics_at_input`
describe); sub-pixel motion is measured to about 0.05 px on textured simulator mucosa
(test/test_image_motion.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class TrackSettings:
    """Constants of the sparse tracker; the defaults are the tracker's."""

    grid_step_px: int = 6
    """Spacing of the grid of start points (pixels)."""
    window_px: int = 11
    """Lucas-Kanade window side (pixels, odd)."""
    pyramid_levels: int = 2
    """Pyramid levels above the full image (motion up to about 2^levels x window / 2 pixels)."""
    min_eigenvalue: float = 1e-3
    """OpenCV's ``minEigThreshold``: below it a window has too little texture to track."""
    max_round_trip_px: float = 0.25
    """A point whose a -> b -> a track ends further than this from its start is dropped."""
    highlight_level: float = 0.92
    """Grey level (0-1) at and above which a pixel is a specular highlight."""
    border_px: int = 4
    """Margin kept clear of the image edge and of invalid pixels (pixels)."""


@dataclass(frozen=True)
class SparseTracks:
    """Points tracked from image a to image b: ``start`` and ``end`` [N, 2] (x, y pixels)."""

    start: NDArray[np.float64]
    end: NDArray[np.float64]
    candidates: int = 0
    """Grid points on enough texture that the forward track converged: ``len(start)`` of them
    also came back (few of many: images a and b do not show the same surface)."""

    @property
    def support(self) -> float:
        """The fraction of ``candidates`` kept (NaN without candidates)."""
        return len(self.start) / self.candidates if self.candidates else float("nan")

    @property
    def displacement(self) -> NDArray[np.float64]:
        """``end - start`` [N, 2], pixels."""
        return self.end - self.start

    def median_motion_px(self) -> float:
        """The median displacement length (pixels); NaN without points."""
        if len(self.start) == 0:
            return float("nan")
        return float(np.median(np.linalg.norm(self.displacement, axis=1)))


def to_grey(image: ArrayLike) -> NDArray[np.uint8]:
    """A network input ([3, H, W] or [1, 3, H, W] RGB float in [0, 1]) as [H, W] uint8 grey."""
    array = np.asarray(image, dtype=np.float32)
    if array.ndim == 4 and array.shape[0] == 1:
        array = array[0]
    if array.ndim != 3 or array.shape[0] != 3:
        raise ValueError(f"image: expected [3, H, W] RGB in [0, 1], got shape {array.shape}")
    grey = 0.299 * array[0] + 0.587 * array[1] + 0.114 * array[2]
    return np.clip(np.rint(grey * 255.0), 0, 255).astype(np.uint8)


def track_points(
    grey_a: NDArray[np.uint8],
    grey_b: NDArray[np.uint8],
    valid: ArrayLike | None = None,
    settings: TrackSettings | None = None,
) -> SparseTracks:
    """Track a grid of points from ``grey_a`` to ``grey_b`` ([H, W] uint8, same shape) inside
    ``valid`` [H, W] (None: everywhere), highlights and the border excluded (module docstring)."""
    s = settings or TrackSettings()
    if grey_a.shape != grey_b.shape or grey_a.ndim != 2:
        raise ValueError(f"grey images: expected two [H, W] of one shape, got "
                         f"{grey_a.shape} and {grey_b.shape}")  # fmt: skip
    usable = np.ones(grey_a.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    highlight = (np.maximum(grey_a, grey_b) >= s.highlight_level * 255.0) | ~usable
    keep_out = cv2.dilate(highlight.astype(np.uint8), np.ones((3, 3), np.uint8),
                          iterations=s.border_px + s.window_px // 2)  # fmt: skip
    height, width = grey_a.shape
    margin = s.border_px + s.window_px // 2
    step = s.grid_step_px
    ys, xs = np.mgrid[margin : height - margin : step, margin : width - margin : step]
    xs, ys = xs.ravel(), ys.ravel()
    inside = keep_out[ys, xs] == 0
    start = np.stack([xs[inside], ys[inside]], axis=1).astype(np.float32)
    if len(start) == 0:
        return SparseTracks(np.zeros((0, 2)), np.zeros((0, 2)))
    end, forward_ok = _lucas_kanade(grey_a, grey_b, start[:, None], s)
    back, backward_ok = _lucas_kanade(grey_b, grey_a, end, s)
    end, back = end[:, 0].astype(np.float64), back[:, 0].astype(np.float64)
    round_trip = np.linalg.norm(back - start, axis=1)
    in_image = np.all((end >= 0) & (end <= [width - 1, height - 1]), axis=1)
    good = (forward_ok[:, 0] == 1) & (backward_ok[:, 0] == 1) & in_image
    good &= np.isfinite(round_trip) & (round_trip <= s.max_round_trip_px)
    candidates = int(np.count_nonzero(forward_ok[:, 0] == 1))
    return SparseTracks(start[good].astype(np.float64), end[good], candidates)


def _lucas_kanade(
    grey_from: NDArray[np.uint8], grey_to: NDArray[np.uint8], points: NDArray[np.float32],
    s: TrackSettings,
) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:  # fmt: skip
    """OpenCV's pyramidal Lucas-Kanade: the tracked ``points`` [N, 1, 2] and their status."""
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.003)
    end, status, _error = cv2.calcOpticalFlowPyrLK(
        grey_from, grey_to, points, None, winSize=(s.window_px, s.window_px),
        maxLevel=s.pyramid_levels, criteria=criteria, minEigThreshold=s.min_eigenvalue,
    )  # fmt: skip
    return np.asarray(end, dtype=np.float32), np.asarray(status, dtype=np.uint8)
