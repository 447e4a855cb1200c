"""Comparison baselines as configurations of the one pose network (data only, no layers).

Each baseline is the REMOTE pose network restricted to the concatenated pair (modality "C")
with another encoder and decoder, so it trains, checkpoints, exports and runs in the tracker
through the same code as REMOTE itself. Each entry says honestly which published design it
follows and where it departs from it.
"""

from __future__ import annotations

from typing import Any

#: name -> (one-line description, overrides of the RemoteConfig defaults).
BASELINES: dict[str, tuple[str, dict[str, Any]]] = {
    "posenet-resnet18": (
        "PoseNet-style regressor (Kendall et al., ICCV 2015: CNN + fully-connected pose head) "
        "with a ResNet-18 backbone (He et al., CVPR 2016) on the 6-channel concatenated pair, "
        "global average pool and one FC layer; the backbone-swap of Wang et al. / PoseResNet",
        {
            "modalities": "C",
            "joint_extractor": "resnet18",
            "joint_attention": False,
            "pose_decoder": "fc",
        },
    ),
    "monodepth2-pose": (
        "Monodepth2 pose network (Godard et al., ICCV 2019), as EndoSLAM's pose net uses it: "
        "ResNet-18 encoder on the 6-channel concatenated pair + the 'Pre' pose decoder "
        "(1x1 squeeze to 256, 3x3 256-256, 1x1 to 6, spatial mean, x0.01); EndoSLAM's "
        "spatial-attention block is not included",
        {
            "modalities": "C",
            "joint_extractor": "resnet18",
            "joint_attention": False,
            "pose_decoder": "pre",
        },
    ),
}
