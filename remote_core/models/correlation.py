"""Local correlation (cost volume) for FastFlowNet, in plain PyTorch (no CUDA extension).

For features f1, f2 [B, C, H, W] and a displacement (dy, dx) the correlation is
``mean_c f1[:, c, y, x] * f2[:, c, y + dy, x + dx]`` with f2 zero outside the image: the
FlowNet correlation with kernel 1, stride 1, max displacement 4, pad 4 (its output is divided by
the channel count). FastFlowNet keeps 53 of the 81 displacements of the 9x9 window, its
"center-dense dilated" pattern; the channel order is the upstream one (row-major over dy, then
dx, of the kept cells).

Each displacement is one vectorised multiply-and-mean on a shifted view of the padded f2, both
features moved to channels-last first so that the mean runs over the innermost axis. On one
thread of an AVX-512 EPYC (`python bench/bench_correlation.py`, load 0.42, the level-2 and
level-3 sizes of the flow network's 256x256 input) that takes ONNX Runtime from 26.2 to 5.0 ms
at level 2 and from 15.2 to 2.5 ms at level 3 against the channels-first mean, torch from 5.5 to
3.7 and 2.3 to 2.2 ms, with the same torch result bit for bit; an unfold + batched matmul was
10-40x slower.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

MAX_DISPLACEMENT = 4
_WINDOW = 2 * MAX_DISPLACEMENT + 1

#: Kept cells of the 9x9 window as upstream FastFlowNet indexes them (row-major, 0..80);
#: from ltkong218/FastFlowNet (MIT), models/FastFlowNet.py.
CENTER_DENSE_DILATED_INDEX = (
    0, 2, 4, 6, 8,
    10, 12, 14, 16,
    18, 20, 21, 22, 23, 24, 26,
    28, 29, 30, 31, 32, 33, 34,
    36, 38, 39, 40, 41, 42, 44,
    46, 47, 48, 49, 50, 51, 52,
    54, 56, 57, 58, 59, 60, 62,
    64, 66, 68, 70,
    72, 74, 76, 78, 80,
)  # fmt: skip

#: (dy, dx) of each kept cell, in output-channel order.
CENTER_DENSE_DILATED = tuple(
    (k // _WINDOW - MAX_DISPLACEMENT, k % _WINDOW - MAX_DISPLACEMENT)
    for k in CENTER_DENSE_DILATED_INDEX
)


def correlation(
    f1: Tensor, f2: Tensor, displacements: tuple[tuple[int, int], ...] = CENTER_DENSE_DILATED
) -> Tensor:
    """Cost volume [B, len(displacements), H, W] of f1, f2 [B, C, H, W] (see module docstring)."""
    if f1.shape != f2.shape or f1.ndim != 4:
        raise ValueError(
            f"correlation: f1 {tuple(f1.shape)} and f2 {tuple(f2.shape)} must be "
            f"equal [B, C, H, W] shapes"
        )
    r = max(max(abs(dy), abs(dx)) for dy, dx in displacements)
    height, width = f1.shape[-2:]
    f1_last = f1.permute(0, 2, 3, 1)
    padded_last = F.pad(f2, (r, r, r, r)).permute(0, 2, 3, 1)
    return torch.stack(
        [
            (f1_last * padded_last[:, r + dy : r + dy + height, r + dx : r + dx + width]).mean(-1)
            for dy, dx in displacements
        ],
        dim=1,
    )


class Correlation(nn.Module):
    """``correlation`` as a module (so the MAC counter sees it); no parameters."""

    def __init__(self, displacements: tuple[tuple[int, int], ...] = CENTER_DENSE_DILATED):
        super().__init__()
        self.displacements = displacements

    @property
    def out_channels(self) -> int:
        return len(self.displacements)

    def forward(self, f1: Tensor, f2: Tensor) -> Tensor:
        return correlation(f1, f2, self.displacements)
