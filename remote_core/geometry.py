"""Rigid-body geometry in numpy: quaternions, rotation matrices, SE(3) poses, pose vectors.

Conventions (DESIGN.md):

- Quaternions are ``[w, x, y, z]`` (Hamilton, scalar first), unit norm, canonical sign ``w >= 0``.
  At ``w == 0`` (a 180 degree rotation) the sign is fixed by the first non-zero of ``x, y, z``
  being positive, so ``q`` and ``-q`` always map to the same canonical quaternion.
- Poses are 4x4 float64 homogeneous matrices, camera-to-world (``T_world_cam``), metres.
- The relative pose from ``a`` to ``b`` is ``inv(T_a) @ T_b`` (``b`` expressed in ``a``'s frame).
- Pose vectors are ``[tx, ty, tz, qw, qx, qy, qz]`` (metres, unit quaternion).
- Quaternion log follows the paper (NOTES §2): ``log q = v / |v| * acos(w)`` for ``q = [w, v]``,
  0 for ``|v| = 0``; its length is half the rotation angle. ``quat_exp`` is its exact inverse.

Every function is batched over leading dimensions and returns float64 arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# Below this |v| (half-angle sine) the log/exp ratios use their Taylor series; the series error
# is O(|v|^4), far below float64 resolution at this threshold.
_SMALL_ANGLE = 1e-6


def _as_array(x: ArrayLike, trailing: tuple[int, ...], name: str) -> Array:
    """Convert to float64 and check the trailing shape; raises ValueError naming the argument."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim < len(trailing) or arr.shape[arr.ndim - len(trailing) :] != trailing:
        dims = ", ".join(map(str, trailing))
        raise ValueError(f"{name}: expected shape (..., {dims}), got {arr.shape}")
    return arr


def _canonical_sign(q: Array) -> Array:
    """+1 or -1 per quaternion so that ``sign * q`` has w > 0, or the first non-zero of x, y, z
    positive when w == 0 (a zero quaternion gets +1)."""
    sign = np.ones(q.shape[:-1])
    decided = np.zeros(q.shape[:-1], dtype=bool)
    for k in range(4):
        component = q[..., k]
        here = ~decided & (component != 0)
        sign = np.where(here & (component < 0), -1.0, sign)
        decided |= here
    return sign


def normalize_quat(q: ArrayLike) -> Array:
    """Scale ``q`` [..., 4] (w, x, y, z) to unit norm and canonical sign (w >= 0).

    Raises ValueError for a zero or non-finite quaternion.
    """
    arr = _as_array(q, (4,), "q")
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0):
        raise ValueError("q: cannot normalise a zero or non-finite quaternion")
    unit = arr / norm
    return unit * _canonical_sign(unit)[..., None]


def quat_conj(q: ArrayLike) -> Array:
    """Conjugate [w, -x, -y, -z] of ``q`` [..., 4]; the inverse rotation for unit ``q``."""
    q = _as_array(q, (4,), "q")
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a * b`` [..., 4] (rotation ``b`` first, then ``a``).

    The result is the plain product: its sign is not canonicalised (use ``normalize_quat``).
    """
    a = _as_array(a, (4,), "a")
    b = _as_array(b, (4,), "b")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_rot(q: ArrayLike) -> Array:
    """Rotation matrix [..., 3, 3] of quaternion ``q`` [..., 4] (normalised first)."""
    w, x, y, z = np.moveaxis(normalize_quat(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rot_to_quat(R: ArrayLike) -> Array:
    """Unit quaternion [..., 4] (w >= 0) of rotation matrix ``R`` [..., 3, 3].

    Shepperd's method: the quaternion component with the largest magnitude is computed from the
    matching diagonal combination, the others from off-diagonal sums, so the result is accurate
    at every angle including 180 degrees. A slightly non-orthonormal ``R`` gives the quaternion
    of a nearby rotation.
    """
    R = _as_array(R, (3, 3), "R")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # 4 * q_k^2 for k = w, x, y, z; pick the largest per matrix.
    four_sq = np.stack(
        [1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1
    )
    branch = np.argmax(four_sq, axis=-1)
    # Off-diagonal combinations: (R21 - R12), (R02 - R20), (R10 - R01), (R10 + R01), ...
    d_x = R[..., 2, 1] - R[..., 1, 2]
    d_y = R[..., 0, 2] - R[..., 2, 0]
    d_z = R[..., 1, 0] - R[..., 0, 1]
    s_xy = R[..., 1, 0] + R[..., 0, 1]
    s_xz = R[..., 0, 2] + R[..., 2, 0]
    s_yz = R[..., 2, 1] + R[..., 1, 2]
    # Each candidate is 4 * q_k * q (scaled quaternion); divide by 2 * sqrt(four_sq_k) = 4|q_k|.
    candidates = np.stack(
        [
            np.stack([four_sq[..., 0], d_x, d_y, d_z], -1),
            np.stack([d_x, four_sq[..., 1], s_xy, s_xz], -1),
            np.stack([d_y, s_xy, four_sq[..., 2], s_yz], -1),
            np.stack([d_z, s_xz, s_yz, four_sq[..., 3]], -1),
        ],
        axis=-2,
    )
    chosen = np.take_along_axis(candidates, branch[..., None, None], axis=-2)[..., 0, :]
    return normalize_quat(chosen)


def quat_log(q: ArrayLike) -> Array:
    """Quaternion log [..., 3] of ``q`` [..., 4]: ``v / |v| * acos(w)`` after normalising to the
    canonical sign (so ``q`` and ``-q`` agree); 0 at the identity. Length = half the rotation
    angle in radians, in [0, pi/2].

    ``acos(w)`` is evaluated as ``atan2(|v|, w)`` (equal for unit q, accurate near identity).
    """
    q = normalize_quat(q)
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    small = n < _SMALL_ANGLE
    safe_n = np.where(small, 1.0, n)
    safe_w = np.where(small, w, 1.0)
    ratio = np.where(small, (1.0 - n * n / 3.0) / safe_w, np.arctan2(n, w) / safe_n)
    return v * ratio[..., None]


def quat_exp(v: ArrayLike) -> Array:
    """Unit quaternion [..., 4] ``[cos|v|, sin|v| * v/|v|]`` of ``v`` [..., 3], canonicalised
    (w >= 0). Inverse of ``quat_log`` for ``|v| < pi/2``; at ``|v| = pi/2`` (180 degrees, w = 0
    up to round-off) the rotation is the same but the sign follows the canonical rule."""
    v = _as_array(v, (3,), "v")
    n = np.linalg.norm(v, axis=-1)
    small = n < _SMALL_ANGLE
    safe_n = np.where(small, 1.0, n)
    sinc = np.where(small, 1.0 - n * n / 6.0, np.sin(n) / safe_n)
    q = np.concatenate([np.cos(n)[..., None], v * sinc[..., None]], axis=-1)
    return normalize_quat(q)


def rotation_angle(R: ArrayLike) -> Array:
    """Rotation angle [...] in radians, in [0, pi], of ``R`` [..., 3, 3].

    Equal to ``arccos((trace(R) - 1) / 2)`` for a rotation, evaluated as
    ``atan2(|vee(R - R^T)| / 2, (trace(R) - 1) / 2)``, which keeps full precision near 0 and pi
    where the arccos form loses half the digits (1e-8 rad at the identity).
    """
    R = _as_array(R, (3, 3), "R")
    cos_angle = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    return np.arctan2(np.linalg.norm(skew, axis=-1) / 2.0, cos_angle)


def make_pose(R: ArrayLike, t: ArrayLike) -> Array:
    """Homogeneous pose [..., 4, 4] from rotation ``R`` [..., 3, 3] and translation ``t`` [..., 3]
    (broadcast against each other)."""
    R = _as_array(R, (3, 3), "R")
    t = _as_array(t, (3,), "t")
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def pose_to_vec(T: ArrayLike) -> Array:
    """Pose vector [..., 7] ``[tx, ty, tz, qw, qx, qy, qz]`` of pose ``T`` [..., 4, 4]."""
    T = _as_array(T, (4, 4), "T")
    return np.concatenate([T[..., :3, 3], rot_to_quat(T[..., :3, :3])], axis=-1)


def vec_to_pose(v: ArrayLike) -> Array:
    """Pose [..., 4, 4] of pose vector ``v`` [..., 7] ``[tx, ty, tz, qw, qx, qy, qz]``
    (the quaternion is normalised)."""
    v = _as_array(v, (7,), "v")
    return make_pose(quat_to_rot(v[..., 3:]), v[..., :3])


def invert_pose(T: ArrayLike) -> Array:
    """Inverse [..., 4, 4] of rigid pose ``T``: ``[R^T, -R^T t]`` (exact for a rotation R)."""
    T = _as_array(T, (4, 4), "T")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def relative_pose(T_a: ArrayLike, T_b: ArrayLike) -> Array:
    """Relative pose [..., 4, 4] from ``a`` to ``b``: ``inv(T_a) @ T_b``."""
    return invert_pose(T_a) @ _as_array(T_b, (4, 4), "T_b")


def chain_poses(T0: ArrayLike, rel: ArrayLike) -> Array:
    """Absolute poses [N+1, 4, 4] from the initial pose ``T0`` [4, 4] and N relative poses
    ``rel`` [N, 4, 4]: ``T_0 = T0``, ``T_{i+1} = T_i @ rel_i``."""
    T0 = _as_array(T0, (4, 4), "T0")
    rel = _as_array(rel, (4, 4), "rel")
    if T0.shape != (4, 4) or rel.ndim != 3:
        raise ValueError(
            f"chain_poses: expected T0 (4, 4) and rel (N, 4, 4), got {T0.shape} and {rel.shape}"
        )
    out = np.empty((rel.shape[0] + 1, 4, 4))
    out[0] = T0
    for i, step in enumerate(rel):
        out[i + 1] = out[i] @ step
    return out
