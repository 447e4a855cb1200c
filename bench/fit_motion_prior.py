"""Store a training motion prior in a checkpoint trained before `remote train` stored one.

    python bench/fit_motion_prior.py SOURCE.pt TARGET.pt [--every 8]

Fits `remote_core.motion_prior.fit_sequences_prior` at the checkpoint's ``frame_stride`` on the
camera poses of its training data (metadata ``data``; ``sim:`` specs only: their poses follow
from the spec without rendering a frame), every ``--every``-th spec, and writes TARGET with
metadata ``motion_prior`` (its ``source`` names the specs used). Refuses to overwrite SOURCE.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.motion_prior import METADATA_KEY, fit_sequences_prior
from remote_core.sim.simulation import Simulation
from remote_core.train.sources import SIM_PREFIX, sim_config


class _Poses:
    """The poses of a simulator spec (all valid), without rendering."""

    def __init__(self, spec: str) -> None:
        self.poses = Simulation(sim_config(spec)).poses
        self.valid = [True] * len(self.poses)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source")
    parser.add_argument("target")
    parser.add_argument("--every", type=int, default=8, help="use every n-th training spec (8)")
    args = parser.parse_args(argv)
    if Path(args.target).resolve() == Path(args.source).resolve():
        parser.error("target must be a new file, not the source")
    model, metadata = load_checkpoint(args.source)
    specs = [s for s in metadata.get("data") or [] if s.startswith(SIM_PREFIX)][:: args.every]
    if not specs:
        parser.error(f"{args.source}: its metadata 'data' has no sim: specs")
    stride = int(metadata.get("frame_stride", 4))
    prior = fit_sequences_prior(
        [_Poses(spec) for spec in specs],
        stride,
        source=f"bench/fit_motion_prior.py --every {args.every}: " + " ".join(specs),
    )
    metadata[METADATA_KEY] = prior.to_metadata()
    save_checkpoint(args.target, model, metadata, half=True)
    print(f"{args.target}: motion_prior of {prior.pairs} pairs at k={stride} from {len(specs)} "
          f"specs; mean {prior.mean.tolist()}, std {prior.std.tolist()}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
