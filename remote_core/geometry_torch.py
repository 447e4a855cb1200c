"""Differentiable quaternion math in torch, batched over leading dimensions.

Same conventions as ``remote_core.geometry`` (quaternions ``[w, x, y, z]``, canonical sign
``w >= 0``, ``log q = v / |v| * acos(w)``), written so that values and gradients stay finite at
the identity: square roots and divisions only ever see safe operands, the small-angle branch
uses Taylor series, and ``torch.where`` picks between branches that are both finite.

At exactly ``w = 0`` the sign is left as given (no tie-break on x, y, z as in the numpy module);
the loss never needs it and the branch would add a discontinuity to the gradient.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Below this |v| the log/exp ratios use their series; series error O(|v|^4) ~ 1e-16 here.
_SMALL_ANGLE = 1e-4
# Quaternions shorter than this are treated as having this length (avoids 0/0).
_MIN_NORM = 1e-12


def _check_last_dim(x: Tensor, size: int, name: str) -> None:
    if x.ndim == 0 or x.shape[-1] != size:
        raise ValueError(f"{name}: expected shape (..., {size}), got {tuple(x.shape)}")


def normalize_quat(q: Tensor) -> Tensor:
    """Unit quaternion [..., 4] with w >= 0 from ``q`` [..., 4] (any non-zero length)."""
    _check_last_dim(q, 4, "q")
    norm_sq = (q * q).sum(dim=-1, keepdim=True)
    q = q / torch.sqrt(norm_sq.clamp_min(_MIN_NORM**2))
    return torch.where(q[..., :1] < 0, -q, q)


def quat_conj(q: Tensor) -> Tensor:
    """Conjugate [w, -x, -y, -z] of ``q`` [..., 4]."""
    _check_last_dim(q, 4, "q")
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` [..., 4] (rotation ``b`` first); sign not canonicalised."""
    _check_last_dim(a, 4, "a")
    _check_last_dim(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_to_rot(q: Tensor) -> Tensor:
    """Rotation matrix [..., 3, 3] of ``q`` [..., 4] (normalised first)."""
    w, x, y, z = normalize_quat(q).unbind(-1)
    rows = [
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ]
    return torch.stack(rows, dim=-2)


def quat_log(q: Tensor) -> Tensor:
    """Quaternion log [..., 3] of ``q`` [..., 4] (normalised to w >= 0 first): ``v/|v| acos(w)``,
    0 at the identity; length = half the rotation angle (radians). ``acos(w)`` is evaluated as
    ``atan2(|v|, w)``, which has a finite gradient everywhere including w = 1."""
    q = normalize_quat(q)
    w, v = q[..., 0], q[..., 1:]
    n_sq = (v * v).sum(dim=-1)
    small = n_sq < _SMALL_ANGLE**2
    n = torch.sqrt(torch.where(small, torch.ones_like(n_sq), n_sq))
    w_safe = torch.where(small, w, torch.ones_like(w))
    ratio = torch.where(small, (1 - n_sq / 3) / w_safe, torch.atan2(n, w) / n)
    return v * ratio.unsqueeze(-1)


def quat_exp(v: Tensor) -> Tensor:
    """Unit quaternion [..., 4] ``[cos|v|, sin|v| v/|v|]`` of ``v`` [..., 3], sign canonicalised
    (w >= 0); inverse of ``quat_log`` for ``|v| < pi/2``."""
    _check_last_dim(v, 3, "v")
    n_sq = (v * v).sum(dim=-1)
    small = n_sq < _SMALL_ANGLE**2
    n = torch.sqrt(torch.where(small, torch.ones_like(n_sq), n_sq))
    sinc = torch.where(small, 1 - n_sq / 6, torch.sin(n) / n)
    cos = torch.where(small, 1 - n_sq / 2, torch.cos(n))
    q = torch.cat([cos.unsqueeze(-1), v * sinc.unsqueeze(-1)], dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)
