"""`remote convert`: a dataset folder -> a rosbag2 MCAP bag (see bags/README.md).

Thin layer: the readers are remote_core.data, the bag writing is msg_bridge.bag.write_sequence.
``--format bag-tf`` reads a user's recorded bag (images, /tf, /tf_static) with its ground truth
from the robot's TF (the TF-label flags of ``_sources``) and writes the standard bag.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from remote_core.data import (
    FORMATS,
    DatasetError,
    FrameReadError,
    ReaderOption,
    collect_options,
    open_sequence,
)
from remote_ros.cli import UserError
from remote_ros.cli._sources import (
    add_tf_label_arguments,
    camera_to_tool_for_reader,
    read_bag,
    tf_labels_from_args,
)

if TYPE_CHECKING:
    from msg_bridge.bag.sequence_like import SequenceLike

BAG_TF_FORMAT = "bag-tf"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "convert",
        help="convert a dataset folder into a rosbag2 MCAP bag",
        description=_description(),
    )
    _add_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone `remote convert` parser; its --format choices and dataset reader flags come
    from ``FORMATS`` as it is at the call."""
    parser = argparse.ArgumentParser(prog="remote convert", description=_description())
    _add_arguments(parser)
    return parser


def _description() -> str:
    return (
        f"Convert a dataset folder ({', '.join(FORMATS)}) into a rosbag2 bag "
        "(metadata version 9, MCAP) with /camera/image_raw (or .../compressed), "
        "/camera/camera_info and /ground_truth/pose. Written atomically. --format bag-tf "
        "converts a recorded bag of images, /tf and /tf_static, its ground truth from the "
        "robot's TF (--tf-world, --tf-tool, --camera-to-tool). An empty or undecodable frame "
        "is skipped with a warning and recorded in the bag's metadata (remote.skipped_frames, "
        "remote.skipped_frame_list); --strict refuses instead."
    )


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "src", metavar="SRC", help="dataset folder (with --format bag-tf: the recorded bag)"
    )
    parser.add_argument("out", metavar="OUT", help="bag directory to create")
    parser.add_argument(
        "--format", required=True, choices=sorted([*FORMATS, BAG_TF_FORMAT]), dest="fmt"
    )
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
    parser.add_argument("--zstd", action="store_true", help="zstd-compress the MCAP chunks")
    parser.add_argument("--force", action="store_true", help="replace an existing bag at OUT")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse a source with an empty or undecodable frame (default: skip such a frame "
        "with a warning naming it, and record the skips in the bag's metadata)",
    )
    add_reader_flags(parser)
    add_tf_label_arguments(parser)
    parser.set_defaults(func=run)


def _dest(flag: str) -> str:
    return flag.removeprefix("--").replace("-", "_")


def add_reader_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per option name the readers in ``FORMATS`` declare (their ``OPTIONS``), its help
    naming the formats that take it; an option with an off flag gets both, mutually exclusive.
    Every flag defaults to None (False for an off flag): the reader's own default applies."""
    group = parser.add_argument_group(
        "dataset reader options", "each applies only to the formats its help names"
    )
    for collected in collect_options(FORMATS):
        option = collected.option
        target = group if option.off_flag is None else group.add_mutually_exclusive_group()
        target.add_argument(
            option.flag,
            dest=_dest(option.flag),
            type=option.value_type,
            nargs=option.nargs,
            metavar=option.metavar,
            choices=option.choices,
            help=collected.help.replace("%", "%%"),
        )
        if option.off_flag is not None:
            target.add_argument(
                option.off_flag,
                dest=_dest(option.off_flag),
                action="store_true",
                help=collected.off_help.replace("%", "%%"),
            )


def reader_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword options for the reader of ``args.fmt`` from the reader flags given, each value
    converted by its declaration (e.g. --intrinsics FX FY CX CY -> 3x3 K). UserError naming the
    flag and the format for a flag that format's reader does not declare."""
    reader = FORMATS.get(args.fmt)
    accepted = () if reader is None else reader.OPTIONS
    accepted_names = {option.name for option in accepted}
    given: dict[str, Any] = {}
    for collected in collect_options(FORMATS):
        option = collected.option
        value = getattr(args, _dest(option.flag))
        off = option.off_flag is not None and getattr(args, _dest(option.off_flag))
        if value is None and not off:
            continue
        if option.name not in accepted_names:
            flag = option.off_flag if off else option.flag
            raise UserError(f"{flag} does not apply to --format {args.fmt}{_takes(accepted)}")
        given[option.name] = option.off_value if off else option.keyword_value(value)
    return given


def _takes(accepted: tuple[ReaderOption, ...]) -> str:
    flags = [flag for option in accepted for flag in (option.flag, option.off_flag) if flag]
    return f" (it takes {', '.join(flags)})" if flags else ""


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def run(args: argparse.Namespace) -> int:
    from msg_bridge.bag import BagError, write_sequence

    if args.compressed is False and (args.image_format != "jpeg" or args.jpeg_quality != 95):
        raise UserError("--image-format and --jpeg-quality apply only with --compressed")
    if not 1 <= args.jpeg_quality <= 100:
        raise UserError(f"--jpeg-quality {args.jpeg_quality} is not in 1-100")
    options = reader_options(args)
    tf_labels = tf_labels_from_args(args)
    if args.fmt == BAG_TF_FORMAT and tf_labels is None:
        raise UserError("--format bag-tf needs --tf-world, --tf-tool and --camera-to-tool")
    if args.fmt != BAG_TF_FORMAT and tf_labels is not None:
        raise UserError("--tf-world, --tf-tool and --camera-to-tool apply only to --format bag-tf")
    if tf_labels is None and args.camera_to_tool is not None:
        options["camera_to_tool"] = camera_to_tool_for_reader(args)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        seq: SequenceLike
        if tf_labels is not None:
            seq = read_bag(Path(args.src), tf_labels)
        else:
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
            skip_errors=() if args.strict else (FrameReadError,),
            on_skip=_warn_skipped,
        )
    except (DatasetError, BagError, ValueError, OSError) as exc:
        strict = args.strict and isinstance(exc, FrameReadError)
        suffix = " (--strict: nothing written; without it the frame is skipped)" if strict else ""
        raise UserError(f"{exc}{suffix}") from exc
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"wrote {summary.path}: {summary.frames} frames, {summary.poses} poses, "
        f"{summary.size_bytes / 1e6:.1f} MB in {summary.seconds:.1f} s "
        f"({summary.frames_per_second:.1f} frames/s)"
        + (f", {len(summary.skipped)} unreadable frames skipped" if summary.skipped else ""),
        file=sys.stdout,
    )
    return 0


def _warn_skipped(index: int, error: Exception) -> None:
    print(f"remote convert: warning: {error}; frame {index} skipped", file=sys.stderr)
