"""The `remote` command: one entry point, one module per subcommand.

Every module in this package whose name does not start with an underscore is a subcommand
module: it defines ``register(subparsers)``, which adds its parser and sets ``func`` to a
callable taking the parsed arguments and returning an exit code. Modules are discovered, so
adding a subcommand never edits this file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys


class UserError(Exception):
    """An error the user caused (bad file, bad option): printed as one line, exit code 2."""


def _frame_stride(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def add_frame_stride_argument(
    parser: argparse.ArgumentParser, default: int | None, default_text: str
) -> None:
    """``--frame-stride K`` into ``args.frame_stride``: a pair is frames i-k and i (the node's
    ``frame_stride`` parameter, the checkpoint's ``frame_stride`` metadata). ``--stride``, its
    earlier spelling, is still accepted."""
    parser.add_argument(
        "--frame-stride",
        "--stride",
        dest="frame_stride",
        type=_frame_stride,
        default=default,
        metavar="K",
        help=f"frame stride k: a pair is frames i-k and i ({default_text})",
    )


def _pixels(text: str) -> float:
    value = float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of pixels >= 0, got {text}")
    return value


def add_keyframe_arguments(parser: argparse.ArgumentParser) -> None:
    """``--keyframe-motion-px PX`` and ``--keyframe-max-span K`` into ``args.keyframe_motion_px``
    and ``args.keyframe_max_span`` (None: the checkpoint's, else the fixed stride and 16): the
    keyframe rule of `remote_core.keyframes`, as the node's parameters of the same names."""
    parser.add_argument(
        "--keyframe-motion-px",
        type=_pixels,
        metavar="PX",
        help="keyframes by measured image motion: a frame at or after the stride is the next "
        "keyframe once the image has moved PX pixels (median, at the network input); 0: the "
        "fixed stride (default: the checkpoint's, else 0)",
    )
    parser.add_argument(
        "--keyframe-max-span",
        type=_frame_stride,
        metavar="K",
        help="with --keyframe-motion-px: the latest keyframe, K frame periods after the last "
        "(default: the checkpoint's, else 16)",
    )


def keyframe_overrides(args: argparse.Namespace) -> dict[str, float | int | None]:
    """The tracker option overrides of `add_keyframe_arguments`' flags."""
    return {
        "keyframe_motion_px": args.keyframe_motion_px,
        "keyframe_max_span": args.keyframe_max_span,
    }


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog="remote", description="REMOTE endoscope ego-motion tracking: tools."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `remote` command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"remote {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"remote {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
