"""How many CPU threads inference uses: the free cores, and a probe of 1 against N.

The parts of the ``threads`` tracker option (`remote_core.perf.backends.start_threads` and
`remote_core.perf.backends.probe_network_threads`): a positive count is used as given
(``--threads``, the node's ``torch_threads``); ``"auto"`` takes the CPUs this process may run
on (its affinity mask) less the busy ones, at least 1 (`free_cores`: the busy share of those
CPUs over a quarter of a second of /proc/stat, or the 1-minute load average where /proc/stat
cannot be read; the load average lags a minute behind, so a command that just finished would
still count as busy), and, when that is more than 1, a start-up probe (`probe_threads`) times
one inference call at 1 thread and at that count and keeps the faster: on shared cores a
multi-threaded op stalls on the busiest core, so more threads are not always faster.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch

from remote_core.perf.timing import load_average


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _cpu_times(stat: Path, cpus: set[int]) -> tuple[int, int] | None:
    """(busy, total) clock ticks of the CPUs ``cpus`` summed from a /proc/stat-style file."""
    busy = total = 0
    try:
        lines = stat.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        name, *fields = line.split()
        if not name.startswith("cpu") or name == "cpu" or int(name[3:]) not in cpus:
            continue
        ticks = [int(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
        total += sum(ticks)
        busy += sum(ticks) - ticks[3] - ticks[4]
    return (busy, total) if total else None


def busy_cpus(window_s: float = 0.25, stat: Path = Path("/proc/stat")) -> float | None:
    """How many of this process's CPUs (its affinity mask) are busy now, in CPUs: their
    non-idle share of the ``window_s`` seconds sampled from /proc/stat, times their number;
    None where /proc/stat cannot be read."""
    try:
        cpus = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = set(range(os.cpu_count() or 1))
    before = _cpu_times(stat, cpus)
    time.sleep(window_s)
    after = _cpu_times(stat, cpus)
    if before is None or after is None or after[1] <= before[1]:
        return None
    return len(cpus) * (after[0] - before[0]) / (after[1] - before[1])


def free_cores(cpus: int | None = None, load: float | None = None) -> int:
    """``cpus`` (default `available_cpus`) less the busy ones, ``load`` CPUs (default: measured
    now by `busy_cpus`, else the 1-minute load average), rounded to whole cores, at least 1."""
    cpus = available_cpus() if cpus is None else cpus
    if load is None:
        measured = busy_cpus()
        load = load_average()[0] if measured is None else measured
    if cpus < 1 or not math.isfinite(load) or load < 0:
        raise ValueError(
            f"free_cores: cpus must be >= 1 and load a finite number >= 0, got {cpus}, {load}"
        )
    return max(1, cpus - round(load))


def auto_workers(device: str | torch.device) -> int:
    """Keyframe pairs in flight by default (`remote_core.pipeline`): the free cores
    (`free_cores`) on a CPU, 1 on any other device (``auto`` included: it may pick a GPU)."""
    return free_cores() if str(device).split(":")[0] == "cpu" else 1


def check_threads(value: object) -> int | None:
    """The ``threads`` option checked: None (auto) or an integer >= 1; ValueError otherwise."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"expected an integer >= 1 or None (auto: the free cores), got {value!r}")
    if value < 1:
        raise ValueError(f"must be >= 1 (None: auto, the free cores), got {value}")
    return value


def probe_threads(
    call: Callable[[], object],
    candidates: Iterable[int],
    repeats: int = 2,
    set_threads: Callable[[int], None] = torch.set_num_threads,
) -> tuple[int, dict[int, float]]:
    """The thread count among ``candidates`` at which ``call`` is fastest, and the best wall
    time (s) of each: for each count, ``set_threads(count)``, then ``call`` once untimed and
    ``repeats`` times timed. The engine is left at the fastest count (``set_threads``: torch's
    by default; an ONNX Runtime network passes its own)."""
    counts = sorted(set(candidates))
    if not counts or counts[0] < 1 or repeats < 1:
        raise ValueError(
            f"probe_threads: needs thread counts >= 1 and repeats >= 1, got {counts}, {repeats}"
        )
    best_times: dict[int, float] = {}
    for count in counts:
        set_threads(count)
        call()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        best_times[count] = min(times)
    best = min(best_times, key=best_times.__getitem__)
    set_threads(best)
    return best, best_times
