"""The per-pair pipeline benchmark behind ``remote bench`` (the ROS-free part).

``run_pipeline_bench(model, frames, settings)`` measures at batch 1:

* ``pipeline``: the optimised default pipeline, i.e. ``Tracker.push`` of keyframe after keyframe
  (preprocessing, flow, the feature passes with frame i-k's reused, joint extractor, decoder,
  checks, chaining) at the settings' backend, precision and threads (``"auto"``: the free
  cores, probed 1 against N, `remote_core.perf.backends`);
* ``baseline``: the naive pair (`stages.naive_pair`: both frames preprocessed, uncached float32
  ``forward`` under ``no_grad``, chaining) at its best thread count: timed at 1 thread and at
  torch's default (all the CPUs), the faster kept (``baseline.thread_probe``), so that the
  speedup is over the best the naive code can do here;
* the two in alternating rounds, so a change of load on a shared machine hits both, and their
  ratio ``speedup``;
* on the CPU, the machine's ceiling on the pipeline's threads (`remote_core.perf.gemm`: dense
  GEMM in fp32, and bf16 / int8 where native), ``peak_gflops`` (that of the pipeline's
  precision) and ``fraction_of_peak``: the pipeline's counted arithmetic (``gflop_per_pair``,
  ``remote_core.models.complexity``) times its pairs/s over that peak;
* the accuracy cost of the pipeline's backend and precision against fp32 torch on held-out
  simulated sequences (`remote_core.perf.onnx_backend.accuracy_cost`; zero for fp32 torch,
  which is the reference);
* ``workers``: on a CPU with more than one core, keyframe pairs in flight on one worker thread
  per core (`remote_core.pipeline.answers`, one engine thread each: what ``remote evaluate
  --workers`` runs), timed over a stream of keyframes: pairs/s and its ratio to the baseline;
* every stage alone (`stages.STAGES`) on the optimised network and on the float32 reference;
* Dual TV-L1 on the same frames at the network's input size, for comparison;
* peak memory: RSS high-water mark of the optimised pipeline (and of the whole run), CUDA max
  allocated on a GPU; the load average before and after.

``frames`` are native-resolution HxWx3 uint8 RGB frames (a few suffice: they are cycled).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from remote_core.flow import TVL1Estimator
from remote_core.frames import prepare_frame
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint
from remote_core.models.complexity import measure as measure_complexity
from remote_core.models.remote import PoseNet, at_input_size
from remote_core.perf.cpu import cpu_info
from remote_core.perf.gemm import fraction_of_peak, gemm_ceiling, peak_for, settle_peak
from remote_core.perf.onnx_backend import OnnxPoseNet, accuracy_cost
from remote_core.perf.stages import backend_stage_calls, naive_pair, stage_calls
from remote_core.perf.threads import available_cpus
from remote_core.perf.timing import (
    device_synchronizer,
    load_average,
    measure,
    merge,
    peak_rss_bytes,
    reset_peak_rss,
)
from remote_core.pipeline import answers
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker
from remote_core.tracker_options import TrackerOptions

if TYPE_CHECKING:
    from remote_core.perf.inference import TrackerNetwork

FRAME_PERIOD_NS = 33_333_333  # a 30 fps camera
NATIVE_SIZE_WH = (475, 475)  # SimCol3D's frame size: what preprocessing resizes from
_MB = 1024 * 1024


@dataclass(frozen=True)
class BenchSettings:
    """What to measure and how often.

    ``threads``: CPU threads of the optimised pipeline (a count, ``"auto"``: the free cores,
    probed, or None: torch's default). ``backend``: torch, onnxruntime or auto (None: the
    checkpoint's options, i.e. torch). ``ceiling_s``: seconds the GEMM ceiling times each
    precision. ``repeats``: timed pairs of the optimised pipeline per round
    (the baseline gets a third as many, at least 2); ``rounds``: alternations of the two;
    ``warmup``: untimed calls before each measurement; ``stage_repeats``: timed calls per stage;
    ``tvl1_repeats``: timed TV-L1 pairs (0: skip). ``precision`` and ``frame_stride`` override
    the checkpoint's tracker options (None: the checkpoint's, else the defaults; see
    `bench_tracker_options`).
    """

    device: str = "cpu"
    precision: str | None = None
    backend: str | None = None
    threads: int | str | None = None
    frame_stride: int | None = None
    repeats: int = 30
    rounds: int = 3
    warmup: int = 5
    stage_repeats: int = 20
    tvl1_repeats: int = 3
    ceiling_s: float = 0.5
    workers: int | None = None
    """Worker threads of the ``workers`` figure (None: the CPUs this process may use; 1: skip)."""

    @classmethod
    def quick(cls, **changes: Any) -> BenchSettings:
        """A smoke-test sized run (seconds): few repeats, one round."""
        base = {
            "repeats": 3,
            "rounds": 1,
            "warmup": 1,
            "stage_repeats": 2,
            "tvl1_repeats": 1,
            "ceiling_s": 0.15,
        }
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

    def __init__(self, model: PoseNet, frames: list[NDArray[np.uint8]], device: torch.device):
        self.model, self.device = model, device
        self._pairs = itertools.cycle(list(itertools.pairwise([*frames, frames[0]])))
        self.pose = np.eye(4)

    def push(self) -> None:
        prev, cur = next(self._pairs)
        self.pose = naive_pair(self.model, self.pose, prev, cur, self.device)


def _workers_rate(
    tracker: Tracker, frames: list[NDArray[np.uint8]], workers: int, pairs: int, warmup: int
) -> dict[str, Any]:
    """Pairs/s of ``pairs`` keyframe pairs through `answers` on ``workers`` threads (after a
    stream of ``warmup`` + ``workers`` pairs untimed); the tracker is reset before each."""

    def stream(count: int) -> list[tuple[NDArray[np.uint8], int]]:
        step = tracker.frame_stride * FRAME_PERIOD_NS
        return [(frames[i % len(frames)], i * step) for i in range(count + 1)]

    net = tracker.model
    engine = (net.threads, net.parallel_branches) if isinstance(net, OnnxPoseNet) else (1, False)
    if isinstance(net, OnnxPoseNet) and engine != (1, False):
        net.set_threads(1, False)  # rebuilt once here, not inside the timed run
    timed: dict[str, float] = {}
    for name, count in (("warmup", warmup + workers), ("timed", pairs)):
        tracker.reset()
        frames_in = stream(count)
        started = time.perf_counter()
        tracked = sum(
            a.state is TrackState.TRACKING for _, a in answers(tracker, frames_in, workers)
        )
        timed[name] = time.perf_counter() - started
        if tracked != count:
            raise RuntimeError(f"benchmark: {workers} workers tracked {tracked} of {count} pairs")
    if isinstance(net, OnnxPoseNet) and engine != (1, False):
        net.set_threads(*engine)
    return {"workers": workers, "pairs": pairs, "wall_s": round(timed["timed"], 3),
            "pairs_per_s": round(pairs / timed["timed"], 3)}  # fmt: skip


def _stage_timings(
    net: TrackerNetwork,
    frames: list[NDArray[np.uint8]],
    device: torch.device,
    repeats: int,
    warmup: int,
    sync: Callable[[], None] | None,
) -> dict[str, dict]:
    with torch.inference_mode():
        if isinstance(net, OnnxPoseNet):
            calls = backend_stage_calls(net, frames[0], frames[1])
        else:
            calls = stage_calls(net, frames[0], frames[1], device)
        return {
            name: measure(call, repeats, warmup, sync).to_dict() for name, call in calls.items()
        }


def _peak_cuda_mb(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / _MB


def bench_tracker_options(
    model: PoseNet, settings: BenchSettings, metadata: dict[str, Any] | None = None
) -> TrackerOptions:
    """The options the timed Tracker runs with: ``metadata`` (the checkpoint's, e.g. its crop
    and stride) overridden by the settings' precision, backend, threads and stride, at a fixed
    frame period (`FRAME_PERIOD_NS`) and the fixed stride (no keyframe rule by image motion) so
    every keyframe pairs. (The rule's cost for a frame it waits on is one sparse track,
    bench/bench_image_check.py's figure; a keyframe's pair reuses that track.)"""
    overrides = {
        "frame_stride": settings.frame_stride,
        "keyframe_motion_px": 0.0,
        "precision": settings.precision,
        "backend": settings.backend,
        "threads": settings.threads,
        "frame_period_ns": FRAME_PERIOD_NS,
    }
    return TrackerOptions.resolve(metadata, overrides, model=model, override_label="setting")


def run_pipeline_bench(
    model: PoseNet,
    frames: list[NDArray[np.uint8]],
    settings: BenchSettings,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Measure ``model`` (a float32 PoseNet, left unchanged) on ``frames`` (module doc), its
    Tracker built with `bench_tracker_options` (``metadata``: the checkpoint's).

    Returns a JSON-ready dict with ``pairs_per_s``, ``baseline_pairs_per_s``, ``speedup``,
    ``peak_gflops``, ``fraction_of_peak``, ``ceiling`` (`ceiling_report`), ``accuracy_cost``,
    ``pipeline``, ``baseline``, ``workers`` (None where not measured), ``stages``, ``tvl1``,
    ``memory``, ``environment``,
    ``settings``, ``tracker_options`` (`TrackerOptions.describe`).
    """
    if len(frames) < 2:
        raise ValueError(f"benchmark: needs at least 2 frames, got {len(frames)}")
    device = torch.device(settings.device)
    sync = device_synchronizer(device)
    default_threads = torch.get_num_threads()
    load_before = load_average()
    reference = model.to(device).eval()
    options = bench_tracker_options(reference, settings, metadata)

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    with _Threads(default_threads):
        tracker = options.build(reference, device=device)  # sets the thread count it chose
        threads = tracker.threads
        # After the build: an ONNX Runtime build's export and calibration are not the pipeline.
        rss_resettable = reset_peak_rss()
        feed = _KeyframeFeed(tracker, frames)
        with _Threads(threads):
            rounds = [measure(feed.push, settings.repeats, settings.warmup, sync)]
    pipeline_peak_rss = peak_rss_bytes() / _MB
    pipeline_peak_cuda = _peak_cuda_mb(device)

    naive = _NaiveFeed(reference, frames, device)
    baseline_repeats = max(2, settings.repeats // 3)
    probe = {}
    for count in sorted({1, default_threads}):
        with _Threads(count):
            probe[count] = measure(naive.push, baseline_repeats, settings.warmup, sync)
    baseline_threads = max(probe, key=lambda count: probe[count].per_s)
    baseline_rounds = [probe[baseline_threads]]
    for _ in range(settings.rounds - 1):
        with _Threads(threads):
            rounds.append(measure(feed.push, settings.repeats, 1, sync))
        with _Threads(baseline_threads):
            baseline_rounds.append(measure(naive.push, baseline_repeats, 1, sync))
    pipeline, baseline = merge(rounds), merge(baseline_rounds)

    workers = available_cpus() if settings.workers is None else settings.workers
    workers_report = None
    if device.type == "cpu" and tracker.reuse_features and workers > 1:
        workers_report = _workers_rate(
            tracker, frames, workers, max(4 * workers, settings.repeats), settings.warmup
        )
        workers_report["speedup"] = round(workers_report["pairs_per_s"] / baseline.per_s, 3)

    engine = "" if tracker.backend == "torch" else f"{tracker.backend}_"
    with _Threads(threads):
        stages = {
            f"optimised_{engine}{tracker.precision}": _stage_timings(
                tracker.model, frames, device, settings.stage_repeats, settings.warmup, sync
            ),
        }
        stages["reference_fp32"] = _stage_timings(
            reference, frames, device, settings.stage_repeats, settings.warmup, sync
        )
    ceiling: dict[str, Any] = {
        "peak_gflops": None,
        "fraction_of_peak": None,
        "note": "the GEMM ceiling is measured for CPU pipelines only",
    }
    if device.type == "cpu":
        ceiling = ceiling_report(
            reference,
            tracker.precision,
            threads,
            pipeline.per_s,
            baseline.per_s,
            tracker.reuse_features,
            settings.ceiling_s,
        )
    with _Threads(threads):
        accuracy = _accuracy(tracker, reference, options)

    size = options.input_size
    assert size is not None  # resolved with the model, whose config gives it
    tvl1 = None
    if settings.tvl1_repeats > 0:
        # The pair as the network sees it (input size), as uint8 RGB for OpenCV.
        small = [
            np.ascontiguousarray(
                (prepare_frame(f, size, options.crop) * 255)
                .round()
                .astype(np.uint8)
                .transpose(1, 2, 0)
            )
            for f in frames[:2]
        ]
        estimator = TVL1Estimator()
        timing = measure(lambda: estimator.estimate(small[0], small[1]), settings.tvl1_repeats)
        tvl1 = timing.to_dict() | {"size_hw": list(size)}

    return {
        "pairs_per_s": round(pipeline.per_s, 3),
        "baseline_pairs_per_s": round(baseline.per_s, 3),
        "speedup": round(pipeline.per_s / baseline.per_s, 3),
        "peak_gflops": ceiling["peak_gflops"],
        "fraction_of_peak": ceiling["fraction_of_peak"],
        "ceiling": ceiling,
        "accuracy_cost": accuracy,
        "pipeline": pipeline.to_dict()
        | {
            "backend": tracker.backend,
            "precision": tracker.precision,
            "threads": threads,
            "reuse_features": tracker.reuse_features,
            "input_size_hw": list(size),
        },
        "baseline": baseline.to_dict()
        | {
            "precision": "fp32",
            "threads": baseline_threads,
            "reuse_features": False,
            "mode": "torch.no_grad eager forward, both frames preprocessed",
            "thread_probe": {str(count): round(t.per_s, 3) for count, t in probe.items()},
        },
        "workers": workers_report,
        "stages": stages,
        "tvl1": tvl1,
        "memory": {
            "pipeline_peak_rss_mb": round(pipeline_peak_rss, 1) if rss_resettable else None,
            "process_peak_rss_mb": round(peak_rss_bytes() / _MB, 1),
            "pipeline_cuda_max_allocated_mb": (
                None if pipeline_peak_cuda is None else round(pipeline_peak_cuda, 1)
            ),
        },
        "environment": environment(device)
        | {
            "load_average_before": [round(v, 2) for v in load_before],
            "load_average_after": [round(v, 2) for v in load_average()],
        },
        "settings": asdict(settings),
        "tracker_options": options.describe(),
    }


def ceiling_report(
    model: PoseNet,
    precision: str,
    threads: int,
    pairs_per_s: float,
    baseline_pairs_per_s: float,
    reuse_features: bool,
    ceiling_s: float,
) -> dict[str, Any]:
    """The GEMM ceiling on ``threads`` (`gemm_ceiling`) and what the pipeline makes of it.

    ``gflop_per_pair``: 2 x the counted MACs of one pair of ``model`` (with feature reuse when
    ``reuse_features``); ``peak_gflops``: the ceiling at the pipeline's ``precision`` (fp32's
    where that one is not native), the best of the probe's rounds, raised to the pipeline's own
    rate where that is higher (`settle_peak`; ``peak_raised`` says so, ``measured_peak_gflops``
    keeps the probe's); ``fraction_of_peak``: ``gflop_per_pair * pairs_per_s / peak_gflops``, at
    most 1; ``baseline_fraction_of_fp32_peak`` likewise for the uncached fp32 baseline.
    """
    complexity = measure_complexity(model)
    macs = complexity.gmacs_per_pair_cached if reuse_features else complexity.gmacs_per_pair
    gflop, baseline_gflop = 2.0 * macs, 2.0 * complexity.gmacs_per_pair
    ceiling = gemm_ceiling(threads, min_time_s=ceiling_s)
    return ceiling_figures(
        ceiling, precision, gflop, pairs_per_s, baseline_gflop, baseline_pairs_per_s
    )


def ceiling_figures(
    ceiling: dict[str, Any],
    precision: str,
    gflop_per_pair: float,
    pairs_per_s: float,
    baseline_gflop_per_pair: float,
    baseline_pairs_per_s: float,
) -> dict[str, Any]:
    """`ceiling_report`'s figures from a measured ``ceiling`` (`gemm_ceiling`'s dict) and the
    pipeline's and baseline's GFLOP per pair and pairs/s: no fraction above 1 (`settle_peak`)."""
    measured, peak_precision = peak_for(ceiling, precision)
    achieved = gflop_per_pair * pairs_per_s
    baseline_achieved = baseline_gflop_per_pair * baseline_pairs_per_s
    # One fp32 ceiling for both: the baseline runs fp32, and so may the pipeline.
    fp32_observed = max(baseline_achieved, achieved if peak_precision == "fp32" else 0.0)
    fp32_peak, fp32_raised = settle_peak(float(ceiling["fp32"]), fp32_observed)
    if peak_precision == "fp32":
        peak, raised = fp32_peak, fp32_raised
    else:
        peak, raised = settle_peak(measured, achieved)
    return {
        "gemm_gflops": {k: ceiling[k] for k in ("fp32", "bf16", "int8")},
        "gemm_spread": ceiling.get("spread", {}),
        "gemm_rounds": ceiling.get("rounds", 1),
        "gemm_threads": ceiling["threads"],
        "gemm_size": ceiling["size"],
        "gflop_per_pair": round(gflop_per_pair, 3),
        "measured_peak_gflops": measured,
        "peak_gflops": round(peak, 1),
        "peak_raised": raised,
        "peak_precision": peak_precision,
        "fraction_of_peak": round(fraction_of_peak(gflop_per_pair, pairs_per_s, peak), 4),
        "fp32_peak_gflops": round(fp32_peak, 1),
        "baseline_fraction_of_fp32_peak": round(
            fraction_of_peak(baseline_gflop_per_pair, baseline_pairs_per_s, fp32_peak), 4
        ),
    }


def _accuracy(tracker: Tracker, reference: PoseNet, options: TrackerOptions) -> dict[str, Any]:
    """The pipeline network's accuracy cost against fp32 torch (module doc)."""
    net = tracker.model
    if net is reference:
        return {
            "ate_cost": 0.0,
            "vs_fp32_translation_rmse_mm": 0.0,
            "vs_fp32_rotation_max_deg": 0.0,
            "note": "fp32 torch: the reference",
        }
    measured = getattr(net, "accuracy", None)
    if measured is not None:
        return measured
    if tracker.device.type != "cpu":
        return {"note": f"not measured on {tracker.device}"}
    return accuracy_cost(net, reference, options.frame_stride, options.crop)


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
) -> tuple[PoseNet, str, dict[str, Any]]:
    """The float32 network to time, where it came from, and its checkpoint metadata.

    From ``checkpoint`` (loaded with weights_only=True; CheckpointError names a bad file), or,
    when None, a randomly initialised ``remote`` config (timing does not depend on the
    weights; metadata ``{}``). ``input_size`` ``(height, width)`` rebuilds it at another size
    with the same weights (every layer is size-independent).
    """
    metadata: dict[str, Any] = {}
    if checkpoint is None:
        torch.manual_seed(seed)
        model, source = build_model(get_config("remote")), "random init (config remote)"
    else:
        model, metadata = load_checkpoint(checkpoint)
        source = str(checkpoint)
    if input_size is not None:
        model = at_input_size(model, input_size)
    return model.eval(), source, metadata


def bench_frames(
    count: int = 4,
    frame_stride: int = 4,
    size_wh: tuple[int, int] = NATIVE_SIZE_WH,
    seed: int = 0,
) -> list[NDArray[np.uint8]]:
    """``count`` keyframes (every ``frame_stride``-th frame) of a simulated colon sequence at
    native size ``size_wh`` (width, height): HxWx3 uint8 RGB."""
    from remote_core.sim import SimConfig, Simulation

    config = SimConfig(
        scene="colon",
        size=(size_wh[0], size_wh[1]),
        frames=(count - 1) * frame_stride + 1,
        seed=seed,
    )
    simulation = Simulation(config)
    return [simulation.frame(i).rgb for i in range(0, config.frames, frame_stride)]
