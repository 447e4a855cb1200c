"""MUD: the multi-dimensional attention of F_J (paper Eq. 2-3), one module per branch.

The feature map F0 [B, C, H, W] is viewed in three permutations, F^0 = H x W x C,
F^1 = C x H x W and F^2 = W x C x H. For each view (leading axis D0, then D1 x D2):

    A^i = sigmoid(conv_1x3(alpha_i * maxpool(F^i) + beta_i * avgpool(F^i)))
    F   = sum_i 1/3 * A^i F^i          (each term permuted back to C x H x W)

Our reading of the pooling (the paper does not say over which axis): like CBAM's spatial
attention in the usual C x H x W layout, each branch pools over its view's *leading* axis, so
A^i is a D1 x D2 map broadcast along D0: the three branches weight the (W, C), (H, W) and (C, H)
planes, i.e. every pair of dimensions interacts once (as in triplet attention, Misra et al.
2021, whose concatenated max/avg pools are replaced here by the paper's learnable mix). The
other reading (ECA-like: pool over D1 x D2, a 1-D conv along D0) is discussed in docs/model.md.
alpha, beta: learnable scalars drawn uniformly from [0, 1) (paper); the 1x3 conv has no bias
and runs along the map's last axis.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

#: (name, permutation of [B, C, H, W] that gives the branch's view), paper order F^0, F^1, F^2.
BRANCH_VIEWS = (("HWC", (0, 2, 3, 1)), ("CHW", (0, 1, 2, 3)), ("WCH", (0, 3, 1, 2)))


class AttentionBranch(nn.Module):
    """One branch: attention map over the D1 x D2 plane of a permuted view (module doc)."""

    def __init__(self, permutation: tuple[int, int, int, int], kernel_size: int = 3):
        super().__init__()
        self.permutation = permutation
        self.inverse = tuple(permutation.index(axis) for axis in range(4))
        self.alpha = nn.Parameter(torch.rand(1))
        self.beta = nn.Parameter(torch.rand(1))
        self.conv = nn.Conv2d(1, 1, (1, kernel_size), padding=(0, kernel_size // 2), bias=False)

    def view(self, x: Tensor) -> Tensor:
        """The branch's view [B, D0, D1, D2] of x [B, C, H, W]."""
        return x.permute(self.permutation)

    def forward(self, x: Tensor) -> Tensor:
        """A^i F^i, permuted back to x's layout [B, C, H, W]."""
        view = self.view(x)
        pooled = (self.alpha * view.amax(dim=1, keepdim=True)
                  + self.beta * view.mean(dim=1, keepdim=True))
        weights = torch.sigmoid(self.conv(pooled))
        return (view * weights).permute(self.inverse)


class MultiDimensionalAttention(nn.Module):
    """F = mean of the three branches' outputs (paper Eq. 3); shape-preserving, any C, H, W."""

    def __init__(self, kernel_size: int = 3):
        super().__init__()
        self.branches = nn.ModuleList(
            AttentionBranch(permutation, kernel_size) for _, permutation in BRANCH_VIEWS
        )

    def forward(self, x: Tensor) -> Tensor:
        return sum(branch(x) for branch in self.branches) / len(self.branches)
