"""`remote convert`: a dataset folder -> a rosbag2 MCAP bag (see bags/README.md).

Thin layer: the readers are remote_core.data, the bag writing is msg_bridge.bag.write_sequence.
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from remote_core.data import FORMATS, DatasetError, format_options, open_sequence
from remote_ros.cli import UserError

# CLI option -> reader option name, for the options only some formats take.
_READER_OPTIONS = {
    "fps": "fps",
    "sequence": "sequence",
    "pose_file": "pose_file",
    "sheet_unit": "sheet_unit",
    "trajectory": "trajectory",
    "crop": "crop",
    "intrinsics": "K",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "convert",
        help="convert a dataset folder into a rosbag2 MCAP bag",
        description=(
            "Convert a SimCol3D, EndoSLAM, NEPose or generic images+TUM folder into a rosbag2 bag "
            "(metadata version 9, MCAP) with /camera/image_raw (or .../compressed), "
            "/camera/camera_info and /ground_truth/pose. Written atomically."
        ),
    )
    parser.add_argument("src", metavar="SRC", help="dataset folder")
    parser.add_argument("out", metavar="OUT", help="bag directory to create")
    parser.add_argument("--format", required=True, choices=sorted(FORMATS), dest="fmt")
    parser.add_argument(
        "--compressed", action="store_true", help="write /camera/image_raw/compressed"
    )
    parser.add_argument(
        "--image-format",
        choices=("jpeg", "png"),
        default="jpeg",
        help="codec for --compressed (default jpeg)",
    )
    parser.add_argument(
        "--jpeg-quality",
        type=int,
        default=95,
        metavar="Q",
        help="JPEG quality 1-100 for --compressed (default 95)",
    )
    parser.add_argument(
        "--fps", type=float, help="frames/s for the stamps (simcol, endoslam, nepose)"
    )
    parser.add_argument("--zstd", action="store_true", help="zstd-compress the MCAP chunks")
    parser.add_argument("--force", action="store_true", help="replace an existing bag at OUT")
    parser.add_argument("--sequence", metavar="NAME", help="simcol: which Frames_<NAME> folder")
    parser.add_argument("--pose-file", metavar="XLSX", help="endoslam: the pose sheet")
    parser.add_argument(
        "--sheet-unit",
        choices=("m", "cm", "mm"),
        help="endoslam: unit of the sheet's translations (default m)",
    )
    parser.add_argument(
        "--trajectory",
        metavar="FILE",
        help="tum: the TUM file (nepose: the traj.xlsx) if not the default",
    )
    crop = parser.add_mutually_exclusive_group()
    crop.add_argument(
        "--crop",
        nargs=3,
        type=int,
        metavar=("X", "Y", "SIZE"),
        help="nepose: square crop (default: centred square, x 420-1500 at 1920x1080)",
    )
    crop.add_argument("--no-crop", action="store_true", help="nepose: keep the full frame")
    parser.add_argument(
        "--intrinsics",
        nargs=4,
        type=float,
        metavar=("FX", "FY", "CX", "CY"),
        help="pinhole intrinsics in pixels at the source resolution",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _reader_options(args: argparse.Namespace) -> dict[str, Any]:
    given: dict[str, Any] = {}
    for flag, option in _READER_OPTIONS.items():
        value = getattr(args, flag)
        if value is not None:
            given[option] = value
    if args.no_crop:
        given["crop"] = None
    if "K" in given:
        fx, fy, cx, cy = given["K"]
        given["K"] = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    if "crop" in given and given["crop"] is not None:
        given["crop"] = tuple(given["crop"])
    accepted = format_options(args.fmt)
    for option in given:
        if option not in accepted:
            flag = next(f for f, o in _READER_OPTIONS.items() if o == option)
            flag = "no-crop" if option == "crop" and args.no_crop else flag.replace("_", "-")
            raise UserError(f"--{flag} does not apply to --format {args.fmt}")
    return given


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def run(args: argparse.Namespace) -> int:
    from msg_bridge.bag import BagError, write_sequence

    if args.compressed is False and (args.image_format != "jpeg" or args.jpeg_quality != 95):
        raise UserError("--image-format and --jpeg-quality apply only with --compressed")
    if not 1 <= args.jpeg_quality <= 100:
        raise UserError(f"--jpeg-quality {args.jpeg_quality} is not in 1-100")
    options = _reader_options(args)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        seq = open_sequence(args.src, args.fmt, **options)
        summary = write_sequence(
            seq,
            args.out,
            compressed=args.compressed,
            image_format=args.image_format,
            jpeg_quality=args.jpeg_quality,
            zstd=args.zstd,
            force=args.force,
            progress=not args.quiet,
        )
    except (DatasetError, BagError, ValueError, OSError) as exc:
        raise UserError(str(exc)) from exc
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"wrote {summary.path}: {summary.frames} frames, {summary.poses} poses, "
        f"{summary.size_bytes / 1e6:.1f} MB in {summary.seconds:.1f} s "
        f"({summary.frames_per_second:.1f} frames/s)",
        file=sys.stdout,
    )
    return 0
