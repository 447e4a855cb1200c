"""Fit a checkpoint's covariance calibration on labelled simulator seeds, check it on others.

    python bench/fit_covariance.py SOURCE.pt TARGET [--pair-error JSON]
        [--keyframe-motion-px 1.5 --keyframe-max-span 16] [--seeds ...] [--held-out ...]
        [--frames 120] [--workers 2]

Tracks each randomised nasal sequence (the realistic camera, lens distortion on, rendered at
160 x 160 as the training data are: bench/fusion_floor.py's ``good`` case) with SOURCE as the
node would (fusion on, its keyframe rule, fp32 torch on one thread per worker), with the pair
error of ``--pair-error`` (bench/fit_pair_error.py's JSON) and the keyframe rule of the flags in
place of the checkpoint's where given, and fits the variance scale and the pair errors'
correlation time (`remote_core.covariance_calibration.fit_covariance_calibration`) on the
``--seeds``. A calibration SOURCE already has is the start: the new scale multiplies it. It then
tracks the ``--held-out`` seeds and prints the mean square of the normalised errors per
component there, per pair and per chained pose, before and after (the pose covariance replayed
from the pairs, `remote_core.covariance_calibration.pose_normalised_error_variance`): the
figure docs/results.md quotes. TARGET ending in ``.json`` gets the ``covariance_calibration``
metadata entry alone (for ``bench/ship_checkpoint.py --covariance-calibration``); ending in
``.pt`` gets SOURCE's checkpoint with the entry added (TARGET may be SOURCE: replaced
atomically, its float16 weights unchanged). The default seeds are disjoint from every training
and validation seed, from the fusion floor's cases (7950-7953) and from each other; the
held-out ones include test/test_fusion_sim.py's (7960-7965).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from remote_core.covariance_calibration import (
    METADATA_KEY,
    CalibrationPair,
    CovarianceCalibration,
    fit_covariance_calibration,
    pair_normalised_error_variance,
    pose_normalised_error_variance,
)
from remote_core.covariance_report import calibration_pairs
from remote_core.evaluate import track_sequence
from remote_core.metrics import write_metrics_json
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.pair_error import COMPONENTS
from remote_core.pair_error import METADATA_KEY as PAIR_ERROR_KEY
from remote_core.tracker_options import load_tracker
from remote_ros.cli import add_keyframe_arguments, keyframe_overrides

DEFAULT_SEEDS = (*range(7966, 7990), *range(8200, 8224), *range(8400, 8448))
DEFAULT_HELD_OUT = (*range(7960, 7966), *range(7990, 7996), *range(8300, 8336))


def track_seed(
    checkpoint: str, seed: int, frames: int, options: dict[str, Any]
) -> list[CalibrationPair]:
    """The tracked pairs (`CalibrationPair`) of ``checkpoint`` on the randomised nasal ``seed``
    with the tracker ``options``."""
    # A sibling script: importable when this one runs, not when a test loads its parser alone.
    from fusion_floor import case_sequence

    torch.set_num_threads(1)
    seq = case_sequence("good", frames, seed)
    loaded = load_tracker(checkpoint, threads=1, precision="fp32", **options)
    loaded.tracker.set_intrinsics(seq.K)
    return calibration_pairs(track_sequence(loaded.tracker, seq), seq)


def track_seeds(
    checkpoint: str, seeds: list[int], frames: int, options: dict[str, Any], workers: int
) -> list[list[CalibrationPair]]:
    """`track_seed` for each of ``seeds``, on ``workers`` processes."""
    if workers <= 1:
        return [track_seed(checkpoint, seed, frames, options) for seed in seeds]
    with ProcessPoolExecutor(workers) as pool:
        runs = [pool.submit(track_seed, checkpoint, seed, frames, options) for seed in seeds]
        return [run.result() for run in runs]


def _specs(seeds: list[int], frames: int) -> str:
    return " ".join(f"sim:{s}:{frames}:nasal:160x160:random" for s in seeds)


def format_row(values: np.ndarray) -> str:
    """``tx 0.52 ty 0.40 ...``: one figure per component."""
    return " ".join(f"{name} {v:.2f}" for name, v in zip(COMPONENTS, values, strict=True))


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="checkpoint to calibrate")
    parser.add_argument("target", help="a .json for the entry alone, or a .pt checkpoint")
    parser.add_argument(
        "--pair-error", help="bench/fit_pair_error.py's JSON, in place of the checkpoint's"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    parser.add_argument("--held-out", type=int, nargs="*", default=list(DEFAULT_HELD_OUT))
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--workers", type=int, default=1, help="processes, one thread each")
    add_keyframe_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    target = Path(args.target)
    if target.suffix not in (".json", ".pt"):
        parser.error(f"target {target}: expected a .json or a .pt file")
    if args.frames < 8:
        parser.error(f"--frames: at least 8 for a pair at k = 4, got {args.frames}")
    if set(args.seeds) & set(args.held_out):
        parser.error(
            f"--held-out shares seeds with --seeds: {sorted(set(args.seeds) & set(args.held_out))}"
        )
    options: dict[str, Any] = dict(keyframe_overrides(args))
    if args.pair_error:
        with open(args.pair_error) as handle:
            options["pair_error"] = json.load(handle).get(PAIR_ERROR_KEY)
    model, metadata = load_checkpoint(args.source)
    before = metadata.get(METADATA_KEY)
    previous = None if before is None else CovarianceCalibration.from_metadata(before)
    fitted = track_seeds(args.source, args.seeds, args.frames, options, args.workers)
    given = {k: v for k, v in keyframe_overrides(args).items() if v is not None}
    rule = ", ".join(f"{k} {v}" for k, v in given.items()) or "the checkpoint's"
    source = (
        f"bench/fit_covariance.py, fusion on, fp32, lens distortion on, keyframe rule {rule}"
        f"{', pair error ' + args.pair_error if args.pair_error else ''}: "
        f"{_specs(args.seeds, args.frames)}"
    )
    fit = fit_covariance_calibration(fitted, source)
    if previous is not None:
        scale = tuple(a * b for a, b in zip(fit.scale, previous.scale, strict=True))
        fit = CovarianceCalibration(scale, fit.correlation_frames, fit.pairs, fit.sequences, source)
    entry = fit.to_metadata()
    if target.suffix == ".json":
        write_metrics_json(target, {METADATA_KEY: entry})
    else:
        save_checkpoint(target, model, {**metadata, METADATA_KEY: entry}, half=True)
    print(f"{target}: {METADATA_KEY} from {fit.pairs} pairs of {fit.sequences} sequences")
    print(f"  scale  {format_row(np.asarray(fit.scale))}")
    print(f"  tau    {format_row(np.asarray(fit.correlation_frames))} (frame periods)")
    if args.held_out:
        held = track_seeds(args.source, args.held_out, args.frames, options, args.workers)
        factor = np.asarray(fit.scale) / (1.0 if previous is None else np.asarray(previous.scale))
        count = sum(len(pairs) for pairs in held)
        print(f"held out ({len(held)} sequences, {count} pairs), mean square of error / std:")
        print(f"  pairs as tracked  {format_row(pair_normalised_error_variance(held))}")
        print(f"  pairs calibrated  {format_row(pair_normalised_error_variance(held, factor))}")
        tau = previous.correlation_frames if previous is not None else 0.0
        print(f"  poses as tracked  {format_row(pose_normalised_error_variance(held, 1.0, tau))}")
        calibrated = pose_normalised_error_variance(held, factor, fit.correlation_frames)
        print(f"  poses calibrated  {format_row(calibrated)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
