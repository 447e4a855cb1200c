"""The floor on the simulator: fused vs raw network vs the priors, on cases made to be hard.

    python bench/fusion_floor.py [--checkpoint CKPT] [--frames 40] [--cases good tiny noise unseen]

Cases (held-out seeds, none in the shipped file's training or validation data):

* ``good``: domain-randomised nasal, as trained: the network has signal;
* ``tiny``: nasal at 0.15x the calibrated hand-held motion (NOTES §6: sub-pixel motion at the
  network input), so the network has little signal;
* ``noise``: the good case's frames replaced by uniform noise: an uninformative network;
* ``unseen``: plain (not randomised) nasal rendering, a texture and lighting family the shipped
  file never saw (it saw randomised nasal and plain colon);
* ``shifted``: the hardest: bench/finetune_domain_shift.py's texture and lighting family (paler
  tissue, dense vessels, dim warm light, strong highlights, JPEG), outside the randomisation
  ranges of the training data, at the calibrated hand-held motion (NOTES §6);
* ``biased``: the good case's frames with the network's answers degraded the way NOTES §6
  measured on real footage: translation x2.5 and a consistent rotation of 0.6 deg per pair
  (plus 0.4 deg of noise per axis) that the images do not show; only the label-free image check
  can tell (the innovations see a consistent bias as motion).

For each, `remote evaluate`'s tracker runs with fusion on and off; prints the means of ATE, RTE
(mm) and ROT (deg) for fused, raw and each prior (`remote_core.evaluate.prior_report`), the
ratios fused / better prior and fused / raw, the image-check median and the fused covariance's
normalised-error variances. `floor_case` is what test/test_fusion_sim.py checks.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import torch

from remote_core.covariance_report import covariance_report
from remote_core.evaluate import prior_report, track_sequence
from remote_core.geometry import make_pose, quat_exp, quat_to_rot, rot_to_quat, vec_to_pose
from remote_core.pair_error import COMPONENTS
from remote_core.sim import SimConfig, randomised_config, scenes, simulate
from remote_core.tracker import Tracker
from remote_core.tracker_options import load_tracker
from remote_core.train.sources import InMemorySequence
from remote_ros.cli import add_keyframe_arguments, keyframe_overrides

CASES = ("good", "tiny", "noise", "unseen", "shifted", "biased")


def case_sequence(case: str, frames: int, seed: int = 7950) -> InMemorySequence:
    """The simulated sequence of ``case`` (module docstring), 160 x 160 like the training data."""
    if case in ("good", "noise", "biased"):
        config = randomised_config("nasal", seed, frames, (160, 160), lens_distortion=True)
    elif case == "tiny":
        config = randomised_config("nasal", seed + 1, frames, (160, 160), lens_distortion=True)
        config = dataclasses.replace(config, motion_scale=0.15)
    elif case == "unseen":
        config = SimConfig(scene="nasal", size=(160, 160), seed=seed + 2, frames=frames)
    elif case == "shifted":
        return shifted_sequence(frames, seed + 3)
    else:
        raise ValueError(f"case: expected one of {CASES}, got {case!r}")
    rendered = list(simulate(config))
    images = [f.rgb for f in rendered]
    if case == "noise":
        rng = np.random.default_rng(seed)
        images = [rng.integers(0, 256, image.shape, dtype=np.uint8) for image in images]
    return InMemorySequence(
        name=f"{case}:{seed}",
        frames=images,
        stamps_ns=np.array([f.stamp_ns for f in rendered], dtype=np.int64),
        poses=np.stack([f.pose for f in rendered]),
        K=config.intrinsics(),
    )


def shifted_sequence(frames: int, seed: int) -> InMemorySequence:
    """The ``shifted`` case: finetune_domain_shift's family, rendered with its scene profile
    swapped in for this call only."""
    from finetune_domain_shift import SHIFTED_NASAL, render

    original = scenes.PROFILES["nasal"]
    scenes.PROFILES["nasal"] = SHIFTED_NASAL
    try:
        return render(seed, frames, 160)
    finally:
        scenes.PROFILES["nasal"] = original


def degrade_like_real_footage(tracker: Tracker, seed: int = 0) -> None:
    """The ``biased`` case: ``tracker``'s network answers, translation x2.5, composed with a
    consistent rotation of 0.6 deg per pair and 0.4 deg of noise per axis (NOTES §6)."""
    rng = np.random.default_rng(seed)
    network = tracker._predict
    axis = np.array([0.6, 0.8, 0.0])
    bias = make_pose(quat_to_rot(quat_exp(0.5 * np.radians(0.6) * axis)), np.zeros(3))

    def degraded(anchor, tensor, *, reuse=True):
        vector, log_scale, cache = network(anchor, tensor, reuse=reuse)
        pose = vec_to_pose(vector)
        noise = rng.normal(0.0, np.radians(0.4), 3)
        turn = bias @ make_pose(quat_to_rot(quat_exp(0.5 * noise)), np.zeros(3))
        pose = make_pose(pose[:3, :3] @ turn[:3, :3], 2.5 * pose[:3, 3])
        return np.concatenate([pose[:3, 3], rot_to_quat(pose[:3, :3])]), log_scale, cache

    tracker._predict = degraded  # type: ignore[method-assign]


def floor_case(
    checkpoint: str, seq: InMemorySequence, degraded: bool = False, **options: Any
) -> dict[str, Any]:
    """Fused and raw means (ATE m, RTE m, ROT deg), the priors and the fused run's report,
    and the scored frames' ``indices`` (the same for both chains: keyframes follow the images);
    ``degraded``: the network's answers degraded (`degrade_like_real_footage`); ``options``:
    more tracker options (e.g. the keyframe rule's)."""
    out: dict[str, Any] = {}
    for fusion in (True, False):
        loaded = load_tracker(checkpoint, fusion=fusion, threads=1, precision="fp32", **options)
        loaded.tracker.set_intrinsics(seq.K)
        if degraded:
            degrade_like_real_footage(loaded.tracker)
        trajectory = track_sequence(loaded.tracker, seq)
        metrics = trajectory.metrics()
        key = "fused" if fusion else "raw"
        out[key] = {m: float(metrics[m]["mean"]) for m in ("ATE", "RTE", "ROT")}
        if fusion:
            out["report"] = prior_report(trajectory, seq)
            out["indices"] = trajectory.indices
    return out


def calibration_of_seed(
    checkpoint: str, frames: int, seed: int, options: dict[str, Any]
) -> dict[str, Any]:
    """The fused run's covariance report (`remote_core.covariance_report`) on the good case at
    ``seed``."""
    torch.set_num_threads(1)
    seq = case_sequence("good", frames, seed)
    loaded = load_tracker(checkpoint, threads=1, precision="fp32", **options)
    loaded.tracker.set_intrinsics(seq.K)
    return covariance_report(track_sequence(loaded.tracker, seq), seq)


def calibration(
    checkpoint: str, frames: int, seeds: list[int], workers: int = 1, **options: Any
) -> int:
    """Print the mean squares of the fused pairs' and poses' normalised errors per seed and
    over all pairs and poses (``options``: more tracker options, as `floor_case`)."""
    names = COMPONENTS
    with ProcessPoolExecutor(max(workers, 1)) as pool:
        runs = [pool.submit(calibration_of_seed, checkpoint, frames, s, options) for s in seeds]
        reports = [run.result() for run in runs]
    print("| seed | level | n | " + " | ".join(names) + " |\n|" + " --- |" * 9)
    totals = {"pairs": np.zeros(6), "poses": np.zeros(6)}
    counts = {"pairs": 0, "poses": 0}
    for seed, report in zip(seeds, reports, strict=True):
        for level, key in (("pairs", "normalised_error_variance"),
                           ("poses", "pose_normalised_error_variance")):  # fmt: skip
            values = np.array([report[key][k] for k in names])
            totals[level] += report[level] * values
            counts[level] += report[level]
            cells = " | ".join(f"{v:.2f}" for v in values)
            print(f"| {seed} | {level} | {report[level]} | {cells} |")
    for level in ("pairs", "poses"):
        mean = totals[level] / counts[level]
        cells = " | ".join(f"{v:.2f}" for v in mean)
        geometric = float(np.exp(np.mean(np.log(mean))))
        print(f"| all | {level} | {counts[level]} | {cells} | (geometric mean {geometric:.2f})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    parser.add_argument(
        "--calibration",
        nargs="+",
        type=int,
        metavar="SEED",
        help="instead: the fused covariance's calibration on the good case at these seeds "
        "(mean square of error / published std per component, per pair and per chained pose, "
        "per seed and over them)",
    )
    parser.add_argument(
        "--workers", type=int, default=1, help="with --calibration: processes, one thread each"
    )
    add_keyframe_arguments(parser)
    args = parser.parse_args(argv)
    rule = keyframe_overrides(args)
    torch.set_num_threads(1)
    if args.calibration:
        return calibration(args.checkpoint, args.frames, args.calibration, args.workers, **rule)
    print("| case | run | ATE mm | RTE mm | ROT deg |\n| --- | --- | --- | --- | --- |")
    for case in args.cases:
        seq = case_sequence(case, args.frames)
        result = floor_case(args.checkpoint, seq, degraded=case == "biased", **rule)
        report = result["report"]
        rows = [("fused", result["fused"]), ("raw", result["raw"])]
        rows += [(name, v) for name, v in report["priors"].items() if "missing" not in v]
        for name, values in rows:
            print(f"| {case} | {name} | {values['ATE'] * 1e3:.3f} | {values['RTE'] * 1e3:.3f} "
                  f"| {values['ROT']:.3f} |")  # fmt: skip
        ratios = report["ratio_to_best_prior"]
        raw = {m: result["fused"][m] / result["raw"][m] for m in ("ATE", "RTE", "ROT")}
        print(
            f"| {case} | fused / better prior | {ratios['ATE']:.2f} | {ratios['RTE']:.2f} "
            f"| {ratios['ROT']:.2f} |\n| {case} | fused / raw | {raw['ATE']:.2f} | "
            f"{raw['RTE']:.2f} | {raw['ROT']:.2f} |"
        )
        print(f"<!-- {case}: label_free {report['label_free']}, covariance "
              f"{report['covariance']} -->", file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
