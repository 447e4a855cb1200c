"""Warm-start a new architecture from an older checkpoint: every tensor whose name and shape
match is copied, the rest keeps its fresh initialisation.

    python bench/warm_start.py remote_ros/data/remote_sim.pt runs/ship/init.pt \
        --config remote --input-size 128 128

Used for the shipped checkpoint (docs/results.md): the previous shipped model (64 x 64, MUD
read as "plane" attention) seeds F_S, F_J's convolutions, the pose decoder and FastFlowNet of
the `remote` config with the authors' MCA attention at a new input size (every layer is
size-independent). The output is a `remote_core.models.checkpoint` file for
`remote train --init`; its metadata lists what was copied and what was not.
"""

from __future__ import annotations

import argparse

import torch

from remote_core.models import build_model
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.models.config import resolve_config


def build_parser() -> argparse.ArgumentParser:
    """This script's command line (bench/train_shipped.sh --dry-run is checked against it)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="checkpoint to take the weights from")
    parser.add_argument("target", help="where to write the warm-started checkpoint")
    parser.add_argument("--config", default="remote", help="architecture of the new model")
    parser.add_argument("--input-size", nargs=2, type=int, metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0, help="seed of the fresh parameters")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    old, old_metadata = load_checkpoint(args.source)
    config = resolve_config(args.config)
    if args.input_size:
        config = config.replace(input_size=tuple(args.input_size))
    torch.manual_seed(args.seed)
    model = build_model(config)
    state = model.state_dict()
    copied, skipped = [], []
    for key, tensor in old.state_dict().items():
        if key in state and state[key].shape == tensor.shape:
            state[key] = tensor.clone()
            copied.append(key)
    skipped = sorted(set(state) - set(copied))
    model.load_state_dict(state)
    metadata = {
        "warm_start": {
            "source": str(args.source),
            "source_config": old.config.name,
            "source_attention": old.config.attention,
            "source_input_size": list(old.config.input_size),
            "source_epochs": old_metadata.get("epochs_completed"),
            "copied_tensors": len(copied),
            "fresh_tensors": skipped,
        },
        "flow_weights": old_metadata.get("flow_weights"),
    }
    save_checkpoint(args.target, model, metadata)
    print(
        f"wrote {args.target}: {len(copied)} tensors copied from {args.source}, "
        f"{len(skipped)} fresh ({', '.join(skipped[:4])}{' ...' if len(skipped) > 4 else ''})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
