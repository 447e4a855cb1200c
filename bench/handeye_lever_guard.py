"""What the hand-eye's lever guard (``remote_core.handeye.solve.MIN_SCALE_SHARE``) changes in X.

    python bench/handeye_lever_guard.py [--seeds 7101 7102 7103 7104 7105] [--motion-scale 0.3]
        [--frames 320] [--workers 1]

On bench/finetune_domain_shift.py's domain-shifted case (its texture and lighting family, labels
in a marker's frame with X of 140 deg and a 15 cm lever, 0.1 mm tracker noise), the shipped file
tracks each seed's sequence as `remote calibrate` does (``HAND_EYE_TRACKER_OPTIONS``: fixed
stride, the network's own motion) and the same pairs are solved twice: with the guard off (the
share at -inf) and on. Prints, per seed and per state, X's rotation and lever errors against the
true X, the solver's rotation 1-sigma, the scale as a share of the travel ratio and whether the
lever was held back; and, per seed, the network's mean forward (camera z) motion per pair
against the true one. Both solves take no 1-sigma limit, so every seed prints a figure.
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from remote_core.geometry import relative_pose, rotation_angle

sys.path.insert(0, str(Path(__file__).resolve().parent))

SHIPPED = "remote_ros/data/remote_sim.pt"


def solve_both(job: tuple[int, float, int]) -> list[str]:
    """One line per guard state for (seed, motion scale, frames)."""
    seed, motion_scale, frames = job
    from finetune_domain_shift import shifted_labelled_in_worker, true_camera_to_tool

    from remote_core.calibrate import HAND_EYE_TRACKER_OPTIONS, hand_eye_pairs
    from remote_core.data.tool_frame import label_poses
    from remote_core.evaluate import track_sequence
    from remote_core.tracker_options import load_tracker

    labelled = shifted_labelled_in_worker(seed, frames, motion_scale, 1)
    X = true_camera_to_tool()
    tracker = load_tracker(SHIPPED, threads=1, precision="fp32", **HAND_EYE_TRACKER_OPTIONS).tracker
    trajectory = track_sequence(tracker, labelled)
    A, B, independent = hand_eye_pairs(trajectory, label_poses(labelled))
    pairs = np.array([(a, b) for a, b, _ in trajectory.relative_estimates])
    camera = label_poses(labelled) @ X
    true_z = relative_pose(camera[pairs[:, 0]], camera[pairs[:, 1]])[:, 2, 3]
    seen_z = np.array([rel[2, 3] for _, _, rel in trajectory.relative_estimates])
    label = f"seed {seed}, motion {motion_scale:g}"
    return [
        f"{label}: the network's forward motion per pair {seen_z.mean() * 1e3:.3f} mm against "
        f"the true {true_z.mean() * 1e3:.3f} mm ({seen_z.mean() / true_z.mean():.2f}x, "
        f"{len(pairs)} pairs)",
        *guard_lines(label, A, B, independent, X),
    ]


def travel_ratio(A: np.ndarray, B: np.ndarray) -> float:
    """The solver's travel ratio: the tool's summed translation over the camera's, over every
    pair with finite motions."""
    finite = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    tool = np.linalg.norm(A[finite, :3, 3], axis=1).sum()
    return float(tool / np.linalg.norm(B[finite, :3, 3], axis=1).sum())


def guard_lines(
    label: str, A: np.ndarray, B: np.ndarray, independent: np.ndarray, X: np.ndarray
) -> list[str]:
    """The pairs (A, B, independent) solved with the guard off and on, a line each against the
    true ``X``."""
    import remote_core.handeye.solve as solve_module

    ratio = travel_ratio(A, B)
    guard = solve_module.MIN_SCALE_SHARE
    lines = []
    for state, share in (("off", -math.inf), ("on", guard)):
        solve_module.MIN_SCALE_SHARE = share
        try:
            cal = solve_module.solve_hand_eye(
                A, B, independent=independent, max_rotation_std_deg=math.inf
            )
        finally:
            solve_module.MIN_SCALE_SHARE = guard
        error = np.linalg.inv(X) @ cal.camera_to_tool
        lines.append(
            f"{label}, guard {state}: X "
            f"{math.degrees(float(rotation_angle(error[:3, :3]))):.1f} deg and "
            f"{np.linalg.norm(error[:3, 3]) * 1000:.0f} mm off (1-sigma "
            f"{cal.rotation_std_deg:.1f} deg), scale {cal.translation_scale:.3f} = "
            f"{cal.translation_scale / ratio:.3f} of the travel ratio, lever "
            f"{'held back' if cal.lever_held_back else f'{cal.lever_axes_estimated} axes'}"
        )
    return lines


def steady_turn_lines(seed: int) -> list[str]:
    """test/test_handeye.py's synthetic steady turn (good rotations, translations the advance
    plus noise twice its size, true scale 1) solved both ways; its true share is 1 / ratio."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))
    from test_handeye import X_TRUE, _steady_turn_pairs

    A, B, independent = _steady_turn_pairs(seed)
    finite_ratio = (
        np.linalg.norm(A[:, :3, 3], axis=1).sum() / np.linalg.norm(B[:, :3, 3], axis=1).sum()
    )
    label = f"steady turn seed {seed} (true share {1.0 / finite_ratio:.2f})"
    return guard_lines(label, A, B, independent, X_TRUE)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[7101, 7102, 7103, 7104, 7105])
    parser.add_argument("--motion-scale", type=float, default=0.3)
    parser.add_argument("--frames", type=int, default=320)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--steady-turn-seeds",
        type=int,
        nargs="+",
        metavar="SEED",
        help="instead, solve test/test_handeye.py's synthetic steady turn for these seeds",
    )
    args = parser.parse_args(argv)
    if args.steady_turn_seeds:
        for seed in args.steady_turn_seeds:
            print("\n".join(steady_turn_lines(seed)), flush=True)
        return 0
    jobs = [(seed, args.motion_scale, args.frames) for seed in args.seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        for lines in pool.map(solve_both, jobs):
            print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
