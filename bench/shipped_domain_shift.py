"""The shipped file without labels on the domain-shifted case, scored as the issue's check does.

    python bench/shipped_domain_shift.py [--seeds 7102 7103 7104 7105] [--motion-scale 0.3]
        [--frames 320] [--workers 2]

bench/finetune_domain_shift.py's texture and lighting family and marker-frame labels (X of
140 deg with a 15 cm lever, 0.1 mm tracker noise). The shipped file tracks each sequence as a
new user runs it (its defaults: the chain fused with its prior and the keyframe rule; and the
network alone beside it) and is scored in the labels' frame (``LabelFrame.to_labels``, as
`remote evaluate` writes estimate.tum and ground_truth.tum) two ways: with X's rotation and no
lever (what a camera-to-label rotation fitted on another sequence gives, the issue's check) and
with the true X. Prints ATE / RTE / ROT as ratios to the better prior per figure
(``ratio_to_best_prior`` of `remote evaluate`: the shipped file has no training motion prior,
so the priors are "no motion" and the tracker's online constant velocity), then to each, one
line per seed, chain and X (one torch thread per worker).
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

SHIPPED = "remote_ros/data/remote_sim.pt"
SCORED = ("ATE", "RTE", "ROT")


def _ratios(model: dict, prior: dict) -> str:
    if not all(key in prior for key in SCORED):
        return "-"
    return " / ".join(f"{model[key]['mean'] / prior[key]:.2f}" for key in SCORED)


def score_seed(job: tuple[int, float, int]) -> list[str]:
    """One line per (chain, X) for (seed, motion scale, frames)."""
    seed, motion_scale, frames = job
    from finetune_domain_shift import shifted_labelled_in_worker, true_camera_to_tool

    from remote_core.evaluate import prior_report, track_sequence
    from remote_core.geometry import make_pose
    from remote_core.label_frame import LabelFrame
    from remote_core.tracker_options import load_tracker

    labelled = shifted_labelled_in_worker(seed, frames, motion_scale, 2)
    X = true_camera_to_tool()
    lines = []
    for fusion in (True, False):
        for x_name, camera_to_tool in (
            ("X's rotation, no lever", make_pose(X[:3, :3], [0.0, 0.0, 0.0])),
            ("the true X", X),
        ):
            frame = LabelFrame(camera_to_tool, "bench")
            tracker = load_tracker(SHIPPED, fusion=fusion, threads=1).tracker
            seq = frame.camera_sequence(labelled)
            trajectory = frame.to_labels(track_sequence(tracker, seq), labelled)
            report = prior_report(trajectory, seq)
            model = trajectory.metrics()
            priors = report["priors"]
            best = " / ".join(f"{report['ratio_to_best_prior'][key]:.2f}" for key in SCORED)
            lines.append(
                f"seed {seed}, motion {motion_scale:g}, {'fused' if fusion else 'network alone'}, "
                f"{x_name}: x the better prior {best}; x no motion "
                f"{_ratios(model, priors['no_motion'])}, x online constant "
                f"velocity {_ratios(model, priors['online_constant_velocity'])} "
                f"({len(trajectory.indices)} frames)"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[7102, 7103, 7104, 7105])
    parser.add_argument("--motion-scale", type=float, default=0.3)
    parser.add_argument("--frames", type=int, default=320)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    jobs = [(seed, args.motion_scale, args.frames) for seed in args.seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        for lines in pool.map(score_seed, jobs):
            print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
