"""`remote bench`: time the per-pair pipeline, each stage, the node's overhead and TV-L1."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from . import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="time the tracking pipeline (pairs/s, stages, node overhead, memory)",
        description=(
            "Time the full per-pair pipeline at batch 1 (the Tracker's optimised default path "
            "against a naive float32 baseline, in alternating rounds), every stage alone, the "
            "tracker node's own message work and Dual TV-L1, after warm-up: median and p90 "
            "latency, pairs/s and peak memory. Frames are simulated at SimCol3D's 475x475. "
            "See docs/benchmarks.md."
        ),
    )
    parser.add_argument("--quick", action="store_true", help="a few repeats only (smoke test)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="(cpu)")
    parser.add_argument(
        "--size", type=int, nargs=2, default=(224, 224), metavar=("W", "H"),
        help="network input width and height in pixels (224 224)",
    )
    parser.add_argument(
        "--checkpoint", metavar="FILE",
        help="network to time (default: the shipped checkpoint if present, else a randomly "
        "initialised REMOTE net: timing does not depend on the weights)",
    )
    parser.add_argument(
        "--precision", choices=("auto", "fp32", "bf16"), default="auto",
        help="the optimised pipeline's arithmetic (auto: bf16 where native)",
    )
    parser.add_argument(
        "--threads", type=int, default=1, metavar="N",
        help="torch CPU threads of the optimised pipeline (1: on shared cores more threads "
        "stall at every op, docs/benchmarks.md); the baseline always uses torch's default",
    )
    parser.add_argument("--stride", type=int, default=4, metavar="K", help="frame stride k (4)")
    parser.add_argument("--repeats", type=int, metavar="N", help="timed pairs per round")
    parser.add_argument("--rounds", type=int, metavar="N", help="optimised/baseline rounds")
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


def _settings(args: argparse.Namespace) -> Any:
    from remote_core.perf.bench import BenchSettings

    changes: dict[str, Any] = {
        "device": args.device, "precision": args.precision, "threads": args.threads,
        "frame_stride": args.stride,
    }
    for name in ("repeats", "rounds"):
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
    from remote_core.perf.bench import bench_frames, bench_model, run_pipeline_bench
    from remote_core.perf.inference import PrecisionError
    from remote_ros.node_bench import node_overhead

    if args.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: CUDA is not available on this machine")
    if args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    if args.stride < 1:
        raise UserError(f"--stride must be >= 1, got {args.stride}")
    width, height = args.size
    settings = _settings(args)
    try:
        model, source = bench_model(_checkpoint(args.checkpoint), (height, width))
    except (CheckpointError, ConfigError) as exc:
        raise UserError(str(exc)) from exc
    frames = bench_frames(count=4, frame_stride=args.stride)
    try:
        result = run_pipeline_bench(model, frames, settings)
    except PrecisionError as exc:
        raise UserError(str(exc)) from exc
    node = node_overhead(frames[0], args.stride, repeats=5 if args.quick else 50,
                         warmup=1 if args.quick else 5)
    node["fraction_of_pair"] = round(
        node["overhead_per_pair_ms"] / result["pipeline"]["median_ms"], 4)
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


def format_report(result: dict[str, Any]) -> str:
    """The human-readable summary printed by ``remote bench``."""
    pipe, base, env = result["pipeline"], result["baseline"], result["environment"]
    node, memory = result["node_overhead"], result["memory"]
    h, w = pipe["input_size_hw"]
    lines = [
        f"remote bench: {w}x{h} input, batch 1, {env['device']}, torch {env['torch']}, "
        f"{env['cpu']['model']} ({env['cpu']['logical_cpus']} CPUs), model: {env['model']}",
        f"  load average before {env['load_average_before']} after {env['load_average_after']}",
        f"pipeline ({pipe['precision']}, {pipe['threads']} threads, feature reuse): "
        f"{result['pairs_per_s']:.2f} pairs/s, median {pipe['median_ms']:.1f} ms, "
        f"p90 {pipe['p90_ms']:.1f} ms",
        f"baseline (fp32 eager, no reuse, {base['threads']} threads): "
        f"{result['baseline_pairs_per_s']:.2f} pairs/s, median {base['median_ms']:.1f} ms, "
        f"p90 {base['p90_ms']:.1f} ms",
        f"speedup: {result['speedup']:.2f}x",
    ]
    optimised_key = next(k for k in result["stages"] if k.startswith("optimised"))
    optimised, reference = result["stages"][optimised_key], result["stages"]["reference_fp32"]
    lines.append(f"stages (ms)          {optimised_key:>19}      reference_fp32")
    lines.append(f"  {'':<18} {'median':>9} {'p90':>9} {'median':>9} {'p90':>9}")
    for name in reference:
        lines.append(_row(name, optimised.get(name)) + _row("", reference[name])[20:])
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
        + ("" if memory["pipeline_cuda_max_allocated_mb"] is None
           else f"; CUDA max allocated {memory['pipeline_cuda_max_allocated_mb']:.0f} MB")
    )
    return "\n".join(lines)
