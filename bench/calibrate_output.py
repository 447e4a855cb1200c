"""Calibrate a checkpoint's output scales on held-out sequences (least-squares shrinkage).

    python bench/calibrate_output.py runs/ship/best.pt runs/ship/calibrated.pt \
        --data sim:3400:200:nasal:160x160:random sim:3401:200:nasal:160x160:random ...

A network whose per-pair predictions p of the true relative motion t are partly noise is closer
to the truth, on average, when its output is shrunk: the scale a = sum(p . t) / sum(p . p) over
many pairs minimises sum |a p - t|^2, and a p is never worse than no motion in that sense (for
a > 0). This script tracks the ``--data`` sequences with the checkpoint's own options (as
`remote evaluate` does), fits one a for the translations (metres) and one for the rotation
vectors (axis x angle), and writes a copy of the checkpoint whose pose output layer applies them
(``translation_scale`` and ``rotation_scale`` of the config multiplied by a_t and a_r; the
weights are unchanged). Scaling the rotation vector scales each predicted rotation's angle.
The metadata gets ``output_calibration`` with both factors, the data and the per-pair errors
before and after. Use sequences that no training, validation or evaluation uses.
"""

from __future__ import annotations

import argparse

import numpy as np

from remote_core.evaluate import track_sequence
from remote_core.geometry import relative_pose
from remote_core.models import build_model
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.tracker_options import load_tracker
from remote_ros.cli._sources import open_sources


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis x angle (radians) of a rotation matrix [3, 3] (angles below pi)."""
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    norm = np.linalg.norm(axis)
    return np.zeros(3) if norm < 1e-12 else axis / norm * angle


def least_squares_scale(pred: np.ndarray, true: np.ndarray) -> float:
    """The a minimising sum |a pred - true|^2 over the rows."""
    return float(np.sum(pred * true) / max(float(np.sum(pred * pred)), 1e-30))


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="checkpoint to calibrate")
    parser.add_argument("target", help="calibrated checkpoint to write")
    parser.add_argument("--data", nargs="+", required=True, help="held-out bags or sim: specs")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    t_true, t_pred, r_true, r_pred = [], [], [], []
    for seq in open_sources(args.data):
        loaded = load_tracker(args.source, initial_pose=seq.poses[0])
        for a, b, rel in track_sequence(loaded.tracker, seq).relative_estimates:
            truth = relative_pose(seq.poses[a], seq.poses[b])
            t_true.append(truth[:3, 3])
            t_pred.append(rel[:3, 3])
            r_true.append(rotation_vector(truth[:3, :3]))
            r_pred.append(rotation_vector(rel[:3, :3]))
    t_true, t_pred = np.array(t_true), np.array(t_pred)
    r_true, r_pred = np.array(r_true), np.array(r_pred)
    a_t, a_r = least_squares_scale(t_pred, t_true), least_squares_scale(r_pred, r_true)

    def error(pred: np.ndarray, true: np.ndarray) -> float:
        return float(np.linalg.norm(pred - true, axis=1).mean())

    report = {
        "data": list(args.data),
        "pairs": len(t_true),
        "translation_factor": round(a_t, 4),
        "rotation_factor": round(a_r, 4),
        "translation_error_mm": [
            round(1000 * error(t_pred, t_true), 4),
            round(1000 * error(a_t * t_pred, t_true), 4),
        ],
        "rotation_error_deg": [
            round(float(np.degrees(error(r_pred, r_true))), 4),
            round(float(np.degrees(error(a_r * r_pred, r_true))), 4),
        ],
        "no_motion_mm_deg": [
            round(1000 * float(np.linalg.norm(t_true, axis=1).mean()), 4),
            round(float(np.degrees(np.linalg.norm(r_true, axis=1).mean())), 4),
        ],
    }
    model, metadata = load_checkpoint(args.source)
    config = model.config.replace(
        translation_scale=model.config.translation_scale * a_t,
        rotation_scale=model.config.rotation_scale * a_r,
    )
    calibrated = build_model(config)
    calibrated.load_state_dict(model.state_dict())
    metadata = {**metadata, "output_calibration": report, "calibrated_from": str(args.source)}
    metadata.pop("resume", None)
    save_checkpoint(args.target, calibrated, metadata)
    print(
        f"{len(t_true)} pairs: translation x{a_t:.3f} (error {report['translation_error_mm'][0]}"
        f" -> {report['translation_error_mm'][1]} mm, no motion "
        f"{report['no_motion_mm_deg'][0]}), rotation x{a_r:.3f} (error "
        f"{report['rotation_error_deg'][0]} -> {report['rotation_error_deg'][1]} deg, no motion "
        f"{report['no_motion_mm_deg'][1]}); wrote {args.target}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
