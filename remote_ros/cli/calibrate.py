"""`remote calibrate LABELLED --out calib.yaml`: the camera-to-tool transform X from a recording.

LABELLED is a labelled bag (from `remote convert`, or a robot's recording with ``--tf-world`` /
``--tf-tool``), a dataset folder (``--format``) or a ``sim:`` spec whose labels are a tool's
poses (an optical tracker's marker, a robot's flange). The tracker (the checkpoint's
TrackerOptions, as `remote evaluate` builds it, at the fixed stride and with the network's own
motion: ``remote_core.calibrate.HAND_EYE_TRACKER_OPTIONS``) runs over it; its keyframe motions,
paired with the labels' motions at the same keyframes, give AX = XB (``remote_core.calibrate``).
Prints X, the translation scale (label metres per tracker metre), the residuals (rotation deg,
translation mm), the conditioning and the pairs; writes the YAML (``remote_core.handeye``) that
`remote evaluate --calibration` reads. Exit code 2 with the reason when the motion does not
determine X (e.g. a few degrees of rotation and one direction of travel).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from remote_ros.cli import UserError, add_frame_stride_argument
from remote_ros.cli._sources import add_tf_label_arguments, open_sources, tf_labels_from_args

IDENTITY_XYZ_QXYZW = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `calibrate` subcommand."""
    p = subparsers.add_parser(
        "calibrate",
        help="estimate the camera-to-tool transform (hand-eye) from one labelled recording",
        description="Track LABELLED and solve AX = XB for X = T_tool_cam (T_world_cam = "
        "T_world_tool @ X) and the translation scale; write them as YAML for `remote evaluate "
        "--calibration`.",
    )
    p.add_argument("labelled", metavar="LABELLED", help="bag, dataset folder or sim: spec")
    p.add_argument("--out", required=True, metavar="FILE", help="calibration YAML to write")
    p.add_argument(
        "--checkpoint",
        metavar="CKPT",
        help="model checkpoint (default: the shipped remote_ros/data/remote_sim.pt)",
    )
    p.add_argument(
        "--source",
        choices=("tracker",),
        default="tracker",
        help="what gives the camera's motions (default tracker: the checkpoint's predictions)",
    )
    p.add_argument("--format", default="simcol", help="reader when LABELLED is a dataset folder")
    add_frame_stride_argument(p, None, "default: the checkpoint's training stride, else 4")
    p.add_argument(
        "--spans",
        nargs="+",
        type=int,
        default=[1, 4, 16],
        metavar="M",
        help="spans in keyframe pairs of the hand-eye pairs (default 1 4 16: longer spans "
        "rotate more and determine the lever)",
    )
    p.add_argument(
        "--lever-prior",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="camera position in the tool frame (m) kept where the rotation cannot determine "
        "it (default 0 0 0)",
    )
    p.add_argument(
        "--no-scale", action="store_true", help="do not estimate the translation scale (1.0)"
    )
    p.add_argument(
        "--max-rotation-std",
        type=float,
        default=3.0,
        metavar="DEG",
        help="refuse when the 1-sigma of X's rotation about its worst axis exceeds this "
        "(default 3; inf writes the best fit whatever its figures, which the YAML keeps)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--threads", default="auto", metavar="N", help="CPU threads (default auto)")
    add_tf_label_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Track, solve, print, write; UserError (exit 2) naming LABELLED when X is undetermined."""
    from msg_bridge.bag import BagError
    from remote_core.calibrate import HAND_EYE_TRACKER_OPTIONS, calibrate_sequence
    from remote_core.data import FrameReadError
    from remote_core.evaluate import EvaluationError
    from remote_core.frames import FrameError
    from remote_core.handeye import HandEyeError, save_calibration
    from remote_core.models.checkpoint import CheckpointError
    from remote_core.tracker_options import load_tracker
    from remote_ros.cli.evaluate import _checkpoint_path, _threads

    if args.camera_to_tool is not None:
        raise UserError("--camera-to-tool is what calibrate estimates; leave it out")
    if not args.max_rotation_std > 0:
        raise UserError(f"--max-rotation-std must be > 0, got {args.max_rotation_std}")
    if any(m < 1 for m in args.spans):
        raise UserError(f"--spans must be positive, got {args.spans}")
    if args.tf_world is not None or args.tf_tool is not None:
        # The robot's tool poses themselves: TF labels with the identity extrinsic.
        args.camera_to_tool = IDENTITY_XYZ_QXYZW
    tf_labels = tf_labels_from_args(args)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise UserError(f"{out}: the folder {out.parent} does not exist")
    checkpoint = _checkpoint_path(args.checkpoint)
    try:
        tracker, options, _metadata = load_tracker(
            checkpoint,
            device=args.device,
            override_label="option",
            frame_stride=args.frame_stride,
            threads=_threads(args.threads),
            **HAND_EYE_TRACKER_OPTIONS,
        )
    except (CheckpointError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    sequences = open_sources([args.labelled], args.format, tf_labels)
    if len(sequences) != 1:
        raise UserError(
            f"{args.labelled}: holds {len(sequences)} sequences; calibrate one at a time"
        )
    print(f"remote calibrate: tracker options: {options.describe()}", file=sys.stderr)
    try:
        calibration = calibrate_sequence(
            sequences[0],
            tracker,
            spans=args.spans,
            estimate_scale=not args.no_scale,
            lever_prior=args.lever_prior,
            max_rotation_std_deg=args.max_rotation_std,
            source=f"tracker:{checkpoint}",
            unreadable=(BagError, FrameReadError),
        )
    except HandEyeError as exc:
        raise UserError(f"{args.labelled}: cannot determine camera_to_tool: {exc}") from exc
    except (EvaluationError, FrameError, ValueError) as exc:
        raise UserError(f"{args.labelled}: {exc}") from exc
    save_calibration(calibration, out)
    print(calibration.describe())
    print(f"remote calibrate: wrote {out}", file=sys.stderr)
    return 0
