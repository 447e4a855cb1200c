"""Exact optical flow of a rigid scene from depth, poses and intrinsics.

Pixel (col, row) is the image point (col, row) (OpenCV's convention). The flow from frame i
to frame j at a pixel is where its 3D point projects in frame j minus where it is in frame i,
in pixels: flow[..., 0] along columns (x), flow[..., 1] along rows (y), as
``cv2.readOpticalFlow`` and ``cv2.remap`` expect (frame_i(x) ~ frame_j(x + flow(x))).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from remote_core.geometry import invert_pose

Array = NDArray[np.float64]


def exact_flow(
    depth_i: NDArray[np.floating],
    pose_i: Array,
    pose_j: Array,
    K: Array,
    depth_j: NDArray[np.floating] | None = None,
    occlusion_tolerance: float = 0.01,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Flow [H, W, 2] float32 (pixels) from frame i to frame j and its validity mask [H, W].

    ``depth_i``: z-depth of frame i in metres [H, W]; ``pose_i``, ``pose_j``: camera-to-world
    4x4 (metres, optical frame); ``K``: 3x3 intrinsics in pixels. A pixel is valid when its
    depth is finite and positive, its point lies in front of camera j and projects inside frame
    j (0 <= x <= W - 1, 0 <= y <= H - 1), and, when ``depth_j`` is given, it is not occluded
    there: its depth in camera j is at most ``1 + occlusion_tolerance`` times ``depth_j``
    bilinearly sampled at the projection.
    Out-of-view and occluded pixels keep their geometric flow; pixels with no depth or behind
    camera j get 0.
    """
    depth_i = np.asarray(depth_i, dtype=np.float64)
    if depth_i.ndim != 2:
        raise ValueError(f"exact_flow: depth_i must be [H, W], got shape {depth_i.shape}")
    if depth_j is not None and np.shape(depth_j) != depth_i.shape:
        raise ValueError(
            f"exact_flow: depth_j shape {np.shape(depth_j)} differs from depth_i {depth_i.shape}"
        )
    height, width = depth_i.shape
    K = np.asarray(K, dtype=np.float64)
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height))
    pixels = np.stack([cols, rows, np.ones_like(cols)], axis=-1)
    finite = np.isfinite(depth_i) & (depth_i > 0)
    points_i = (pixels @ np.linalg.inv(K).T) * np.where(finite, depth_i, 1.0)[..., None]
    j_from_i = invert_pose(pose_j) @ np.asarray(pose_i, dtype=np.float64)
    # (contiguous R^T: a strided view would miss numpy's BLAS path)
    points_j = points_i @ np.ascontiguousarray(j_from_i[:3, :3].T) + j_from_i[:3, 3]
    z_j = points_j[..., 2]
    in_front = z_j > 1e-9
    projected = points_j @ K.T
    safe_z = np.where(in_front, projected[..., 2], 1.0)
    u = projected[..., 0] / safe_z
    v = projected[..., 1] / safe_z
    eps = 1e-6  # pixels: round-off must not push a point on the last row/column outside
    inside = (u >= -eps) & (u <= width - 1 + eps) & (v >= -eps) & (v <= height - 1 + eps)
    valid = finite & in_front & inside
    if depth_j is not None:
        seen = cv2.remap(
            np.asarray(depth_j, dtype=np.float32),
            np.where(valid, u, -1.0).astype(np.float32),
            np.where(valid, v, -1.0).astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        valid &= z_j <= seen * (1.0 + occlusion_tolerance)
    flow = np.stack([u - cols, v - rows], axis=-1)
    flow[~(finite & in_front)] = 0.0
    return flow.astype(np.float32), valid
