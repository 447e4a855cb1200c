"""Where ONNX Runtime spends a pair: milliseconds per operator type in the encoder and the head.

    source install/setup.bash
    python bench/profile_ort_ops.py [--checkpoint CKPT] [--input-size 224 224]
                                    [--precision int8] [--runs 10] [--top 12]

Builds the backend (`build_onnx_posenet`, no accuracy check, no build cache), then runs each
graph ``--runs`` times on one thread with ONNX Runtime's profiler on (after 3 warm-up runs) and
prints, per graph, the wall time per run and the operator types that took the most kernel time
(ms per run, share, calls per run), then the graph nodes that did. Frames: a simulated colon
sequence preprocessed like the tracker's input.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import onnxruntime as ort
import torch

from remote_core.perf.bench import bench_model
from remote_core.perf.cpu import cpu_info
from remote_core.perf.int8_gate import sim_keyframes
from remote_core.perf.onnx_backend import OnnxPoseNet, build_onnx_posenet

WARMUP = 3


def profile(graph: bytes, feed: Callable[[], dict[str, Any]], runs: int, folder: Path) -> Any:
    """(wall seconds per run, {op type: (µs, calls)}, {node: µs}) over the profiled runs."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.enable_profiling = True
    options.profile_file_prefix = str(folder / "profile")
    session = ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
    for _ in range(WARMUP):
        session.run(None, feed())
    started = time.perf_counter()
    for _ in range(runs):
        session.run(None, feed())
    wall = (time.perf_counter() - started) / runs
    events = json.loads(Path(session.end_profiling()).read_text())
    by_op: Counter[str] = Counter()
    calls: Counter[str] = Counter()
    by_node: Counter[str] = Counter()
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            op = event["args"]["op_name"]
            by_op[op] += event["dur"]
            calls[op] += 1
            by_node[event["name"].removesuffix("_kernel_time")] += event["dur"]
    return wall, by_op, calls, by_node


def report(name: str, result: Any, runs: int, top: int) -> None:
    """Print one graph's profile (``runs`` timed runs after the warm-up; the profiler counts
    both)."""
    wall, by_op, calls, by_node = result
    total = sum(by_op.values())
    per_run = WARMUP + runs
    print(f"== {name}: {1e3 * wall:.1f} ms per run (kernels {total / per_run / 1e3:.1f} ms)")
    for op, microseconds in by_op.most_common(top):
        print(
            f"  {op:26s} {microseconds / per_run / 1e3:7.2f} ms  "
            f"{100 * microseconds / total:5.1f} %  {calls[op] // per_run} calls"
        )
    print("  nodes:")
    for node, microseconds in by_node.most_common(top):
        print(f"  {node[:72]:72s} {microseconds / per_run / 1e3:6.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--input-size", type=int, nargs=2, default=[224, 224], metavar=("H", "W"))
    parser.add_argument("--precision", default="int8", choices=("int8", "fp32"))
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args()
    os.environ["REMOTE_ROS_CACHE"] = ""
    torch.set_num_threads(1)
    size = (args.input_size[0], args.input_size[1])
    model, source, _ = bench_model(args.checkpoint, size)
    net: OnnxPoseNet = build_onnx_posenet(model, args.precision, check_accuracy=False)
    cpu = cpu_info()
    print(f"{source} at {size} HxW, ONNX Runtime {args.precision}, 1 thread; {cpu.model} "
          f"(flags {' '.join(cpu.flags)}); load {os.getloadavg()}")  # fmt: skip
    frames, _ = sim_keyframes("nasal", 4800, 2, 4, size, None)
    prev, cur = (f.numpy() for f in frames)
    caches = net.encode_frame(frames[0]), net.encode_frame(frames[1])

    def head_feed() -> dict[str, Any]:
        feed = {"prev": prev, "cur": cur}
        for prefix, cache in zip(("prev", "cur"), caches, strict=True):
            feed |= {f"{prefix}_{n}": a for n, a in zip(net.names, cache.arrays, strict=True)}
        return {k: v for k, v in feed.items() if k in net.head_inputs}

    with tempfile.TemporaryDirectory() as folder:
        encoder = profile(net.graphs[0], lambda: {"frame": cur}, args.runs, Path(folder))
        head = profile(net.graphs[1], head_feed, args.runs, Path(folder))
    report("encoder", encoder, args.runs, args.top)
    report("head", head, args.runs, args.top)


if __name__ == "__main__":
    main()
