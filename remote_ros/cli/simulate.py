"""`remote simulate`: render a synthetic endoscopy sequence into a SimCol3D-layout folder."""

from __future__ import annotations

import argparse

from remote_core.sim import (
    RenderOptions,
    SimcolOutputError,
    SimConfig,
    SimConfigError,
    write_simcol,
)
from remote_core.sim.config import SCENES

from . import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="render a synthetic colon or nasal sequence (SimCol3D layout)",
        description=(
            "Render a synthetic endoscopy sequence with exact poses, depth and optical flow and "
            "write it in the SimCol3D folder layout (see docs/simulator.md)."
        ),
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--frames", type=int, default=300, metavar="N", help="frames (300)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (0)")
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(256, 256),
        metavar=("W", "H"),
        help="image size in pixels (256 256)",
    )
    parser.add_argument(
        "--flow-stride",
        type=int,
        default=None,
        metavar="K",
        help="also write the exact flow from frame i to i+K (and its mask)",
    )
    parser.add_argument("--scene", choices=SCENES, default="colon", help="scene (colon)")
    parser.add_argument(
        "--name", default="S1", help="sequence name in the file names, Frames_<NAME> (S1)"
    )
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate in Hz (30)")
    parser.add_argument("--fov-mask", action="store_true", help="circular field of view")
    parser.add_argument(
        "--blur", type=float, default=0.0, metavar="SIGMA", help="Gaussian blur sigma, pixels"
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="sensor noise sigma, 8-bit grey levels",
    )
    parser.add_argument("--force", action="store_true", help="replace a non-empty DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = SimConfig(
            scene=args.scene,
            size=tuple(args.size),
            seed=args.seed,
            frames=args.frames,
            fps=args.fps,
            render=RenderOptions(
                fov_mask=args.fov_mask, blur_sigma_px=args.blur, noise_sigma=args.noise
            ),
        )
        out = write_simcol(
            args.out,
            config,
            flow_stride=args.flow_stride,
            name=args.name,
            force=args.force,
            progress=not args.quiet,
        )
    except (SimConfigError, SimcolOutputError) as exc:
        raise UserError(str(exc)) from exc
    print(out)
    return 0
