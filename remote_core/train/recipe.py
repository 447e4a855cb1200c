"""Model preparation for training: pretrained weights into the right parts, frozen flow network.

The REMOTE net carries a FastFlowNet (modality O with the built-in flow source). As in the paper,
FastFlowNet is trained on its own (``remote train-flow``) and the pose network is then trained
with it fixed: ``freeze_modules`` stops its gradients and the loop keeps it in eval mode (it
then returns the flow in pixels, the inference behaviour). Pretrained weights are located by
module type, so the helpers do not depend on attribute names inside the assembled network.
"""

from __future__ import annotations

from pathlib import Path

from torch import nn

from remote_core.models.fastflownet import FastFlowNet, load_fastflownet_weights
from remote_core.models.mambaout import MambaOutExtractor, load_mambaout_weights


def modules_of_type(model: nn.Module, kind: type[nn.Module]) -> list[nn.Module]:
    """Every submodule of ``model`` that is a ``kind`` (outermost first, none nested twice)."""
    found: list[nn.Module] = []
    for module in model.modules():
        if isinstance(module, kind) and not any(module in set(f.modules()) for f in found):
            found.append(module)
    return found


def flow_networks(model: nn.Module) -> list[nn.Module]:
    """The FastFlowNet(s) inside ``model`` (empty for configs without built-in flow)."""
    return modules_of_type(model, FastFlowNet)


def load_flow_weights(model: nn.Module, path: str | Path) -> str:
    """Load a FastFlowNet checkpoint (upstream or from ``train-flow``) into the model's
    FastFlowNet; returns the loader's one-line report. ValueError when there is none."""
    nets = flow_networks(model)
    if not nets:
        raise ValueError(f"{path}: the model has no built-in FastFlowNet to load flow weights into")
    return "; ".join(load_fastflownet_weights(net, path).summary() for net in nets)


def load_shared_extractor_weights(model: nn.Module, path: str | Path) -> str:
    """Load an upstream MambaOut-Tiny checkpoint into the shared extractor F_S."""
    extractors = modules_of_type(model, MambaOutExtractor)
    if not extractors:
        raise ValueError(f"{path}: the model has no MambaOut shared extractor")
    return "; ".join(load_mambaout_weights(e, path).summary() for e in extractors)


def freeze_modules(modules: list[nn.Module]) -> int:
    """Stop gradients of ``modules``' parameters and put them in eval mode; returns how many
    parameters (scalars) were frozen."""
    count = 0
    for module in modules:
        module.eval()
        for parameter in module.parameters():
            parameter.requires_grad_(False)
            count += parameter.numel()
    return count
