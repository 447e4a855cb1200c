"""FastFlowNet's correlation, channels-last (what `remote_core.models.correlation` runs) against
the channels-first mean it replaced, in torch and in ONNX Runtime, on one thread.

    source install/setup.bash
    python bench/bench_correlation.py [--repeats 20] [--json FILE]

Times both formulations on random features at the level-2 (32 channels, 64x64) and level-3 (64
channels, 32x32) sizes of the flow network's 256x256 input, exported alone to ONNX (opset 17),
and checks that they agree. Prints the CPU (model name and flags), the load before and after and
milliseconds per call (best of ``--repeats``).
"""

from __future__ import annotations

import argparse
import io
import json
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from remote_core.models.correlation import CENTER_DENSE_DILATED, correlation
from remote_core.perf.cpu import cpu_info
from remote_core.perf.timing import load_average

LEVELS = {"level 2": (32, 64), "level 3": (64, 32)}
"""Feature channels and side (pixels) of the correlated pyramid levels at a 256x256 input."""


def channels_first(f1: Tensor, f2: Tensor) -> Tensor:
    """The formulation before: the mean over axis 1 of [B, C, H, W] products."""
    r = max(max(abs(dy), abs(dx)) for dy, dx in CENTER_DENSE_DILATED)
    height, width = f1.shape[-2:]
    padded = F.pad(f2, (r, r, r, r))
    return torch.stack(
        [
            (f1 * padded[:, :, r + dy : r + dy + height, r + dx : r + dx + width]).mean(dim=1)
            for dy, dx in CENTER_DENSE_DILATED
        ],
        dim=1,
    )


class _Wrapped(nn.Module):
    def __init__(self, function: Callable[[Tensor, Tensor], Tensor]):
        super().__init__()
        self.function = function

    def forward(self, f1: Tensor, f2: Tensor) -> Tensor:
        return self.function(f1, f2)


def best_ms(call: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` calls, in milliseconds (after two warm-up calls)."""
    call(), call()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return 1e3 * best


def onnx_session(function: Callable[[Tensor, Tensor], Tensor], f1: Tensor, f2: Tensor) -> Any:
    """A one-thread ONNX Runtime session of ``function`` exported at the shapes of f1, f2."""
    buffer = io.BytesIO()
    torch.onnx.export(
        _Wrapped(function), (f1, f2), buffer, input_names=["f1", "f2"], opset_version=17,
        dynamo=False,
    )  # fmt: skip
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    return ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per figure")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cpu = cpu_info()
    levels: dict[str, dict[str, dict[str, float]]] = {}
    report: dict[str, object] = {"cpu": cpu.to_dict(), "load_before": load_average()}
    print(f"CPU: {cpu.model} (flags {' '.join(cpu.flags)}); load {report['load_before']}")
    for level, (channels, side) in LEVELS.items():
        f1, f2 = torch.randn(1, channels, side, side), torch.randn(1, channels, side, side)
        feed = {"f1": f1.numpy(), "f2": f2.numpy()}
        reference = channels_first(f1, f2)
        figures = {}
        for name, function in (("channels_first", channels_first), ("channels_last", correlation)):
            session = onnx_session(function, f1, f2)
            with torch.inference_mode():
                torch_ms = best_ms(partial(function, f1, f2), args.repeats)
                difference = float((function(f1, f2) - reference).abs().max())
            onnx_ms = best_ms(partial(session.run, None, feed), args.repeats)
            onnx_difference = float(np.abs(session.run(None, feed)[0] - reference.numpy()).max())
            figures[name] = {
                "torch_ms": round(torch_ms, 3),
                "onnxruntime_ms": round(onnx_ms, 3),
                "torch_max_abs_difference": difference,
                "onnxruntime_max_abs_difference": onnx_difference,
            }
            print(
                f"{level} ({channels} ch, {side}x{side}) {name:15s} torch {torch_ms:6.2f} ms  "
                f"onnxruntime {onnx_ms:6.2f} ms  (max |difference| torch {difference:.1e}, "
                f"onnxruntime {onnx_difference:.1e})"
            )
        levels[level] = figures
    report |= {"levels": levels, "load_after": load_average()}
    print(f"load after {report['load_after']}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
