"""`remote adapt`: label-free adaptation of a checkpoint to a user's own video.

The paper's own step, as one command on a bag: the checkpoint's FastFlowNet is fine-tuned on
Dual TV-L1 flow of the target video (pseudo-labels computed on the frames as the network sees
them, with the checkpoint's crop, stride and input size; cached on disk), with the multi-scale
robust loss of paper Eq. 1, and the adapted flow weights are written into a copy of the pose
checkpoint. No poses are needed: any bag, dataset folder or sim spec with frames will do.

    remote adapt bags/my_video --checkpoint remote_ros/data/remote_sim.pt \
        --out runs/adapt/adapted.pt --time-limit 20

The video is split in time: the last ``--holdout`` fraction (default 20 %) of each sequence is
held out, its pairs never trained on, and the end-point error against TV-L1 on those held-out
pairs is measured before training and after every epoch. The epoch with the lowest held-out
EPE is kept; when no epoch beats the checkpoint as it came, its flow network is kept unchanged.
The rest of the network is unchanged; the new checkpoint's metadata records the source
checkpoint, the data, the split, the flow training settings, the per-epoch held-out EPE, the
epoch kept, ``flow_weights`` (this file), ``flow_net_frozen`` False (the flow network moved
after the pose network was trained) and ``flow_provenance`` (mode "adapt", with the record it
started from under "from").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from remote_ros.cli import UserError
from remote_ros.cli._sources import open_sources


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `adapt` subcommand."""
    p = subparsers.add_parser(
        "adapt",
        help="adapt a checkpoint's flow network to your video (TV-L1 labels, no poses)",
        description="Fine-tune the checkpoint's FastFlowNet on Dual TV-L1 flow of the given "
        "video(s) and write the adapted checkpoint (the paper's target-domain flow step).",
    )
    p.add_argument(
        "data",
        nargs="+",
        metavar="DATA",
        help="bags, dataset folders or sim:... specs with the target video",
    )
    p.add_argument("--checkpoint", help="pose checkpoint to adapt (default: the shipped one)")
    p.add_argument("--out", required=True, metavar="FILE", help="adapted checkpoint to write")
    p.add_argument("--format", default="simcol", help="reader for dataset folders")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--steps-per-epoch", type=int, default=50)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=5e-5, help="Adam learning rate (5e-5)")
    p.add_argument(
        "--holdout",
        type=float,
        default=0.2,
        metavar="FRACTION",
        help="last fraction of each sequence held out for the EPE that picks the epoch (0.2)",
    )
    p.add_argument("--time-limit", type=float, metavar="MINUTES")
    p.add_argument("--cache", default="runs/tvl1_cache", help="TV-L1 pseudo-label cache folder")
    p.add_argument("--threads", type=int, metavar="N", help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Label, fine-tune, write the adapted checkpoint; report EPE before and after."""
    from dataclasses import asdict

    import torch
    from torch.utils.data import Subset

    from remote_core.flow import TVL1Estimator
    from remote_core.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from remote_core.models.fastflownet import load_fastflownet_weights
    from remote_core.tracker_options import TrackerOptions
    from remote_core.train.flow_cache import FlowCache
    from remote_core.train.flow_training import (
        FlowTrainConfig,
        PseudoLabelFlowPairs,
        end_point_error,
        held_out_split,
        train_flow,
    )
    from remote_core.train.recipe import flow_networks
    from remote_ros.cli.evaluate import _checkpoint_path

    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    checkpoint = _checkpoint_path(args.checkpoint)
    try:
        model, metadata = load_checkpoint(checkpoint)
    except CheckpointError as exc:
        raise UserError(str(exc)) from exc
    nets = flow_networks(model)
    if len(nets) != 1:
        raise UserError(
            f"{checkpoint}: config {model.config.name!r} has no built-in FastFlowNet to adapt"
        )
    net = nets[0]
    try:
        options = TrackerOptions.resolve(metadata, {}, model=model, checkpoint=str(checkpoint))
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    size = options.input_size
    assert size is not None  # resolved with the model, whose config gives it
    sequences = open_sources(args.data, args.format)
    estimator = TVL1Estimator()
    teacher = FlowCache(args.cache, estimator, asdict(estimator.params), name="tvl1")
    try:
        pairs = PseudoLabelFlowPairs(sequences, teacher, options.frame_stride, size, options.crop)
        train_indices, held_out_indices = held_out_split(pairs, args.holdout)
        config = FlowTrainConfig(
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            steps_per_epoch=args.steps_per_epoch,
            time_limit_s=args.time_limit * 60 if args.time_limit else None,
            progress=not args.no_progress,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    held_out = Subset(pairs, held_out_indices)
    print(
        f"remote adapt: {len(train_indices)} training and {len(held_out_indices)} held-out pairs "
        f"(last {args.holdout:.0%} of each sequence) from {len(sequences)} sequence(s) at "
        f"{size[0]}x{size[1]} ({options.describe()})",
        file=sys.stderr,
    )
    before = end_point_error(net, held_out, args.batch_size)
    start_state = {key: value.clone() for key, value in net.state_dict().items()}
    with tempfile.TemporaryDirectory(prefix="remote_adapt_") as work:
        result = train_flow(
            net,
            Subset(pairs, train_indices),
            config,
            work,
            val_dataset=held_out,
            metadata={"mode": "adapt", "data": list(args.data)},
        )
        improved = result.best_epe_px is not None and result.best_epe_px < before
        best_path = Path(work) / "flow_best.pt"
        if improved:
            report = load_fastflownet_weights(net, best_path).summary()
        else:
            net.load_state_dict(start_state)
            report = "no epoch beat the checkpoint's own flow network; kept it unchanged"
    after = end_point_error(net, held_out, args.batch_size)
    kept_epoch = result.best_epoch if improved else 0
    history = [round(float(row["val_epe_px"]), 4) for row in result.history]
    metadata = dict(metadata)
    metadata.pop("resume", None)
    metadata["adapted"] = {
        "from": str(checkpoint),
        "data": list(args.data),
        "holdout_fraction": args.holdout,
        "train_pairs": len(train_indices),
        "held_out_pairs": len(held_out_indices),
        "flow_train_config": asdict(config),
        "epochs_completed": result.epochs_completed,
        "best_epoch": kept_epoch,
        "held_out_epe_px_by_epoch": history,
        "wall_time_s": round(result.wall_time_s, 1),
        "held_out_epe_vs_tvl1_px_before": round(before, 4),
        "held_out_epe_vs_tvl1_px_after": round(after, 4),
    }
    previous = metadata.get("flow_provenance") or {"path": metadata.get("flow_weights")}
    metadata["flow_provenance"] = {
        "mode": "adapt",
        "path": str(args.out),
        "data": list(args.data),
        "val": f"held out: the last {args.holdout:.0%} of each DATA sequence (TV-L1 labels)",
        "epoch": kept_epoch,
        "val_epe_px": round(after, 4),
        "from": previous,
    }
    metadata["flow_weights"] = str(args.out)
    metadata["flow_net_frozen"] = False
    save_checkpoint(args.out, model, metadata)
    print(f"remote adapt: {report}", file=sys.stderr)
    print(
        f"remote adapt: held-out EPE against TV-L1 on {len(held_out_indices)} pairs "
        f"{before:.3f} -> {after:.3f} px (epoch {kept_epoch} of {result.epochs_completed} kept, "
        f"{result.wall_time_s:.0f} s); wrote {args.out}"
    )
    return 0
