"""The optimised inference path: a PoseNet whose heavy parts run in bfloat16, chosen at run time.

``prepare_for_inference(model, precision, device)`` returns a network with the same interface
(``forward``, ``encode_frame``, ``predict_pair``) for the Tracker to run:

* ``fp32``: the model itself, in eval mode on the device (the reference path).
* ``bf16``: a copy whose BatchNorms are folded into their convolutions (`fold_batchnorms`)
  and whose convolution and matrix-multiply blocks are *islands* run in bfloat16 (weights
  converted once), each taking and returning float32 (`Bf16Island`). What stays float32 is
  where precision matters and bf16 does not pay: input normalisation, FastFlowNet's
  correlation, warping (its sampling coordinates reach 64 px, where bf16 steps by 0.25 px)
  and coarse-to-fine flow sums, the flow -> image encoding, the cached features, and the
  exp-map to a unit quaternion; inside F_J's island, its attention (`FLOAT32_BLOCKS`:
  element-wise work, faster in float32 on a CPU). F_J, whose convolutions run faster on NHWC
  memory, is fed channels-last tensors (measured, docs/benchmarks.md).
* ``auto``: ``bf16`` where it is native and fast (a CPU with AMX or AVX-512 BF16, a CUDA device
  with bf16 support), else ``fp32``.
* ``int8`` is a precision of the ONNX Runtime backend only (`remote_core.perf.backends`); a
  network that backend prepared (an object with ``inference_precision``) is run as it is.

The bf16 copy is a snapshot: later changes to the original model's weights do not reach it.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any, TypeAlias

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from remote_core.models.attention import MultiDimensionalAttention
from remote_core.perf.cpu import cpu_info

if TYPE_CHECKING:
    from remote_core.models.remote import PoseNet
    from remote_core.perf.onnx_backend import OnnxPoseNet

    TrackerNetwork: TypeAlias = PoseNet | OnnxPoseNet
    """What a Tracker runs: a PoseNet (its bf16 copy is one too) or the network another backend
    built from one."""

PRECISIONS = ("auto", "fp32", "bf16", "int8")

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

#: Blocks kept float32 inside a bf16 island: F_J's attention is element-wise work (pooling,
#: sigmoid, products), which runs faster in float32 on a CPU, and more precisely.
FLOAT32_BLOCKS: tuple[type[nn.Module], ...] = (MultiDimensionalAttention,)


#: (convolution, the BatchNorm applied right after it) attribute pairs of a module, as
#: ``remote_core.models.resnet`` names them (F_J, the "Res" F_S, the baselines' encoder).
CONV_BN_PAIRS = (("conv1", "bn1"), ("conv2", "bn2"), ("downsample.0", "downsample.1"))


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
    if precision == "int8":
        raise PrecisionError(
            "precision: int8 runs on backend onnxruntime (or auto), not on the torch network"
        )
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


class Float32Island(nn.Module):
    """Runs ``block`` in float32 inside a bf16 island: bf16 in, bf16 out."""

    def __init__(self, block: nn.Module):
        super().__init__()
        self.block = block.float()

    def forward(self, x: Tensor) -> Tensor:
        return self.block(x.float()).to(x.dtype)


class Bf16Island(nn.Module):
    """Runs ``block`` in bfloat16: float32 tensors in, float32 tensors out.

    ``block``'s weights are converted once (here, in place), except in its `FLOAT32_BLOCKS`,
    which become `Float32Island`s. ``channels_last`` feeds 4-D inputs in NHWC memory order,
    which oneDNN's bf16 convolutions prefer.
    """

    def __init__(self, block: nn.Module, channels_last: bool = False):
        super().__init__()
        kept = {
            name: copy.deepcopy(child)
            for name, child in block.named_modules()
            if name and isinstance(child, FLOAT32_BLOCKS)
        }
        self.block = block.to(torch.bfloat16)
        for name, child in kept.items():  # the float32 originals, not bf16-rounded weights
            parent_name, _, attribute = name.rpartition(".")
            parent = self.block.get_submodule(parent_name) if parent_name else self.block
            setattr(parent, attribute, Float32Island(child))
        self.memory_format = torch.channels_last if channels_last else torch.preserve_format
        if channels_last:
            # Module.to documents memory_format (4-D parameters to NHWC); its overloads omit it.
            self.block.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, x: Tensor) -> Any:
        return self.run_method("forward", x)

    def run_method(self, name: str, x: Tensor) -> Any:
        """``block.<name>(x)`` in bfloat16, float32 in and out: how a caller reaches a wrapped
        block's other entry points (the pose decoder's ``pooled`` and ``head_of``)."""
        out = getattr(self.block, name)(_cast(x, torch.bfloat16, self.memory_format))
        return _cast(out, torch.float32, torch.contiguous_format)


def _parent(root: nn.Module, path: str) -> tuple[nn.Module, str] | None:
    """(parent module, attribute name) of the submodule at dotted ``path``; None if absent."""
    parent_path, _, name = path.rpartition(".")
    try:
        parent = root.get_submodule(parent_path) if parent_path else root
    except AttributeError:
        return None
    return (parent, name) if isinstance(getattr(parent, name, None), nn.Module) else None


def fold_batchnorms(root: nn.Module) -> int:
    """Fold the BatchNorms of `CONV_BN_PAIRS` (their running statistics, as in eval mode) into
    their convolutions, in place.

    The convolution takes the normalisation into its weights and bias (exact up to float
    rounding) and the BatchNorm becomes an identity. In bf16 this matters for precision, not
    just speed: a bf16 BatchNorm subtracts its running mean from activations already rounded
    to 8 bits, and F_J's first BatchNorm then costs most of the bf16 path's rotation error.
    Returns the number of pairs folded.
    """
    folded = 0
    for module in list(root.modules()):
        for conv_name, bn_name in CONV_BN_PAIRS:
            conv_at, bn_at = _parent(module, conv_name), _parent(module, bn_name)
            if conv_at is None or bn_at is None:
                continue
            (conv_parent, conv_attr), (bn_parent, bn_attr) = conv_at, bn_at
            conv, bn = getattr(conv_parent, conv_attr), getattr(bn_parent, bn_attr)
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                setattr(conv_parent, conv_attr, fuse_conv_bn_eval(conv.eval(), bn.eval()))
                setattr(bn_parent, bn_attr, nn.Identity())
                folded += 1
    return folded


def prepare_for_inference(
    model: TrackerNetwork, precision: str = "auto", device: str | torch.device = "cpu"
) -> tuple[TrackerNetwork, str]:
    """The network the Tracker runs for ``model`` (a PoseNet), and the precision it runs at.

    ``precision`` is resolved by `resolve_precision`. ``fp32``: ``model`` itself, moved to
    ``device`` and put in eval mode. ``bf16``: an eval-mode copy on ``device``, its BatchNorms
    folded, with `BF16_ISLANDS` in bfloat16; ``model`` is left as it was. A network another
    backend prepared (it has ``inference_precision``, e.g. `OnnxPoseNet`) is returned as it is,
    with its precision; ``precision`` must then be ``auto`` or that one.
    """
    prepared = getattr(model, "inference_precision", None)
    if prepared is not None:
        if precision not in ("auto", prepared):
            raise PrecisionError(
                f"precision: {precision!r} asked of a network prepared at "
                f"{prepared!r} ({type(model).__name__})"
            )
        if torch.device(device).type != "cpu":
            raise PrecisionError(f"precision: {type(model).__name__} runs on the CPU, not {device}")
        return model, prepared
    resolved = resolve_precision(precision, device)
    if resolved == "fp32":
        return model.to(device).eval(), resolved
    net = copy.deepcopy(model).to(device).eval().requires_grad_(False)
    fold_batchnorms(net)
    for path, channels_last in BF16_ISLANDS:
        found = _parent(net, path)
        if found is not None:
            parent, name = found
            setattr(parent, name, Bf16Island(getattr(parent, name), channels_last))
    return net, resolved
