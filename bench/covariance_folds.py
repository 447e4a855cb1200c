"""Cross-validate the covariance calibration: fit on all folds but one, score on that one.

    python bench/covariance_folds.py [--checkpoint CKPT] --fold 7966-7989,8200-8223 \
        --fold 7960-7965,7990-7995,8300-8335 --fold 8400-8447 [--frames 120] [--workers 2]

Tracks every seed of every fold once as bench/fit_covariance.py does (the good case, fusion on,
the checkpoint's keyframe rule and pair error; a calibration the checkpoint already has is
replaced by none, so the figures start from the filter's own variance), then for each fold fits
the calibration on the other folds (`remote_core.covariance_calibration`) and prints the held-out
fold's mean squares of error / std per component, per pair and per chained pose (the pose
covariance replayed from the pairs), before and after: how far one calibration carries to
sequences it was not fitted on. Writes nothing.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from fit_covariance import format_row, track_seeds

from remote_core.covariance_calibration import (
    CovarianceCalibration,
    fit_covariance_calibration,
    pair_normalised_error_variance,
    pose_normalised_error_variance,
)

NONE = CovarianceCalibration((1.0,) * 6, (0.0,) * 6, 1, 1, "none")


def seed_list(text: str) -> list[int]:
    """``7966-7989,8200`` -> the seeds it names (inclusive ranges, comma-separated)."""
    seeds: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        try:
            seeds.extend(range(int(first), int(last or first) + 1))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected SEED or FIRST-LAST, got {part!r}") from None
    return seeds


def _geometric(values: np.ndarray) -> float:
    return float(np.exp(np.mean(np.log(values))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--fold", type=seed_list, action="append", required=True)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    if len(args.fold) < 2:
        parser.error("--fold: give at least two folds")
    options = {"covariance_calibration": NONE}
    tracked = [
        track_seeds(args.checkpoint, seeds, args.frames, options, args.workers)
        for seeds in args.fold
    ]
    for held, (seeds, sequences) in enumerate(zip(args.fold, tracked, strict=True)):
        fit = fit_covariance_calibration(
            [s for other, fold in enumerate(tracked) if other != held for s in fold]
        )
        pairs = pair_normalised_error_variance(sequences, fit.scale)
        poses = pose_normalised_error_variance(sequences, fit.scale, fit.correlation_frames)
        raw_pairs = pair_normalised_error_variance(sequences)
        raw_poses = pose_normalised_error_variance(sequences)
        count = sum(len(s) for s in sequences)
        print(f"fold {held + 1}: seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} seeds, {count} pairs)")
        print(f"  fitted on the others: scale {format_row(np.asarray(fit.scale))}")
        print(f"                        tau   {format_row(np.asarray(fit.correlation_frames))}")
        for name, values in (
            ("pairs, none      ", raw_pairs),
            ("pairs, calibrated", pairs),
            ("poses, none      ", raw_poses),
            ("poses, calibrated", poses),
        ):
            print(f"  {name} {format_row(values)} (geometric mean {_geometric(values):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
