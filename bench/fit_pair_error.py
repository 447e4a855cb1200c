"""Measure a checkpoint's per-pair network error on held-out simulator seeds.

    python bench/fit_pair_error.py SOURCE.pt TARGET [--seeds 7966 ... 7989] [--frames 60]

Tracks each held-out randomised nasal sequence (the realistic camera, lens distortion on,
rendered at 160 x 160 as the training data are) with SOURCE, fusion off, fp32 torch on one
thread, and compares every pair's network motion with the true one
(`remote_core.pair_error.fit_pair_error`: the RMS per component). The fusion filter takes it as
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
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from remote_core.geometry import relative_pose
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.motion_prior import pose_to_motion
from remote_core.pair_error import METADATA_KEY, PairError, fit_pair_error
from remote_core.sim import randomised_config, simulate
from remote_core.tracked_pose import TrackState
from remote_core.tracker_options import load_tracker

DEFAULT_SEEDS = tuple(range(7966, 7990))


def measure(checkpoint: str, seeds: list[int], frames: int) -> PairError:
    """The pair error of ``checkpoint`` on randomised nasal ``seeds`` of ``frames`` frames."""
    predicted, truth, stride = [], [], None
    for seed in seeds:
        config = randomised_config("nasal", seed, frames, (160, 160), lens_distortion=True)
        rendered = list(simulate(config))
        # Pairs at the fixed stride: the entry's error is per pair of its ``stride``.
        loaded = load_tracker(
            checkpoint, fusion=False, threads=1, precision="fp32", keyframe_motion_px=0.0
        )
        tracker = loaded.tracker
        stride = tracker.frame_stride
        tracker.set_intrinsics(config.intrinsics())
        tracker.reset(initial_pose=rendered[0].pose)
        index_of = {frame.stamp_ns: i for i, frame in enumerate(rendered)}
        for i, frame in enumerate(rendered):
            answer = tracker.push(frame.rgb, frame.stamp_ns)
            if answer is None or answer.state is not TrackState.TRACKING:
                continue
            anchor = rendered[index_of[answer.anchor_stamp_ns]].pose
            predicted.append(pose_to_motion(answer.network_relative))
            truth.append(pose_to_motion(relative_pose(anchor, rendered[i].pose)))
    specs = " ".join(f"sim:{s}:{frames}:nasal:160x160:random" for s in seeds)
    source = f"bench/fit_pair_error.py, fusion off, fp32, lens distortion on: {specs}"
    return fit_pair_error(np.stack(predicted), np.stack(truth), stride or 4, source)


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="checkpoint whose network is measured")
    parser.add_argument("target", help="a .json for the entry alone, or a .pt checkpoint")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    parser.add_argument("--frames", type=int, default=60)
    return parser


def _write_json(path: Path, entry: dict) -> None:
    """Write ``entry`` to ``path`` atomically (a failed run leaves no partial file)."""
    handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(handle, "w") as out:
        json.dump({METADATA_KEY: entry}, out, indent=1)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    target = Path(args.target)
    if target.suffix not in (".json", ".pt"):
        build_parser().error(f"target {target}: expected a .json or a .pt file")
    if args.frames < 8:
        build_parser().error(f"--frames: at least 8 for a pair at k = 4, got {args.frames}")
    torch.set_num_threads(1)
    error = measure(args.source, args.seeds, args.frames)
    entry = error.to_metadata()
    if target.suffix == ".json":
        _write_json(target, entry)
    else:
        model, metadata = load_checkpoint(args.source)
        save_checkpoint(target, model, {**metadata, METADATA_KEY: entry}, half=True)
    rms = ", ".join(
        f"{name} {v:.3g}" for name, v in zip(entry["components"], error.rms, strict=True)
    )
    print(f"{target}: pair_error of {error.pairs} pairs at k={error.stride}: RMS {rms} (m, rad)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
