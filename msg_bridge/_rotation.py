"""Rotation matrix <-> unit quaternion in ROS order (x, y, z, w), batched over leading dims.

msg_bridge keeps this tiny helper instead of importing remote_core (dependencies point one way).
"""

from __future__ import annotations

import math

import numpy as np


def _single_rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """One 3x3 rotation -> x, y, z, w; plain floats, as the batched version is slow for one."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    trace = m00 + m11 + m22
    largest = max(m00, m11, m22, trace)
    if largest == trace:
        q = [m21 - m12, m02 - m20, m10 - m01, 1 + trace]
    elif largest == m00:
        q = [1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12]
    elif largest == m11:
        q = [m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20]
    else:
        q = [m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01]
    scale = math.copysign(1.0 / math.sqrt(sum(v * v for v in q)), q[3] if q[3] else 1.0)
    return np.array([v * scale for v in q])


def rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as x, y, z, w with w >= 0.

    Uses the numerically stable branch per matrix (largest of w, x, y, z first, as Shepperd).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (3, 3):
        return _single_rotation_to_quaternion_xyzw(R)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # Four times the square of x, y, z and w (up to the unit norm), one candidate row each.
    candidates = np.stack(
        [
            np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], axis=-1),
            np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], axis=-1),
            np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], axis=-1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + trace], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(np.stack([m00, m11, m22, trace], axis=-1), axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quaternion_xyzw_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as x, y, z, w (normalised here) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R
