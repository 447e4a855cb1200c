"""Export of the inference graph (prev, cur [, flow] -> pose) to ONNX.

The graph is the whole ``PoseNet.forward`` in eval mode, normalisation and FastFlowNet
included: inputs ``prev`` and ``cur`` float32 [N, 3, H, W] RGB in [0, 1] at the config's input
size (plus ``flow`` [N, 2, H, W] pixels for configs with ``flow_source: external``), output
``pose`` [N, 7] ``[tx, ty, tz, qw, qx, qy, qz]``. Shapes are fixed at export (batch ``N``).

Uses torch's TorchScript-based exporter (``dynamo=False``): the torch.export-based default
needs the ``onnxscript`` package, which this project does not install.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from pathlib import Path

import onnx
import torch
from torch import Tensor, nn

from remote_core.models.remote import PoseNet

DEFAULT_OPSET = 17  # LayerNormalization (17) and GridSample (16) are native from here


class InferenceGraph(nn.Module):
    """``PoseNet.forward`` with positional inputs only, as exported."""

    def __init__(self, model: PoseNet):
        super().__init__()
        self.model = model

    def forward(self, prev: Tensor, cur: Tensor, flow: Tensor | None = None) -> Tensor:
        return self.model(prev, cur, flow)


def example_inputs(model: PoseNet, batch_size: int = 1) -> tuple[Tensor, ...]:
    """Random inputs of the exported graph's shapes (a zero flow where the graph takes one)."""
    height, width = model.config.input_size
    generator = torch.Generator().manual_seed(0)
    prev = torch.rand(batch_size, 3, height, width, generator=generator)
    cur = torch.rand(batch_size, 3, height, width, generator=generator)
    if model.config.uses_flow and model.flow is None:
        return prev, cur, torch.zeros(batch_size, 2, height, width)
    return prev, cur


def export_onnx(
    model: PoseNet, path: str | Path, batch_size: int = 1, opset: int = DEFAULT_OPSET
) -> Path:
    """Write the inference graph of ``model`` to ``path`` (atomically) and check it; returns it."""
    path = Path(path)
    if batch_size < 1:
        raise ValueError(f"export_onnx: batch_size must be >= 1, got {batch_size}")
    param = next(model.parameters())
    inputs = tuple(x.to(param.device) for x in example_inputs(model, batch_size))
    names = ["prev", "cur", "flow"][: len(inputs)]
    graph = InferenceGraph(model)
    was_training = model.training
    model.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore", DeprecationWarning)
            # Shape checks in forward() become constants of the fixed-shape graph, as intended.
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            # RGB -> BGR is a step -1 slice, which the exporter keeps rather than folds.
            warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")
            torch.onnx.export(graph, inputs, tmp, dynamo=False, opset_version=opset,
                              input_names=names, output_names=["pose"])
        onnx.checker.check_model(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        model.train(was_training)
    return path
