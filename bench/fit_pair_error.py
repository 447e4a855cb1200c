"""Measure a checkpoint's per-pair network error on held-out simulator seeds.

    python bench/fit_pair_error.py SOURCE.pt TARGET [--seeds 7966 ... 7989] [--frames 60]
        [--keyframe-motion-px 1.5 --keyframe-max-span 16 --rule-frames 120]

Tracks each held-out randomised nasal sequence (the realistic camera, lens distortion on,
rendered at 160 x 160 as the training data are) with SOURCE, fusion off, fp32 torch on one
thread, and compares every pair's network motion with the true one
(`remote_core.pair_error.fit_pair_error`: the RMS per component) at the fixed stride; with
``--keyframe-motion-px`` it tracks the seeds again with that keyframe rule and adds the error at
the longer spans the rule pairs (`remote_core.pair_error.fit_span_errors`: bins of one stride,
at least 10 pairs each). The fusion filter takes it as
the least variance the network has (`remote_core.fusion`), which is what calibrates its
covariance (docs/results.md). TARGET ending in ``.json`` gets the ``pair_error`` metadata entry
alone (for ``bench/ship_checkpoint.py --pair-error``); ending in ``.pt`` gets SOURCE's
checkpoint with the entry added (TARGET may be SOURCE: the file is replaced atomically, its
float16 weights unchanged). The default seeds are disjoint from every training, validation,
calibration and test seed in docs/results.md, and from the seeds the covariance's calibration
is checked on (bench/fusion_floor.py --calibration, test/test_fusion_sim.py: 7950-7965,
7990-7995).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from remote_core.geometry import relative_pose
from remote_core.metrics import write_metrics_json
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.motion_prior import pose_to_motion
from remote_core.pair_error import METADATA_KEY, PairError, fit_pair_error, fit_span_errors
from remote_core.sim import randomised_config, simulate
from remote_core.tracked_pose import TrackState
from remote_core.tracker_options import load_tracker

DEFAULT_SEEDS = tuple(range(7966, 7990))


def track_pairs(
    checkpoint: str, seeds: list[int], frames: int, rule: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Every tracked pair of ``checkpoint`` on randomised nasal ``seeds`` of ``frames`` frames,
    with the keyframe ``rule`` (tracker options): network motions [N, 6], true motions [N, 6],
    spans [N] (frame periods) and the tracker's stride."""
    predicted, truth, spans, stride = [], [], [], 4
    for seed in seeds:
        config = randomised_config("nasal", seed, frames, (160, 160), lens_distortion=True)
        rendered = list(simulate(config))
        loaded = load_tracker(checkpoint, fusion=False, threads=1, precision="fp32", **rule)
        tracker = loaded.tracker
        stride = tracker.frame_stride
        tracker.set_intrinsics(config.intrinsics())
        tracker.reset(initial_pose=rendered[0].pose)
        index_of = {frame.stamp_ns: i for i, frame in enumerate(rendered)}
        for i, frame in enumerate(rendered):
            answer = tracker.push(frame.rgb, frame.stamp_ns)
            if answer is None or answer.state is not TrackState.TRACKING:
                continue
            first = index_of[answer.anchor_stamp_ns]
            predicted.append(pose_to_motion(answer.network_relative))
            truth.append(pose_to_motion(relative_pose(rendered[first].pose, rendered[i].pose)))
            spans.append(i - first)
    return np.stack(predicted), np.stack(truth), np.array(spans, dtype=float), stride


def _specs(seeds: list[int], frames: int) -> str:
    return " ".join(f"sim:{s}:{frames}:nasal:160x160:random" for s in seeds)


def measure(
    checkpoint: str,
    seeds: list[int],
    frames: int,
    rule: dict[str, Any] | None = None,
    rule_frames: int = 120,
) -> PairError:
    """The pair error of ``checkpoint`` on randomised nasal ``seeds``: at the fixed stride on
    ``frames`` frames, and with a keyframe ``rule`` (tracker options ``keyframe_motion_px``,
    ``keyframe_max_span``; None: none) on ``rule_frames`` frames at the longer spans it pairs."""
    predicted, truth, _spans, stride = track_pairs(
        checkpoint, seeds, frames, {"keyframe_motion_px": 0.0}
    )
    source = (
        f"bench/fit_pair_error.py, fusion off, fp32, lens distortion on: {_specs(seeds, frames)}"
    )
    error = fit_pair_error(predicted, truth, stride, source)
    if rule is None:
        return error
    predicted, truth, spans, _stride = track_pairs(checkpoint, seeds, rule_frames, rule)
    rule_text = f"keyframe_motion_px {rule['keyframe_motion_px']}, keyframe_max_span "
    rule_text += f"{rule['keyframe_max_span']}"
    source += f"; longer spans with {rule_text}: {_specs(seeds, rule_frames)}"
    at_spans = fit_span_errors(predicted, truth, spans, stride)
    return dataclasses.replace(error, source=source, at_spans=at_spans)


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="checkpoint whose network is measured")
    parser.add_argument("target", help="a .json for the entry alone, or a .pt checkpoint")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument(
        "--keyframe-motion-px",
        type=float,
        metavar="PX",
        help="also measure the error at the longer spans this keyframe rule pairs "
        "(remote_core.keyframes), on --rule-frames frames per seed",
    )
    parser.add_argument("--keyframe-max-span", type=int, default=16, metavar="K")
    parser.add_argument("--rule-frames", type=int, default=120)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    target = Path(args.target)
    if target.suffix not in (".json", ".pt"):
        build_parser().error(f"target {target}: expected a .json or a .pt file")
    if args.frames < 8:
        build_parser().error(f"--frames: at least 8 for a pair at k = 4, got {args.frames}")
    torch.set_num_threads(1)
    rule = None
    if args.keyframe_motion_px is not None:
        rule = {
            "keyframe_motion_px": args.keyframe_motion_px,
            "keyframe_max_span": args.keyframe_max_span,
        }
    error = measure(args.source, args.seeds, args.frames, rule, args.rule_frames)
    entry = error.to_metadata()
    if target.suffix == ".json":
        write_metrics_json(target, {METADATA_KEY: entry})
    else:
        model, metadata = load_checkpoint(args.source)
        save_checkpoint(target, model, {**metadata, METADATA_KEY: entry}, half=True)
    rms = ", ".join(
        f"{name} {v:.3g}" for name, v in zip(entry["components"], error.rms, strict=True)
    )
    print(f"{target}: pair_error of {error.pairs} pairs at k={error.stride}: RMS {rms} (m, rad)")
    for entry in error.at_spans:
        rms = ", ".join(f"{v:.3g}" for v in entry.rms)
        print(f"  {entry.pairs} pairs at a mean span of {entry.span:.1f}: RMS {rms}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
