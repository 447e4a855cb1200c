"""Accuracy cost and tracking rate of each inference backend and precision on held-out
simulator sequences, against fp32 torch (issue 14).

    source install/setup.bash
    python bench/bench_backends.py [--checkpoint CKPT] [--sim sim:9001:120:colon:256x256 ...]
                                   [--frame-stride 4] [--threads 1] [--configs torch:fp32 ...]
                                   [--json FILE]

The checkpoint defaults to the shipped ``remote_ros/data/remote_sim.pt``. Each configuration
(``backend:precision``; default: torch fp32, the reference, torch bf16 where the CPU has native
bf16, onnxruntime fp32 and onnxruntime int8) builds its tracker through
``remote_core.tracker_options.TrackerOptions`` like the node and ``remote evaluate`` (an ONNX
Runtime build exports, calibrates and runs its own short accuracy check first), tracks every
sequence from its first ground-truth pose and is scored with the paper's metrics. Printed per
configuration: the mean ATE, RTE (cm), ROT and DE (deg) over the sequences, the ATE cost
relative to fp32 torch (refused above 5 %, `remote_core.perf.int8_gate.MAX_ATE_COST`), the
largest distance between its trajectory and fp32 torch's (cm), and its tracking rate over the
whole sequences (pairs/s of wall time, preprocessing and chaining included: the figure
``remote evaluate`` sees on a longer bag).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from remote_core.evaluate import track_sequence
from remote_core.models.checkpoint import load_checkpoint
from remote_core.perf.cpu import cpu_info
from remote_core.perf.int8_gate import MAX_ATE_COST
from remote_core.tracker_options import TrackerOptions
from remote_core.train.sources import simulate_sequence
from remote_ros.cli import add_frame_stride_argument

DEFAULT_SIMS = (
    "sim:9001:120:colon:256x256",
    "sim:9002:120:colon:256x256",
    "sim:9003:120:nasal:256x256",
)
METRICS = ("ATE", "RTE", "ROT", "DE")


def default_configs() -> list[str]:
    """torch fp32 (the reference), torch bf16 where native, ONNX Runtime fp32 and int8."""
    bf16 = ["torch:bf16"] if cpu_info().fast_bf16 else []
    return ["torch:fp32", *bf16, "onnxruntime:fp32", "onnxruntime:int8"]


def run_config(
    model, metadata: dict, config: str, sequences: list, stride: int, threads: int
) -> dict:
    """Track every sequence with ``config`` (``backend:precision``): metrics, trajectories,
    rate."""
    backend, _, precision = config.partition(":")
    options = TrackerOptions.resolve(
        metadata,
        {"backend": backend, "precision": precision, "frame_stride": stride, "threads": threads},
        model=model,
    )
    tracker = options.build(model)
    trajectories, pairs, seconds = [], 0, 0.0
    for seq in sequences:
        start = time.perf_counter()
        trajectory = track_sequence(tracker, seq)
        seconds += time.perf_counter() - start
        pairs += len(trajectory.relative_estimates)
        trajectories.append(trajectory)
    means = {
        name: float(np.mean([t.metrics()[name]["mean"] for t in trajectories])) for name in METRICS
    }
    return {
        "config": config,
        "backend": tracker.backend,
        "precision": tracker.precision,
        "metrics": means,
        "trajectories": trajectories,
        "pairs_per_s": pairs / seconds,
        "build_check": getattr(tracker.model, "accuracy", None),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", help="default: the shipped remote_sim.pt")
    parser.add_argument("--sim", nargs="+", default=list(DEFAULT_SIMS), metavar="SPEC")
    add_frame_stride_argument(parser, 4, "default 4")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--configs", nargs="+", metavar="BACKEND:PRECISION")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    if args.checkpoint is None:
        from remote_ros.assets import default_checkpoint

        args.checkpoint = str(default_checkpoint())
    model, metadata = load_checkpoint(args.checkpoint)
    configs = args.configs or default_configs()
    if configs[0] != "torch:fp32":
        configs = ["torch:fp32", *configs]  # the reference comes first
    info = cpu_info()
    print(
        f"checkpoint {args.checkpoint} ({model.config.name}, input "
        f"{model.config.input_size} HxW), frame stride {args.frame_stride}, "
        f"{args.threads} threads, "
        f"{info.model} {list(info.flags)}, load {os.getloadavg()}"
    )
    sequences = [simulate_sequence(spec) for spec in args.sim]
    rows = [
        run_config(model, metadata, c, sequences, args.frame_stride, args.threads) for c in configs
    ]
    reference = rows[0]
    report = []
    for row in rows:
        gaps = [
            np.linalg.norm(t.estimate[:, :3, 3] - r.estimate[:, :3, 3], axis=1).max()
            for t, r in zip(row["trajectories"], reference["trajectories"], strict=True)
        ]
        cost = row["metrics"]["ATE"] / reference["metrics"]["ATE"] - 1.0
        m = row["metrics"]
        verdict = "ok" if cost <= MAX_ATE_COST else "REFUSED"
        print(
            f"{row['config']:<18} ({row['backend']} {row['precision']})  ATE "
            f"{100 * m['ATE']:.3f} cm  RTE {100 * m['RTE']:.4f} cm  ROT {m['ROT']:.3f} deg  "
            f"DE {m['DE']:.3f} deg  ATE cost {100 * cost:+.2f}% ({verdict})  max gap to fp32 "
            f"torch {100 * max(gaps):.4f} cm  {row['pairs_per_s']:.2f} pairs/s"
        )
        report.append(
            {
                k: row[k]
                for k in ("config", "backend", "precision", "metrics", "pairs_per_s", "build_check")
            }
            | {"ate_cost": cost, "max_gap_to_fp32_cm": 100 * float(max(gaps))}
        )
    if args.json:
        Path(args.json).write_text(
            json.dumps({"sequences": args.sim, "rows": report}, indent=2) + "\n"
        )


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
