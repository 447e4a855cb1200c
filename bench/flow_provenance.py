"""Record a checkpoint's flow provenance from the recipe when its FastFlowNet file is gone.

    python bench/flow_provenance.py SOURCE.pt TARGET.pt [--epoch 12 --epoch-source TEXT]

A pose checkpoint names the FastFlowNet file it was trained with (``flow_weights``) and, when
that file was at hand, copies what the file says about itself into ``flow_provenance``
(`remote_core.train.provenance.flow_provenance`). The shipped file was made before that record
existed, and its ``runs/flow_pre/flow_best.pt`` is not kept. This script writes the record from
what remains: the data and validation specs (with their seeds), input size, stride and training
settings of bench/train_shipped.sh's ``flow`` step (read from its ``--dry-run``, parsed by
`remote train-flow`'s own parser), and the end-point error of SOURCE's built-in FastFlowNet on
that step's validation specs against the simulator's exact flow, measured here (pixels at the
input size, as `remote train-flow` reports it). The epoch the weights are from is not in the
file; ``--epoch`` with ``--epoch-source`` (where that epoch is recorded) fills it, else it is
null with a note saying so. TARGET may be SOURCE: the file is replaced atomically, its float16
weights unchanged; the record's ``source`` names this script.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch

from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.train.flow_training import GroundTruthFlowPairs, end_point_error
from remote_core.train.provenance import sim_seeds
from remote_core.train.recipe import flow_networks
from remote_ros.cli import build_parser as remote_parser
from remote_ros.cli._sources import open_sources

RECIPE = Path(__file__).with_name("train_shipped.sh")


def recipe_flow_arguments() -> argparse.Namespace:
    """The ``remote train-flow`` arguments of the recipe's ``flow`` step."""
    printed = subprocess.run(
        ["bash", str(RECIPE), "--dry-run", "flow"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    argv = shlex.split(printed)
    if argv[:2] != ["remote", "train-flow"]:
        raise SystemExit(f"{RECIPE}: its flow step is not `remote train-flow`: {printed[:80]}")
    return remote_parser().parse_args(argv[1:])


def measured_record(
    checkpoint: str,
    recipe: argparse.Namespace,
    epoch: int | None = None,
    epoch_source: str = "not recorded: the weights file's history is lost",
) -> dict[str, Any]:
    """The ``flow_provenance`` record: the recipe step's specs and settings, the EPE of
    ``checkpoint``'s built-in FastFlowNet on the step's validation specs, and ``epoch`` (None:
    unknown) with where it is recorded."""
    model, metadata = load_checkpoint(checkpoint)
    nets = flow_networks(model)
    if not nets:
        raise SystemExit(f"{checkpoint}: has no built-in FastFlowNet")
    size = tuple(recipe.input_size)
    crop = tuple(recipe.crop) if recipe.crop else None
    val_set = GroundTruthFlowPairs(
        open_sources(recipe.val, recipe.format), recipe.frame_stride, size, crop
    )
    epe = end_point_error(nets[0], val_set, recipe.batch_size)
    return {
        "path": metadata.get("flow_weights"),
        "source": "bench/flow_provenance.py: the file is not kept; data and settings of "
        "bench/train_shipped.sh's flow step, EPE measured on this checkpoint's own FastFlowNet",
        "mode": recipe.mode,
        "data": list(recipe.data),
        "data_seeds": sim_seeds(recipe.data),
        "val": list(recipe.val),
        "val_seeds": sim_seeds(recipe.val),
        "init": recipe.init,
        "input_size": list(size),
        "frame_stride": recipe.frame_stride,
        "epoch": epoch,
        "epoch_source": epoch_source,
        "val_epe_px": round(float(epe), 4),
        "val_pairs": len(val_set),
        "flow_train_config": {
            "epochs": recipe.epochs,
            "steps_per_epoch": recipe.steps_per_epoch,
            "batch_size": recipe.batch_size,
            "lr": recipe.lr,
            "lr_decay": recipe.lr_decay,
            "time_limit_min": recipe.time_limit,
            "seed": recipe.seed,
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="the pose checkpoint whose flow network is measured")
    parser.add_argument("target", help="the checkpoint to write (may be SOURCE)")
    parser.add_argument("--epoch", type=int, help="the epoch the flow weights are from")
    parser.add_argument("--epoch-source", help="with --epoch: where that epoch is recorded")
    args = parser.parse_args(argv)
    if (args.epoch is None) != (args.epoch_source is None):
        parser.error("--epoch and --epoch-source go together")
    torch.set_num_threads(1)
    extra = {} if args.epoch is None else {"epoch": args.epoch, "epoch_source": args.epoch_source}
    record = measured_record(args.source, recipe_flow_arguments(), **extra)
    model, metadata = load_checkpoint(args.source)
    save_checkpoint(args.target, model, {**metadata, "flow_provenance": record}, half=True)
    print(
        f"{args.target}: flow_provenance from {RECIPE.name}'s flow step; EPE "
        f"{record['val_epe_px']:.3f} px on {record['val_pairs']} held-out pairs "
        f"(seeds {record['val_seeds']})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
