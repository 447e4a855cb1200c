"""`remote bench`: time the per-pair pipeline, each stage, the node's overhead and TV-L1."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from . import UserError, add_frame_stride_argument


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="time the tracking pipeline (pairs/s, stages, node overhead, memory)",
        description=(
            "Time the full per-pair pipeline at batch 1 (the Tracker's optimised path against "
            "a naive float32 baseline at its best thread count, in alternating rounds), every "
            "stage alone, the tracker node's own message work and Dual TV-L1, after warm-up: "
            "median and p90 latency, pairs/s, peak memory, the machine's GEMM ceiling on the "
            "same threads with the pipeline's fraction of it, and the backend's accuracy cost. "
            "Frames are simulated at SimCol3D's 475x475 "
            "(larger when the checkpoint's crop needs it); the tracker takes the checkpoint's "
            "crop and stride like the node. See docs/benchmarks.md."
        ),
    )
    parser.add_argument("--quick", action="store_true", help="a few repeats only (smoke test)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="(cpu)")
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(224, 224),
        metavar=("W", "H"),
        help="network input width and height in pixels (224 224)",
    )
    parser.add_argument(
        "--checkpoint",
        metavar="FILE",
        help="network to time (default: the shipped checkpoint if present, else a randomly "
        "initialised REMOTE net: timing does not depend on the weights)",
    )
    parser.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16", "int8"),
        help="the optimised pipeline's arithmetic (default auto: bf16 where native; int8 "
        "with ONNX Runtime where it passes its accuracy check)",
    )
    parser.add_argument(
        "--backend",
        choices=("auto", "torch", "onnxruntime"),
        default="auto",
        help="inference engine of the optimised pipeline (auto: torch on a GPU or an AMX CPU, "
        "else ONNX Runtime int8 when accurate enough, else torch)",
    )
    parser.add_argument(
        "--threads",
        default="auto",
        metavar="N",
        help="CPU threads of the optimised pipeline (auto: the free cores, probed 1 against "
        "N); the baseline is timed at 1 and at all CPUs and keeps the faster",
    )
    add_frame_stride_argument(parser, None, "default: the checkpoint's training stride, else 4")
    parser.add_argument("--repeats", type=int, metavar="N", help="timed pairs per round")
    parser.add_argument("--rounds", type=int, metavar="N", help="optimised/baseline rounds")
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker threads of the pairs-in-flight figure (what tracker_node's pair_workers "
        "and `remote evaluate --workers` run; default: the CPUs; 1 skips it)",
    )
    parser.add_argument("--no-tvl1", action="store_true", help="skip the TV-L1 comparison")
    parser.set_defaults(func=run)


def _checkpoint(path: str | None) -> Path | None:
    from remote_ros.assets import MissingAssetError, default_checkpoint

    if path is not None:
        return Path(path)
    try:
        return default_checkpoint()
    except MissingAssetError:
        return None


def _threads(text: str) -> int | str:
    """``--threads``: ``auto`` or a count >= 1; UserError otherwise."""
    from remote_core.perf.backends import parse_count

    try:
        return parse_count(text, "--threads")
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _settings(args: argparse.Namespace) -> Any:
    from remote_core.perf.bench import BenchSettings

    changes: dict[str, Any] = {
        "device": args.device,
        "precision": args.precision,
        "backend": args.backend,
        "threads": _threads(args.threads),
        "frame_stride": args.frame_stride,
    }
    for name in ("repeats", "rounds", "workers"):
        value = getattr(args, name)
        if value is not None:
            if value < 1:
                raise UserError(f"--{name} must be >= 1, got {value}")
            changes[name] = value
    if args.no_tvl1:
        changes["tvl1_repeats"] = 0
    return BenchSettings.quick(**changes) if args.quick else BenchSettings(**changes)


def run(args: argparse.Namespace) -> int:
    import torch

    from remote_core.models import ConfigError
    from remote_core.models.checkpoint import CheckpointError
    from remote_core.perf.bench import (
        NATIVE_SIZE_WH,
        bench_frames,
        bench_model,
        bench_tracker_options,
        run_pipeline_bench,
    )
    from remote_core.perf.inference import PrecisionError
    from remote_core.perf.onnx_backend import BackendAccuracyError
    from remote_ros.node_bench import node_overhead

    if args.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: CUDA is not available on this machine")
    width, height = args.size
    settings = _settings(args)
    try:
        model, source, metadata = bench_model(_checkpoint(args.checkpoint), (height, width))
        options = bench_tracker_options(model, settings, metadata)
    except (CheckpointError, ConfigError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    stride = options.frame_stride
    size_wh = NATIVE_SIZE_WH
    if options.crop is not None and not isinstance(options.crop, str):
        x, y, crop_w, crop_h = options.crop  # frames large enough to hold the checkpoint's crop
        size_wh = (max(size_wh[0], x + crop_w), max(size_wh[1], y + crop_h))
    frames = bench_frames(count=4, frame_stride=stride, size_wh=size_wh)
    try:
        result = run_pipeline_bench(model, frames, settings, metadata)
    except (PrecisionError, BackendAccuracyError) as exc:
        raise UserError(str(exc)) from exc
    node = node_overhead(
        frames[0], stride, repeats=5 if args.quick else 50, warmup=1 if args.quick else 5
    )
    node["fraction_of_pair"] = round(
        node["overhead_per_pair_ms"] / result["pipeline"]["median_ms"], 4
    )
    result["node_overhead"] = node
    result["environment"]["model"] = source
    print(format_report(result))
    if args.json:
        _write_json(Path(args.json), result)
    return 0


def _write_json(path: Path, result: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same folder, then rename."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "w") as out:
            json.dump(result, out, indent=2)
            out.write("\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise UserError(f"--json {path}: cannot write: {exc.strerror or exc}") from exc


def _row(name: str, timing: dict[str, Any] | None) -> str:
    if timing is None:
        return f"  {name:<18} {'-':>9} {'-':>9}"
    return f"  {name:<18} {timing['median_ms']:9.2f} {timing['p90_ms']:9.2f}"


def _ceiling_line(result: dict[str, Any]) -> str:
    ceiling = result["ceiling"]
    if result["peak_gflops"] is None:
        return f"ceiling: {ceiling['note']}"
    spread = ceiling.get("gemm_spread", {})
    rates = ", ".join(
        f"{k} {v:.1f}" + (f" ({spread[k][0]:.1f}-{spread[k][1]:.1f})" if k in spread else "")
        for k, v in ceiling["gemm_gflops"].items()
        if v is not None
    )
    raised = (
        f", raised from the probe's {ceiling['measured_peak_gflops']:.1f} to the pipeline's own "
        "rate (the probe came out low)"
        if ceiling.get("peak_raised")
        else ""
    )
    return (
        f"ceiling: dense GEMM {ceiling['gemm_size']}^2 on {ceiling['gemm_threads']} threads, "
        f"best of {ceiling.get('gemm_rounds', 1)} rounds (spread low-best): {rates} GFLOP/s; "
        f"the pipeline does {ceiling['gflop_per_pair']:.1f} GFLOP per pair, "
        f"{100 * result['fraction_of_peak']:.1f}% of the {ceiling['peak_precision']} peak "
        f"{result['peak_gflops']:.1f}{raised} (baseline: "
        f"{100 * ceiling['baseline_fraction_of_fp32_peak']:.1f}% of fp32)"
    )


def _accuracy_line(cost: dict[str, Any]) -> str:
    if "ate_fp32_mm" not in cost:
        return f"accuracy cost: {cost.get('note', '-')}"
    return (
        f"accuracy cost vs fp32 torch (held-out simulated sequences, {cost['pairs']} pairs): "
        f"ATE {100 * cost['ate_cost']:+.2f}% ({cost['ate_mm']:.2f} mm vs "
        f"{cost['ate_fp32_mm']:.2f} mm), trajectory difference "
        f"{cost['vs_fp32_translation_rmse_mm']:.3f} mm RMSE, "
        f"{cost['vs_fp32_rotation_max_deg']:.3f} deg max"
    )


def format_report(result: dict[str, Any]) -> str:
    """The human-readable summary printed by ``remote bench``."""
    pipe, base, env = result["pipeline"], result["baseline"], result["environment"]
    node, memory = result["node_overhead"], result["memory"]
    h, w = pipe["input_size_hw"]
    lines = [
        f"remote bench: {w}x{h} input, batch 1, {env['device']}, torch {env['torch']}, "
        f"{env['cpu']['model']} ({env['cpu']['logical_cpus']} CPUs), model: {env['model']}",
        f"  load average before {env['load_average_before']} after {env['load_average_after']}",
        f"  tracker options: {result['tracker_options']}",
        f"pipeline ({pipe['backend']} {pipe['precision']}, {pipe['threads']} threads, "
        "feature reuse): "
        f"{result['pairs_per_s']:.2f} pairs/s, median {pipe['median_ms']:.1f} ms, "
        f"p90 {pipe['p90_ms']:.1f} ms",
        f"baseline (fp32 eager, no reuse, {base['threads']} threads): "
        f"{result['baseline_pairs_per_s']:.2f} pairs/s, median {base['median_ms']:.1f} ms, "
        f"p90 {base['p90_ms']:.1f} ms",
        f"  (baseline threads probed: {base['thread_probe']} pairs/s)",
        f"speedup: {result['speedup']:.2f}x over the baseline at its best thread count",
        _ceiling_line(result),
        _accuracy_line(result["accuracy_cost"]),
    ]
    if result["workers"] is not None:
        workers = result["workers"]
        lines.append(
            f"pairs in flight ({workers['workers']} workers, 1 {pipe['backend']} thread each, "
            f"as tracker_node's pair_workers {workers['workers']} and `remote evaluate --workers "
            f"{workers['workers']}` run): {workers['pairs_per_s']:.2f} "
            f"pairs/s over {workers['pairs']} pairs, {workers['speedup']:.2f}x the baseline"
        )
    optimised_key = next(k for k in result["stages"] if k.startswith("optimised"))
    optimised, reference = result["stages"][optimised_key], result["stages"]["reference_fp32"]
    lines.append(f"stages (ms)          {optimised_key:>19}      reference_fp32")
    lines.append(f"  {'':<18} {'median':>9} {'p90':>9} {'median':>9} {'p90':>9}")
    names = [*reference, *(name for name in optimised if name not in reference)]
    for name in names:
        lines.append(_row(name, optimised.get(name)) + _row("", reference.get(name))[20:])
    if result["tvl1"] is not None:
        lines.append(f"TV-L1 flow at {w}x{h}: median {result['tvl1']['median_ms']:.1f} ms")
    lines.append(
        f"node overhead: {node['overhead_per_pair_ms']:.2f} ms per pair "
        f"({100 * node['fraction_of_pair']:.1f}% of the pair; receive "
        f"{node['receive_per_frame']['median_ms']:.2f} ms x {node['frame_stride']} frames, "
        f"publish {node['publish_per_pair']['median_ms']:.2f} ms with a subscribed "
        f"{node['path_length']}-pose path; {node['overhead_per_pair_no_path_ms']:.2f} ms "
        "without a path subscriber)"
    )
    rss = memory["pipeline_peak_rss_mb"]
    lines.append(
        f"peak RSS: pipeline {'-' if rss is None else f'{rss:.0f} MB'}, whole run "
        f"{memory['process_peak_rss_mb']:.0f} MB"
        + (
            ""
            if memory["pipeline_cuda_max_allocated_mb"] is None
            else f"; CUDA max allocated {memory['pipeline_cuda_max_allocated_mb']:.0f} MB"
        )
    )
    return "\n".join(lines)
