"""Output parameterisation: raw decoder vector [B, 6] -> pose [B, 7] = [t (m), unit q (w >= 0)].

The decoder predicts z = [z_t, z_r]. Translation t = s_t * z_t (metres); rotation through the
quaternion logarithm r = s_r * z_r (radians; r = axis * half-angle, the quantity the geometric
loss compares), q = exp(r) = [cos|r|, sin|r| r / |r|], renormalised and with its sign flipped
where w < 0 (only when |r| > pi/2, a rotation beyond 180 degrees).

Why: the predecessor predicted [t, log q] x 0.01 and trained well with the log-quaternion
loss; exp(log q) keeps that, maps every output to a valid unit quaternion (no
normalisation of a free 4-vector whose scale the loss cannot see), is smooth at the identity
(inter-frame rotations are a few degrees), and the scale s_t = 0.01 m per unit matches the
1e-4 to 1e-2 m inter-frame translations at initial outputs of order 0.1-1. The scales are
config values (``translation_scale``, ``rotation_scale``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

_EPS_SQ = 1e-24  # keeps |r| and its gradient finite at r = 0; changes |r| by < 1e-12 rad


class PoseOutput(nn.Module):
    """[B, 6] raw -> [B, 7] ``[tx, ty, tz, qw, qx, qy, qz]`` (module doc)."""

    def __init__(self, translation_scale: float, rotation_scale: float):
        super().__init__()
        self.translation_scale = float(translation_scale)
        self.rotation_scale = float(rotation_scale)

    def forward(self, raw: Tensor) -> Tensor:
        t = raw[:, :3] * self.translation_scale
        r = raw[:, 3:6] * self.rotation_scale
        angle = torch.sqrt((r * r).sum(dim=1, keepdim=True) + _EPS_SQ)
        q = torch.cat([torch.cos(angle), torch.sin(angle) / angle * r], dim=1)
        q = q / torch.linalg.vector_norm(q, dim=1, keepdim=True)
        q = torch.where(q[:, :1] < 0, -q, q)
        return torch.cat([t, q], dim=1)
