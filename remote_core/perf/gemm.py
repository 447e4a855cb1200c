"""The machine's dense matrix-multiply ceiling, measured on the threads the pipeline uses.

``gemm_ceiling(threads)`` times square ``n x n`` products with torch (oneDNN / MKL underneath):

* ``fp32``: always;
* ``bf16``: where the CPU has native bf16 (`CpuInfo.fast_bf16`: AMX or AVX-512 BF16);
* ``int8``: where the CPU has int8 dot-product instructions (AVX-512 VNNI, AVX-VNNI, AMX-INT8),
  with ``torch._int_mm`` (int8 x int8 -> int32).

A rate is ``2 n^3`` operations (a multiply and an add per MAC) per second at the best of the
timed calls, in GFLOP/s (GOP/s for int8). On a shared or throttling CPU one probe can land well
below the machine's ceiling (one script's five runs gave 58.6 to 118.8 GFLOP/s), so the probe
runs ``rounds`` times (precisions interleaved) and keeps the best of each precision, with the
spread of the rounds (`best_of_rounds`).

`fraction_of_peak` relates a pipeline to it: its counted arithmetic
(``remote_core.models.complexity``: convolutions, linear layers and the correlation) times its
pairs/s, over the ceiling of the precision its heavy layers run at. A ceiling is an upper bound:
when a pipeline is measured doing more than it, the estimate was low and `settle_peak` raises it
to the observed rate, so no fraction above 1 is ever reported.
"""

from __future__ import annotations

import math
import time
from typing import Any

import torch

from remote_core.perf.cpu import CpuInfo, cpu_info, read_cpuinfo

#: Matrix side of the timed products: large enough to be compute-bound on a core.
GEMM_SIZE = 1024
#: /proc/cpuinfo flags that give native int8 dot products.
INT8_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")
#: Probe rounds by default; the best of each precision is kept.
CEILING_ROUNDS = 3
PRECISIONS = ("fp32", "bf16", "int8")


def native_int8(info: CpuInfo, flags: set[str] | None = None) -> bool:
    """True when the CPU has int8 dot-product instructions (`INT8_FLAGS`); ``flags`` are the
    full /proc/cpuinfo flags where known (`CpuInfo.flags` holds only some of them)."""
    have = set(info.flags) | (flags or set())
    return any(flag in have for flag in INT8_FLAGS)


def _rate(a: torch.Tensor, b: torch.Tensor, product: Any, min_time_s: float) -> float:
    """Best-call operations per second of ``product(a, b)``, in G/s, after one warm-up call."""
    product(a, b)
    n, k = a.shape
    m = b.shape[1]
    best, spent = float("inf"), 0.0
    calls = 0
    while spent < min_time_s or calls < 3:
        start = time.perf_counter()
        product(a, b)
        elapsed = time.perf_counter() - start
        best, spent, calls = min(best, elapsed), spent + elapsed, calls + 1
    return 2.0 * n * k * m / best / 1e9


def gemm_ceiling(
    threads: int, size: int = GEMM_SIZE, min_time_s: float = 0.3, rounds: int = CEILING_ROUNDS
) -> dict[str, Any]:
    """Dense GEMM rates on ``threads`` torch threads, the best of ``rounds`` probes (module doc).

    Returns ``{"threads", "size", "rounds", "fp32", "bf16", "int8", "spread"}``: the best rate
    of each precision in GFLOP/s (GOP/s for int8) rounded to 0.1, None for a precision the CPU
    lacks natively (or, for int8, that this torch build cannot multiply); ``spread`` maps each
    measured precision to ``[lowest, best]`` of the rounds. ``min_time_s`` is how long each
    precision is timed per round (at least 3 calls). torch's thread count is restored afterwards.
    """
    if threads < 1 or size < 16 or rounds < 1:
        raise ValueError(
            f"gemm_ceiling: threads must be >= 1, size >= 16 and rounds >= 1, got {threads}, "
            f"{size}, {rounds}"
        )
    info = cpu_info()
    _model, flags = read_cpuinfo()
    generator = torch.Generator().manual_seed(0)
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a = torch.rand(size, size, generator=generator)
        b = torch.rand(size, size, generator=generator)
        operands: dict[str, tuple[torch.Tensor, torch.Tensor, Any]] = {"fp32": (a, b, torch.mm)}
        if info.fast_bf16:
            operands["bf16"] = (a.bfloat16(), b.bfloat16(), torch.mm)
        if native_int8(info, flags):
            qa = torch.randint(-128, 128, (size, size), dtype=torch.int8, generator=generator)
            qb = torch.randint(-128, 128, (size, size), dtype=torch.int8, generator=generator)
            operands["int8"] = (qa, qb, torch._int_mm)
        measured: list[dict[str, float | None]] = []
        with torch.inference_mode():
            for _ in range(rounds):
                rates: dict[str, float | None] = dict.fromkeys(PRECISIONS)
                for precision, (x, y, product) in list(operands.items()):
                    try:
                        rates[precision] = _rate(x, y, product, min_time_s)
                    except RuntimeError:  # a torch build without a CPU int8 GEMM: not measurable
                        del operands[precision]
                measured.append(rates)
    finally:
        torch.set_num_threads(saved)
    best, spread = best_of_rounds(measured)
    return {"threads": threads, "size": size, "rounds": rounds} | best | {"spread": spread}


def best_of_rounds(
    measured: list[dict[str, float | None]],
) -> tuple[dict[str, float | None], dict[str, list[float]]]:
    """The best rate of each precision over the probe's rounds (None where no round measured
    it) and each measured precision's ``[lowest, best]``, rounded to 0.1. ValueError for no
    rounds or a rate that is not a positive number."""
    if not measured:
        raise ValueError("best_of_rounds: no probe rounds")
    best: dict[str, float | None] = {}
    spread: dict[str, list[float]] = {}
    for precision in PRECISIONS:
        values = [float(v) for r in measured if (v := r.get(precision)) is not None]
        if any(not (math.isfinite(v) and v > 0) for v in values):
            raise ValueError(f"best_of_rounds: {precision} rates must be > 0, got {values}")
        best[precision] = round(max(values), 1) if values else None
        if values:
            spread[precision] = [round(min(values), 1), round(max(values), 1)]
    return best, spread


def settle_peak(measured_peak: float, achieved: float) -> tuple[float, bool]:
    """``(peak, raised)``: the ceiling a pipeline's ``achieved`` rate (G/s) is divided by. The
    ``measured_peak`` (the probe's best) where it is at least ``achieved``; else the probe came
    out low (a busy core, a clock not yet up) and the ceiling is raised to ``achieved``
    (``raised`` True), so the fraction is never above 1."""
    if not measured_peak > 0 or not achieved >= 0:
        raise ValueError(
            f"settle_peak: needs measured_peak > 0 and achieved >= 0, got {measured_peak}, "
            f"{achieved}"
        )
    if achieved > measured_peak:
        return achieved, True
    return measured_peak, False


def peak_for(ceiling: dict[str, Any], precision: str) -> tuple[float, str]:
    """(rate, precision it was measured at) that bounds a pipeline at ``precision``: its own
    precision's ceiling where measured, else fp32's (e.g. int8 on a CPU without VNNI)."""
    rate = ceiling.get(precision)
    if rate is None:
        return float(ceiling["fp32"]), "fp32"
    return float(rate), precision


def fraction_of_peak(gflop_per_pair: float, pairs_per_s: float, peak_gflops: float) -> float:
    """Achieved fraction of ``peak_gflops``: ``gflop_per_pair * pairs_per_s / peak_gflops``."""
    if peak_gflops <= 0:
        raise ValueError(f"fraction_of_peak: peak_gflops must be > 0, got {peak_gflops}")
    return gflop_per_pair * pairs_per_s / peak_gflops
