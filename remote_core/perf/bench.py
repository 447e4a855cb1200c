"""The per-pair pipeline benchmark behind ``remote bench`` (the ROS-free part).

``run_pipeline_bench(model, frames, settings)`` measures at batch 1:

* ``pipeline``: the optimised default pipeline, i.e. ``Tracker.push`` of keyframe after keyframe
  (preprocessing, flow, the feature passes with frame i-k's reused, joint extractor, decoder,
  checks, chaining) at the settings' precision and threads;
* ``baseline``: the naive pair (`stages.naive_pair`: both frames preprocessed, uncached float32
  ``forward`` under ``no_grad``, chaining) at torch's default thread count;
* the two in alternating rounds, so a change of load on a shared machine hits both, and their
  ratio ``speedup``;
* every stage alone (`stages.STAGES`) on the optimised network and on the float32 reference;
* Dual TV-L1 on the same frames at the network's input size, for comparison;
* peak memory: RSS high-water mark of the optimised pipeline (and of the whole run), CUDA max
  allocated on a GPU; the load average before and after.

``frames`` are native-resolution HxWx3 uint8 RGB frames (a few suffice: they are cycled).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from remote_core.flow import TVL1Estimator
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint
from remote_core.perf.cpu import cpu_info
from remote_core.perf.stages import naive_pair, stage_calls
from remote_core.perf.timing import (
    device_synchronizer,
    load_average,
    measure,
    merge,
    peak_rss_bytes,
    reset_peak_rss,
)
from remote_core.tracker import Tracker, prepare_frame

FRAME_PERIOD_NS = 33_333_333  # a 30 fps camera
NATIVE_SIZE_WH = (475, 475)  # SimCol3D's frame size: what preprocessing resizes from
_MB = 1024 * 1024


@dataclass(frozen=True)
class BenchSettings:
    """What to measure and how often.

    ``threads``: torch CPU threads of the optimised pipeline (None: torch's default, which the
    baseline always uses). ``repeats``: timed pairs of the optimised pipeline per round
    (the baseline gets a third as many, at least 2); ``rounds``: alternations of the two;
    ``warmup``: untimed calls before each measurement; ``stage_repeats``: timed calls per stage;
    ``tvl1_repeats``: timed TV-L1 pairs (0: skip).
    """

    device: str = "cpu"
    precision: str = "auto"
    threads: int | None = None
    frame_stride: int = 4
    repeats: int = 30
    rounds: int = 3
    warmup: int = 5
    stage_repeats: int = 20
    tvl1_repeats: int = 3

    @classmethod
    def quick(cls, **changes: Any) -> BenchSettings:
        """A smoke-test sized run (seconds): few repeats, one round."""
        base = {"repeats": 3, "rounds": 1, "warmup": 1, "stage_repeats": 2, "tvl1_repeats": 1}
        return cls(**(base | changes))


class _Threads:
    """Context manager: torch's intra-op thread count set to ``count`` (None: unchanged)."""

    def __init__(self, count: int | None):
        self.count = count

    def __enter__(self) -> None:
        self._saved = torch.get_num_threads()
        if self.count is not None:
            torch.set_num_threads(self.count)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self._saved)


class _KeyframeFeed:
    """Feeds a Tracker one keyframe per call: frames cycled, stamps ``frame_stride`` periods
    apart, so every push after the first is a tracked pair."""

    def __init__(self, tracker: Tracker, frames: list[NDArray[np.uint8]]):
        self.tracker = tracker
        self._frames = itertools.cycle(frames)
        self._stamp = itertools.count(0, tracker.frame_stride * FRAME_PERIOD_NS)
        self.push()

    def push(self) -> None:
        answer = self.tracker.push(next(self._frames), next(self._stamp))
        if answer is None or not answer.is_estimate:
            state = None if answer is None else f"{answer.state.value} ({answer.detail})"
            raise RuntimeError(f"benchmark: the tracker did not track a keyframe: {state}")


class _NaiveFeed:
    """Calls the naive pair on consecutive frames, chaining poses like the tracker."""

    def __init__(
        self, model: torch.nn.Module, frames: list[NDArray[np.uint8]], device: torch.device
    ):
        self.model, self.device = model, device
        self._pairs = itertools.cycle(list(itertools.pairwise([*frames, frames[0]])))
        self.pose = np.eye(4)

    def push(self) -> None:
        prev, cur = next(self._pairs)
        self.pose = naive_pair(self.model, self.pose, prev, cur, self.device)


def _stage_timings(
    net: torch.nn.Module, frames: list[NDArray[np.uint8]], device: torch.device, repeats: int,
    warmup: int, sync: Callable[[], None] | None,
) -> dict[str, dict]:
    with torch.inference_mode():
        calls = stage_calls(net, frames[0], frames[1], device)
        return {
            name: measure(call, repeats, warmup, sync).to_dict() for name, call in calls.items()
        }


def _peak_cuda_mb(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / _MB


def run_pipeline_bench(
    model: torch.nn.Module, frames: list[NDArray[np.uint8]], settings: BenchSettings
) -> dict[str, Any]:
    """Measure ``model`` (a float32 PoseNet, left unchanged) on ``frames`` (module doc).

    Returns a JSON-ready dict with ``pairs_per_s``, ``baseline_pairs_per_s``, ``speedup``,
    ``pipeline``, ``baseline``, ``stages``, ``tvl1``, ``memory``, ``environment``,
    ``settings``.
    """
    if len(frames) < 2:
        raise ValueError(f"benchmark: needs at least 2 frames, got {len(frames)}")
    device = torch.device(settings.device)
    sync = device_synchronizer(device)
    default_threads = torch.get_num_threads()
    load_before = load_average()
    reference = model.to(device).eval()

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    rss_resettable = reset_peak_rss()
    with _Threads(settings.threads):
        tracker = Tracker(
            reference, frame_stride=settings.frame_stride, device=device,
            precision=settings.precision, frame_period_ns=FRAME_PERIOD_NS,
        )
        feed = _KeyframeFeed(tracker, frames)
        rounds = [measure(feed.push, settings.repeats, settings.warmup, sync)]
    pipeline_peak_rss = peak_rss_bytes() / _MB
    pipeline_peak_cuda = _peak_cuda_mb(device)

    naive = _NaiveFeed(reference, frames, device)
    baseline_repeats = max(2, settings.repeats // 3)
    baseline_rounds = [measure(naive.push, baseline_repeats, settings.warmup, sync)]
    for _ in range(settings.rounds - 1):
        with _Threads(settings.threads):
            rounds.append(measure(feed.push, settings.repeats, 1, sync))
        baseline_rounds.append(measure(naive.push, baseline_repeats, 1, sync))
    pipeline, baseline = merge(rounds), merge(baseline_rounds)

    with _Threads(settings.threads):
        stages = {
            f"optimised_{tracker.precision}": _stage_timings(
                tracker.model, frames, device, settings.stage_repeats, settings.warmup, sync),
        }
        stages["reference_fp32"] = _stage_timings(
            reference, frames, device, settings.stage_repeats, settings.warmup, sync)

    size = tuple(reference.config.input_size)
    tvl1 = None
    if settings.tvl1_repeats > 0:
        # The pair as the network sees it (input size), as uint8 RGB for OpenCV.
        small = [np.ascontiguousarray(
            (prepare_frame(f, size) * 255).round().astype(np.uint8).transpose(1, 2, 0))
            for f in frames[:2]]
        estimator = TVL1Estimator()
        timing = measure(lambda: estimator.estimate(small[0], small[1]), settings.tvl1_repeats)
        tvl1 = timing.to_dict() | {"size_hw": list(size)}

    return {
        "pairs_per_s": round(pipeline.per_s, 3),
        "baseline_pairs_per_s": round(baseline.per_s, 3),
        "speedup": round(pipeline.per_s / baseline.per_s, 3),
        "pipeline": pipeline.to_dict() | {
            "precision": tracker.precision,
            "threads": settings.threads or default_threads,
            "reuse_features": tracker.reuse_features,
            "input_size_hw": list(size),
        },
        "baseline": baseline.to_dict() | {
            "precision": "fp32", "threads": default_threads, "reuse_features": False,
            "mode": "torch.no_grad eager forward, both frames preprocessed",
        },
        "stages": stages,
        "tvl1": tvl1,
        "memory": {
            "pipeline_peak_rss_mb": round(pipeline_peak_rss, 1) if rss_resettable else None,
            "process_peak_rss_mb": round(peak_rss_bytes() / _MB, 1),
            "pipeline_cuda_max_allocated_mb": (
                None if pipeline_peak_cuda is None else round(pipeline_peak_cuda, 1)),
        },
        "environment": environment(device) | {
            "load_average_before": [round(v, 2) for v in load_before],
            "load_average_after": [round(v, 2) for v in load_average()],
        },
        "settings": asdict(settings),
    }


def environment(device: torch.device) -> dict[str, Any]:
    """Torch version, default threads, CPU (and GPU) description for the report."""
    env: dict[str, Any] = {
        "torch": torch.__version__,
        "default_threads": torch.get_num_threads(),
        "device": str(device),
        "cpu": cpu_info().to_dict(),
    }
    if device.type == "cuda":
        env["gpu"] = torch.cuda.get_device_name(device)
    return env


def bench_model(
    checkpoint: str | Path | None, input_size: tuple[int, int] | None = None, seed: int = 0
) -> tuple[torch.nn.Module, str]:
    """The float32 network to time and where it came from.

    From ``checkpoint`` (loaded with weights_only=True; CheckpointError names a bad file), or,
    when None, a randomly initialised ``remote`` config (timing does not depend on the
    weights). ``input_size`` ``(height, width)`` rebuilds it at another size with the same
    weights (every layer is size-independent).
    """
    if checkpoint is None:
        torch.manual_seed(seed)
        model, source = build_model(get_config("remote")), "random init (config remote)"
    else:
        model, _metadata = load_checkpoint(checkpoint)
        source = str(checkpoint)
    if input_size is not None and tuple(input_size) != tuple(model.config.input_size):
        resized = build_model(model.config.replace(input_size=tuple(input_size)))
        resized.load_state_dict(model.state_dict())
        model = resized
    return model.eval(), source


def bench_frames(
    count: int = 4, frame_stride: int = 4, size_wh: tuple[int, int] = NATIVE_SIZE_WH,
    seed: int = 0,
) -> list[NDArray[np.uint8]]:
    """``count`` keyframes (every ``frame_stride``-th frame) of a simulated colon sequence at
    native size ``size_wh`` (width, height): HxWx3 uint8 RGB."""
    from remote_core.sim import SimConfig, Simulation

    config = SimConfig(scene="colon", size=tuple(size_wh), frames=(count - 1) * frame_stride + 1,
                       seed=seed)
    simulation = Simulation(config)
    return [simulation.frame(i).rgb for i in range(0, config.frames, frame_stride)]
