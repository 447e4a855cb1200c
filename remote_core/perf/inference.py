"""The optimised inference path: a PoseNet whose heavy parts run in bfloat16, chosen at run time.

``prepare_for_inference(model, precision, device)`` returns a network with the same interface
(``forward``, ``encode_frame``, ``predict_pair``) for the Tracker to run:

* ``fp32``: the model itself, in eval mode on the device (the reference path).
* ``bf16``: a copy in which the convolution and matrix-multiply blocks are *islands* run in
  bfloat16 (weights converted once), each taking and returning float32 (`Bf16Island`). What
  stays float32 is where precision matters and bf16 does not pay: input normalisation,
  FastFlowNet's correlation, warping (its sampling coordinates reach 64 px, where bf16 steps
  by 0.25 px) and coarse-to-fine flow sums, the flow -> image encoding, the cached features,
  and the exp-map to a unit quaternion. Islands whose convolutions run faster on NHWC memory
  are fed channels-last tensors (measured per block, docs/benchmarks.md).
* ``auto``: ``bf16`` where it is native and fast (a CPU with AMX or AVX-512 BF16, a CUDA device
  with bf16 support), else ``fp32``.

The bf16 copy is a snapshot: later changes to the original model's weights do not reach it.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import Tensor, nn

from remote_core.perf.cpu import cpu_info

PRECISIONS = ("auto", "fp32", "bf16")

#: bf16 islands of a PoseNet: (dotted module path, feed channels-last). Parts a config lacks
#: (ablation variants) are skipped.
BF16_ISLANDS: tuple[tuple[str, bool], ...] = (
    ("shared_extractor", False),
    ("joint_extractor", True),
    ("pose_decoder", False),
    ("flow.pyramid", False),
    *((f"flow.rconv{level}", False) for level in (2, 3, 4, 5, 6)),
    *((f"flow.decoder{level}", False) for level in (2, 3, 4, 5, 6)),
)


class PrecisionError(ValueError):
    """A precision that is unknown or cannot run on the requested device."""


def bf16_is_fast(device: str | torch.device) -> bool:
    """True when ``device`` has native bfloat16 arithmetic (CPU: AMX or AVX-512 BF16)."""
    device = torch.device(device)
    if device.type == "cpu":
        return cpu_info().fast_bf16
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return False


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """``fp32`` or ``bf16`` for the requested ``precision`` (``auto``, ``fp32``, ``bf16``).

    ``auto`` is ``bf16`` exactly where `bf16_is_fast`. An explicit ``bf16`` runs anywhere torch
    can run it (emulated, slowly, on a CPU without native bf16); PrecisionError on a CUDA
    device without bf16 support or for an unknown name.
    """
    if precision not in PRECISIONS:
        raise PrecisionError(f"precision: {precision!r} is not one of {list(PRECISIONS)}")
    device = torch.device(device)
    if precision == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    if precision == "bf16" and device.type == "cuda" and not bf16_is_fast(device):
        raise PrecisionError(f"precision: bf16 requested but {device} has no bf16 support")
    return precision


def _cast(x: Any, dtype: torch.dtype, memory_format: torch.memory_format) -> Any:
    """Tensors in ``x`` (a tensor, or a dict/list/tuple of them) cast to ``dtype``."""
    if isinstance(x, Tensor):
        return x.to(dtype=dtype, memory_format=memory_format)
    if isinstance(x, dict):
        return {k: _cast(v, dtype, memory_format) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return type(x)(_cast(v, dtype, memory_format) for v in x)
    return x


class Bf16Island(nn.Module):
    """Runs ``block`` in bfloat16: float32 tensors in, float32 tensors out.

    ``block``'s weights are converted once (here, in place). ``channels_last`` feeds 4-D
    inputs in NHWC memory order, which oneDNN's bf16 convolutions prefer.
    """

    def __init__(self, block: nn.Module, channels_last: bool = False):
        super().__init__()
        self.block = block.to(torch.bfloat16)
        self.memory_format = torch.channels_last if channels_last else torch.preserve_format
        if channels_last:
            self.block.to(memory_format=torch.channels_last)

    def forward(self, x: Tensor) -> Any:
        out = self.block(_cast(x, torch.bfloat16, self.memory_format))
        return _cast(out, torch.float32, torch.contiguous_format)


def _parent(root: nn.Module, path: str) -> tuple[nn.Module, str] | None:
    """(parent module, attribute name) of the submodule at dotted ``path``; None if absent."""
    parent_path, _, name = path.rpartition(".")
    try:
        parent = root.get_submodule(parent_path) if parent_path else root
    except AttributeError:
        return None
    return (parent, name) if isinstance(getattr(parent, name, None), nn.Module) else None


def prepare_for_inference(
    model: nn.Module, precision: str = "auto", device: str | torch.device = "cpu"
) -> tuple[nn.Module, str]:
    """The network the Tracker runs for ``model`` (a PoseNet), and the precision it runs at.

    ``precision`` is resolved by `resolve_precision`. ``fp32``: ``model`` itself, moved to
    ``device`` and put in eval mode. ``bf16``: an eval-mode copy on ``device`` with
    `BF16_ISLANDS` in bfloat16; ``model`` is left as it was.
    """
    resolved = resolve_precision(precision, device)
    if resolved == "fp32":
        return model.to(device).eval(), resolved
    net = copy.deepcopy(model).to(device).eval().requires_grad_(False)
    for path, channels_last in BF16_ISLANDS:
        found = _parent(net, path)
        if found is not None:
            parent, name = found
            setattr(parent, name, Bf16Island(getattr(parent, name), channels_last))
    return net, resolved
