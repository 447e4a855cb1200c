"""Joint extractor F_J: features of the concatenated pair [frame i-k, frame i] (6 channels).

The paper's F_J is ResNet-34 "Conv1" and "Conv2" (conv1 through layer2: 128 channels at 1/8,
1.357 M parameters) with the MUD attention (attention.py) inside every BasicBlock after bn2,
before the residual add (the predecessor's placement); Kaiming init, no ImageNet weights.
``attention=False`` is the "w/o MUD" ablation. The baselines use ``arch="resnet18"``: the full
ResNet-18 encoder (to layer4, 512 channels at 1/32) on the same 6-channel input.
"""

from __future__ import annotations

from remote_core.models.resnet import ResNetEncoder

#: Residual layers kept per architecture.
JOINT_LAYERS = {"resnet34": 2, "resnet18": 4}


class JointExtractor(ResNetEncoder):
    """F_J: ImageNet-normalised pair [B, 6, H, W] -> [B, out_channels, H/r, W/r]."""

    def __init__(self, arch: str = "resnet34", attention: bool = True):
        if arch not in JOINT_LAYERS:
            raise ValueError(f"JointExtractor: arch {arch!r} is not one of {list(JOINT_LAYERS)}")
        super().__init__(arch, in_channels=6, num_layers=JOINT_LAYERS[arch], attention=attention)
