"""`remote finetune` on a simulator case the shipped file never saw, scored against both priors.

    python bench/finetune_domain_shift.py OUT_DIR --time-limit 5 --frames 160 --threads 1 \
        [--motion-scale 0.3] [--finetune-args "--keyframe-motion-px 0"]

The domain shift: the nasal scene with another mucosa texture family (paler, yellower tissue,
denser and darker vessels, coarser colour patches; the scene profile is replaced in this process
only) under another lighting family (dim, warm light with strong highlights and vignetting,
outside the randomisation ranges of the shipped file's training data). Labels in a marker's
frame as an optical tracker gives them: T_world_tool = T_world_cam @ inv(X) with X = T_tool_cam
a rotation of 140 deg and a lever of about 15 cm, plus the tracker's noise (0.1 mm RMS on the
position, 0.1 mm / 15 cm on the orientation). Two sequences (seeds FIT and TEST): ``remote
finetune`` runs on FIT's bag; the checkpoint then tracks TEST, whose labels it converts with the
X it stores, and ATE / RTE / ROT are compared with "no motion" and "constant velocity" (the
checkpoint's ``motion_prior``, fitted on FIT) on the same frames, for the network alone and for
the tracker's default chain fused with that prior. The shipped file on TEST with the true X (the
network alone) is the reference. ``--motion-scale`` scales the simulated hand-held motion (0.3:
about the real footage's fraction of a pixel per pair at k = 4, NOTES §6); ``--finetune-args``
passes more flags to `remote finetune`. Writes OUT_DIR/domain_shift.json and prints it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from remote_core.evaluate import track_sequence
from remote_core.geometry import make_pose, quat_to_rot, rotation_angle
from remote_core.label_frame import LabelFrame
from remote_core.motion_prior import MotionPrior
from remote_core.sim import scenes
from remote_core.sim.config import RenderOptions, SimConfig
from remote_core.tracker_options import load_tracker
from remote_core.train.finetune import LabelledSpan, constant_velocity, prior_comparison
from remote_core.train.sources import InMemorySequence

SHIFTED_NASAL = replace(
    scenes.NASAL,
    mucosa_light_srgb=(0.96, 0.80, 0.62),
    mucosa_dark_srgb=(0.70, 0.42, 0.22),
    colour_scale=0.012,
    vessel_density_per_cm2=6.0,
    vessel_width_texels=(1.5, 2.5),
    vessel_contrast=1.6,
)
SHIFTED_LIGHT = RenderOptions(
    specular=3.0,
    vignetting=0.95,
    fov_mask=True,
    exposure=0.45,
    colour_gain=(1.3, 0.8, 0.6),
    noise_sigma=2.0,
    jpeg_quality=80,
)
X_AXIS = np.array([0.3, 0.9, -0.3])
X_ANGLE_DEG = 140.0
X_LEVER_M = np.array([0.02, -0.04, 0.14])
MARKER_NOISE_M = 1.0e-4


def true_camera_to_tool() -> np.ndarray:
    """X = T_tool_cam of the simulated rig: 140 deg about X_AXIS, lever X_LEVER_M (metres)."""
    axis = X_AXIS / np.linalg.norm(X_AXIS)
    half = math.radians(X_ANGLE_DEG) / 2.0
    quat = np.array([math.cos(half), *(math.sin(half) * axis)])
    return make_pose(quat_to_rot(quat), X_LEVER_M)


def render(seed: int, frames: int, size: int, motion_scale: float = 1.0) -> InMemorySequence:
    """One sequence of the shifted family (exact camera poses), its hand-held motion scaled by
    ``motion_scale``."""
    from remote_core.sim import simulate

    config = SimConfig(
        scene="nasal",
        size=(size, size),
        seed=seed,
        frames=frames,
        render=SHIFTED_LIGHT,
        motion_scale=motion_scale,
    )
    shots = list(simulate(config))
    return InMemorySequence(
        name=f"shifted_nasal_{seed}",
        frames=[s.rgb for s in shots],
        stamps_ns=np.array([s.stamp_ns for s in shots], dtype=np.int64),
        poses=np.array([s.pose for s in shots]),
        K=config.intrinsics(),
        native_unit="mm",
        source_format="sim",
        conversion="remote_core.sim, shifted texture and lighting family (bench)",
    )


def marker_labels(seq: InMemorySequence, X: np.ndarray, seed: int) -> LabelledSpan:
    """``seq`` with T_world_tool = T_world_cam @ inv(X) plus optical-tracker noise."""
    rng = np.random.default_rng(seed)
    tool = seq.poses @ np.linalg.inv(X)
    lever = float(np.linalg.norm(X[:3, 3]))
    for T in tool:
        small = rng.normal(0.0, MARKER_NOISE_M / lever / math.sqrt(3), 3)
        angle = float(np.linalg.norm(small))
        quat = np.array([math.cos(angle / 2), *(np.sin(angle / 2) * small / max(angle, 1e-15))])
        T[:3, :3] = T[:3, :3] @ quat_to_rot(quat)
        T[:3, 3] += rng.normal(0.0, MARKER_NOISE_M / math.sqrt(3), 3)
    return LabelledSpan(seq, 0, len(seq), tool, seq.valid, seq.name)


def shifted_labelled_in_worker(
    seed: int, frames: int, motion_scale: float, label_seed: int
) -> LabelledSpan:
    """For a bench worker process: one torch thread, the nasal scene profile replaced by the
    shifted family in this process, and sequence ``seed`` (160 x 160) with marker-frame labels
    (X = ``true_camera_to_tool()``, tracker noise drawn from ``label_seed``)."""
    import torch

    torch.set_num_threads(1)
    scenes.PROFILES["nasal"] = SHIFTED_NASAL
    return marker_labels(render(seed, frames, 160, motion_scale), true_camera_to_tool(), label_seed)


def score(
    checkpoint: str, labelled: LabelledSpan, X: np.ndarray, prior: MotionPrior, fusion: bool
) -> dict:
    """Track ``labelled`` (tool poses) with ``checkpoint`` (its tracker fused with its motion
    prior, or the network alone) on camera poses tool @ X, and score it in the labels' frame as
    `remote evaluate` does (``LabelFrame.to_labels``), "constant velocity" chained in the camera
    frame beside it and mapped the same way."""
    frame = LabelFrame(X, "bench")
    loaded = load_tracker(checkpoint, fusion=fusion)
    tracked = track_sequence(loaded.tracker, frame.camera_sequence(labelled))
    cv = constant_velocity(tracked, prior).estimate
    in_labels = frame.to_labels(
        replace(tracked, prior_estimates={"constant_velocity": cv}), labelled
    )
    return prior_comparison(in_labels, prior, in_labels.prior_estimates["constant_velocity"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--time-limit", type=float, default=5.0, help="finetune minutes")
    parser.add_argument("--frames", type=int, default=160)
    parser.add_argument("--size", type=int, default=160)
    parser.add_argument("--seeds", type=int, nargs=2, default=(7101, 7102), metavar=("FIT", "TEST"))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--base", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--motion-scale", type=float, default=1.0)
    parser.add_argument("--finetune-args", default="", help="more `remote finetune` flags")
    args = parser.parse_args(argv)
    import torch

    from msg_bridge.bag import write_sequence
    from remote_core.models.checkpoint import load_checkpoint

    torch.set_num_threads(args.threads)
    scenes.PROFILES["nasal"] = SHIFTED_NASAL
    args.out.mkdir(parents=True, exist_ok=True)
    X = true_camera_to_tool()
    fit = marker_labels(render(args.seeds[0], args.frames, args.size, args.motion_scale), X, 1)
    test = marker_labels(render(args.seeds[1], args.frames, args.size, args.motion_scale), X, 2)
    bag = args.out / "fit_bag"
    write_sequence(fit, bag, progress=False, force=True)
    checkpoint = args.out / "finetuned.pt"
    started = time.monotonic()
    done = subprocess.run(
        ["remote", "finetune", str(bag), "--out", str(checkpoint), "--checkpoint", args.base,
         "--time-limit", str(args.time_limit), "--threads", str(args.threads), "--no-progress",
         *shlex.split(args.finetune_args)],
        capture_output=True, text=True, env=os.environ, check=False,
    )  # fmt: skip
    sys.stderr.write(done.stderr)
    if done.returncode != 0:
        return done.returncode
    wall = time.monotonic() - started
    _model, metadata = load_checkpoint(checkpoint)
    X_fit = np.array(metadata["camera_to_tool"])
    prior = MotionPrior.from_metadata(metadata["motion_prior"])
    error = np.linalg.inv(X) @ X_fit
    result = {
        "frames": args.frames,
        "seeds": list(args.seeds),
        "time_limit_min": args.time_limit,
        "motion_scale": args.motion_scale,
        "finetune_args": args.finetune_args,
        "keyframe_rule": metadata["finetune"]["settings"].get("keyframe_rule"),
        "finetune_wall_s": round(wall, 1),
        "finetune_stdout": done.stdout.strip(),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "X_rotation_error_deg": math.degrees(float(rotation_angle(error[:3, :3]))),
        "X_lever_error_mm": float(np.linalg.norm(error[:3, 3]) * 1000),
        "calibration": metadata["finetune"]["calibration"],
        "epochs": metadata["finetune"]["epochs_completed"],
        "best_epoch": metadata["finetune"]["best_epoch"],
        "finetuned_on_test": score(str(checkpoint), test, X_fit, prior, fusion=False),
        "finetuned_on_test_fused": score(str(checkpoint), test, X_fit, prior, fusion=True),
        "shipped_on_test_true_X": score(args.base, test, X, prior, fusion=False),
    }
    text = json.dumps(result, indent=1, default=float)
    (args.out / "domain_shift.json").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
