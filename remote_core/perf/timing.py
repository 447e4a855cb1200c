"""Timing harness: repeated calls after warm-up, order statistics, peak memory, machine load.

Wall time is what a robot sees; on a shared machine it also carries everyone else's load, so
each measurement records the process CPU time beside it and the caller records the load
average (``os.getloadavg``) before and after. Peak resident memory is the kernel's high-water
mark (``VmHWM``), which `reset_peak_rss` restarts where Linux allows it.
"""

from __future__ import annotations

import os
import re
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


@dataclass(frozen=True)
class Timing:
    """Seconds per call of one measured operation: wall clock and process CPU time."""

    wall_s: tuple[float, ...]
    cpu_s: tuple[float, ...]

    @property
    def median_ms(self) -> float:
        return 1e3 * float(np.median(self.wall_s))

    @property
    def p90_ms(self) -> float:
        return 1e3 * float(np.percentile(self.wall_s, 90))

    @property
    def min_ms(self) -> float:
        return 1e3 * min(self.wall_s)

    @property
    def cpu_median_ms(self) -> float:
        """Median CPU time of the whole process per call (all its threads), ms."""
        return 1e3 * float(np.median(self.cpu_s))

    @property
    def per_s(self) -> float:
        """Calls per second at the median wall time."""
        return 1.0 / float(np.median(self.wall_s))

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready summary (ms, calls/s, sample count)."""
        return {
            "median_ms": round(self.median_ms, 3),
            "p90_ms": round(self.p90_ms, 3),
            "min_ms": round(self.min_ms, 3),
            "cpu_median_ms": round(self.cpu_median_ms, 3),
            "per_s": round(self.per_s, 3),
            "samples": len(self.wall_s),
        }


def merge(timings: list[Timing]) -> Timing:
    """One Timing holding the samples of all ``timings`` (interleaved measurement rounds)."""
    return Timing(
        tuple(s for t in timings for s in t.wall_s), tuple(s for t in timings for s in t.cpu_s)
    )


def measure(
    call: Callable[[], object],
    repeats: int,
    warmup: int = 0,
    synchronize: Callable[[], None] | None = None,
) -> Timing:
    """Time ``repeats`` calls of ``call`` after ``warmup`` untimed ones.

    ``synchronize`` (e.g. ``torch.cuda.synchronize``) runs before each clock read, so work
    queued on an accelerator is counted.
    """
    if repeats < 1:
        raise ValueError(f"measure: repeats must be >= 1, got {repeats}")
    sync = synchronize or (lambda: None)
    for _ in range(warmup):
        call()
    sync()
    wall, cpu = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        call()
        sync()
        wall.append(time.perf_counter() - start_wall)
        cpu.append(time.process_time() - start_cpu)
    return Timing(tuple(wall), tuple(cpu))


def device_synchronizer(device: torch.device) -> Callable[[], None] | None:
    """``torch.cuda.synchronize`` for a CUDA device, None for the CPU."""
    if device.type == "cuda":
        return lambda: torch.cuda.synchronize(device)
    return None


def peak_rss_bytes() -> int:
    """The process's peak resident memory since start or the last `reset_peak_rss`, bytes."""
    try:
        match = re.search(r"^VmHWM:\s+(\d+)\s+kB", _STATUS.read_text(), re.MULTILINE)
    except OSError:
        match = None
    if match:
        return int(match.group(1)) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB


def reset_peak_rss() -> bool:
    """Restart the peak-RSS mark at the current RSS (Linux ``clear_refs``); False if unable."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


def load_average() -> tuple[float, float, float]:
    """The 1, 5 and 15 minute load averages (runnable processes), or zeros where unknown."""
    try:
        return os.getloadavg()
    except OSError:
        return (0.0, 0.0, 0.0)
