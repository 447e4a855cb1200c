"""How far the hand-eye's X lands from the true one, by where its camera motions come from.

    python bench/handeye_motion_source.py [--motion-scales 0.3 1.0] [--frames 320] [--seed 7101]

On bench/finetune_domain_shift.py's domain-shifted case (its texture and lighting family, labels
in a marker's frame with X of 140 deg and a 15 cm lever, 0.1 mm tracker noise), the shipped file
tracks the fine-tuning sequence four ways: the fused chain (the tracker's default) or the
network's own motion, at the fixed stride or with the shipped keyframe rule; each gives X by
`remote_core.train.finetune.calibrate_camera_to_tool` (what `remote finetune` runs). Prints X's
rotation and lever errors against the true X, the solver's own rotation 1-sigma and the
translation scale, one line per case (two worker processes, one torch thread each).
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from remote_core.geometry import rotation_angle

sys.path.insert(0, str(Path(__file__).resolve().parent))

SHIPPED = "remote_ros/data/remote_sim.pt"


def x_error(job: tuple[float, bool, bool, int, int]) -> tuple[float, float, float, float]:
    """(rotation error deg, lever error mm, claimed rotation 1-sigma deg, translation scale) of
    the hand-eye X for (motion scale, fusion, keyframe rule, frames, seed)."""
    motion_scale, fusion, rule, frames, seed = job
    from finetune_domain_shift import shifted_labelled_in_worker, true_camera_to_tool

    from remote_core.tracker_options import load_tracker
    from remote_core.train.finetune import calibrate_camera_to_tool

    labelled = shifted_labelled_in_worker(seed, frames, motion_scale, 1)
    X = true_camera_to_tool()
    options = {"keyframe_motion_px": None if rule else 0.0}
    loaded = load_tracker(SHIPPED, fusion=fusion, threads=1, precision="fp32", **options)
    calibration = calibrate_camera_to_tool(loaded.tracker, labelled, f"tracker:{SHIPPED}")
    error = np.linalg.inv(X) @ calibration.camera_to_tool
    angle = math.degrees(float(rotation_angle(error[:3, :3])))
    return (
        angle,
        float(np.linalg.norm(error[:3, 3]) * 1000),
        calibration.rotation_std_deg,
        calibration.translation_scale,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion-scales", type=float, nargs="+", default=[0.3, 1.0])
    parser.add_argument("--frames", type=int, default=320)
    parser.add_argument("--seed", type=int, default=7101)
    args = parser.parse_args(argv)
    jobs = [
        (scale, fusion, rule, args.frames, args.seed)
        for scale in args.motion_scales
        for fusion in (True, False)
        for rule in (False, True)
    ]
    with ProcessPoolExecutor(2) as pool:
        for job, (angle, lever, std, scale) in zip(jobs, pool.map(x_error, jobs), strict=True):
            source = "fused chain" if job[1] else "network's own motion"
            pairing = "keyframe rule" if job[2] else "fixed stride"
            print(
                f"motion {job[0]:g}, {source}, {pairing}: X {angle:.1f} deg and {lever:.0f} mm "
                f"off (solver's 1-sigma {std:.1f} deg), translation scale {scale:.3f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
