"""Pose decoders F_P: fused features [B, C, h, w] -> raw pose vector [B, 6].

The raw vector is turned into translation + quaternion by ``pose_output.PoseOutput`` with the
config's output scales (one place for the x0.01 that every decoder of this family uses).

* ``PoseDecoder`` ("ours", paper Sec. III-B-3 and NOTES §1): 1x1 conv C -> 384 + ReLU;
  channels-first LayerNorm + 2x2 stride-2 conv 384 -> 768; two ConvNeXt-style blocks; global
  mean pool; linear 768 -> 6.
* ``Monodepth2PoseDecoder`` ("pre"): 1x1 squeeze to 256 + ReLU, 3x3 256-256 + ReLU twice,
  1x1 to 6, spatial mean (Godard et al. 2019; EndoSLAM; the SimCol baseline).
* ``FCPoseDecoder`` ("fc"): global mean pool + one linear layer.

The "3 groups" of the paper's 7x7 depthwise conv: the paper calls the conv depthwise and the
blocks depthwise-separable, the predecessor's decoder block uses ``groups=dim`` and NOTES
describes a depthwise conv, so by default the conv is depthwise (768 groups); the literal
reading, a grouped conv of 3 groups of 256 channels (9.6 M weights per conv instead of 38 k), is
``dwconv_groups=3`` (config ``decoder_dwconv_groups``, named config "remote-g3").

The three are registered here in ``registry.POSE_DECODERS``; ``build_decoder`` builds by name.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from remote_core.models.registry import POSE_DECODERS

DECODER_WIDTH = 768
SQUEEZE_CHANNELS = 384
POSE_DIM = 6
_LN_EPS = 1e-6


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of an NCHW tensor (ConvNeXt's channels-first LayerNorm)."""

    def forward(self, x: Tensor) -> Tensor:
        return F.layer_norm(
            x.permute(0, 2, 3, 1), self.normalized_shape, self.weight, self.bias, self.eps
        ).permute(0, 3, 1, 2)


class DecoderBlock(nn.Module):
    """x + gamma * pw2(GELU(pw1(LayerNorm(conv7x7(x))))), gamma initialised to 1e-6."""

    def __init__(
        self,
        dim: int = DECODER_WIDTH,
        dwconv_groups: int | None = None,
        layer_scale_init: float = 1e-6,
    ):
        super().__init__()
        groups = dim if dwconv_groups is None else dwconv_groups
        self.dwconv = nn.Conv2d(dim, dim, 7, padding=3, groups=groups)
        self.norm = nn.LayerNorm(dim, eps=_LN_EPS)
        self.pwconv1 = nn.Linear(dim, 4 * dim)
        self.act = nn.GELU()
        self.pwconv2 = nn.Linear(4 * dim, dim)
        self.gamma = nn.Parameter(torch.full((dim,), layer_scale_init))

    def forward(self, x: Tensor) -> Tensor:
        y = self.dwconv(x).permute(0, 2, 3, 1)
        y = self.gamma * self.pwconv2(self.act(self.pwconv1(self.norm(y))))
        return x + y.permute(0, 3, 1, 2)


class PoseDecoder(nn.Module):
    """F_P "ours": [B, C, h, w] -> [B, 6] (module doc)."""

    def __init__(self, in_channels: int, dwconv_groups: int | None = None):
        super().__init__()
        self.squeeze = nn.Conv2d(in_channels, SQUEEZE_CHANNELS, 1)
        self.relu = nn.ReLU()
        self.downsample = nn.Sequential(
            LayerNorm2d(SQUEEZE_CHANNELS, eps=_LN_EPS),
            nn.Conv2d(SQUEEZE_CHANNELS, DECODER_WIDTH, 2, 2),
        )
        self.blocks = nn.Sequential(
            DecoderBlock(DECODER_WIDTH, dwconv_groups), DecoderBlock(DECODER_WIDTH, dwconv_groups)
        )
        self.head = nn.Linear(DECODER_WIDTH, POSE_DIM)
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    pooled_channels = DECODER_WIDTH

    def pooled(self, x: Tensor) -> Tensor:
        """The globally pooled features [B, 768] the linear head reads."""
        return self.blocks(self.downsample(self.relu(self.squeeze(x)))).mean(dim=(2, 3))

    def head_of(self, pooled: Tensor) -> Tensor:
        """The raw pose [B, 6] from `pooled` features (``forward = head_of(pooled(x))``)."""
        return self.head(pooled)

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.pooled(x))


class Monodepth2PoseDecoder(nn.Module):
    """F_P "pre": [B, C, h, w] -> [B, 6] (module doc)."""

    def __init__(self, in_channels: int, width: int = 256):
        super().__init__()
        self.squeeze = nn.Conv2d(in_channels, width, 1)
        self.pose_0 = nn.Conv2d(width, width, 3, 1, 1)
        self.pose_1 = nn.Conv2d(width, width, 3, 1, 1)
        self.pose_2 = nn.Conv2d(width, POSE_DIM, 1)
        self.relu = nn.ReLU()
        self.pooled_channels = width

    def pooled(self, x: Tensor) -> Tensor:
        """The spatial mean [B, 256] of the features the last 1x1 conv reads."""
        x = self.relu(self.squeeze(x))
        return self.relu(self.pose_1(self.relu(self.pose_0(x)))).mean(dim=(2, 3))

    def head_of(self, pooled: Tensor) -> Tensor:
        """The raw pose [B, 6] from `pooled` features (the 1x1 conv commutes with the mean)."""
        return self.pose_2(pooled[:, :, None, None])[:, :, 0, 0]

    def forward(self, x: Tensor) -> Tensor:
        x = self.relu(self.squeeze(x))
        x = self.relu(self.pose_1(self.relu(self.pose_0(x))))
        return self.pose_2(x).mean(dim=(2, 3))


class FCPoseDecoder(nn.Module):
    """F_P "fc": global mean pool + linear, [B, C, h, w] -> [B, 6]."""

    def __init__(self, in_channels: int):
        super().__init__()
        self.fc = nn.Linear(in_channels, POSE_DIM)
        self.pooled_channels = in_channels

    def pooled(self, x: Tensor) -> Tensor:
        """The global mean [B, C] of the fused features."""
        return x.mean(dim=(2, 3))

    def head_of(self, pooled: Tensor) -> Tensor:
        """The raw pose [B, 6] from `pooled` features."""
        return self.fc(pooled)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc(x.mean(dim=(2, 3)))


@POSE_DECODERS.register(
    "ours",
    "the paper's F_P: 1x1 squeeze to 384, LayerNorm + 2x2 s2 conv to "
    "768, two ConvNeXt-style blocks, mean, linear to 6",
)
def ours_decoder(in_channels: int, dwconv_groups: int | None = None) -> nn.Module:
    """F_P "ours" for [B, in_channels, h, w] (h, w >= 2); ``dwconv_groups`` of its 7x7 convs."""
    return PoseDecoder(in_channels, dwconv_groups)


@POSE_DECODERS.register(
    "pre", "Monodepth2/EndoSLAM pose decoder: 1x1 to 256, two 3x3 256-256, 1x1 to 6, spatial mean"
)
def pre_decoder(in_channels: int, dwconv_groups: int | None = None) -> nn.Module:
    """F_P "pre" for [B, in_channels, h, w]; has no grouped convs, ``dwconv_groups`` is unused."""
    return Monodepth2PoseDecoder(in_channels)


@POSE_DECODERS.register("fc", "global mean pool + one linear layer to 6")
def fc_decoder(in_channels: int, dwconv_groups: int | None = None) -> nn.Module:
    """F_P "fc" for [B, in_channels, h, w]; has no grouped convs, ``dwconv_groups`` is unused."""
    return FCPoseDecoder(in_channels)


def build_decoder(kind: str, in_channels: int, dwconv_groups: int | None = None) -> nn.Module:
    """The ``POSE_DECODERS`` decoder named ``kind`` for ``in_channels`` fused channels."""
    return POSE_DECODERS.build(kind, in_channels=in_channels, dwconv_groups=dwconv_groups)
