"""`remote train`: train a pose network (REMOTE, a variant or a baseline) on bags or folders.

Defaults are the paper's recipe (Adam, lr 1e-3 x0.98 per epoch, global batch 32, k = 4, 500
epochs). Multi-process: the same command under ``torchrun --nproc_per_node N --no-python remote
train ...`` (gloo on CPU, NCCL on GPU; the batch size stays global). See docs/training.md.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from remote_ros.cli import UserError, add_frame_stride_argument, add_keyframe_arguments
from remote_ros.cli._sources import (
    add_tf_label_arguments,
    camera_to_tool_from_args,
    open_sources,
    tf_labels_from_args,
)

if TYPE_CHECKING:
    from remote_core.frames import CropSpec

_LOOP_OPTIONS = (
    "epochs",
    "batch_size",
    "lr",
    "lr_decay",
    "adam_eps",
    "loss_init_s_t",
    "loss_init_s_q",
    "frame_stride",
    "keyframe_motion_px",
    "keyframe_max_span",
    "seed",
    "workers",
    "steps_per_epoch",
    "val_every",
    "best_metric",
    "bf16",
    "sync_batchnorm",
    "freeze_batchnorm",
    "grad_clip",
    "time_limit_s",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` subcommand."""
    p = subparsers.add_parser(
        "train",
        help="train a pose network on bags, dataset folders or simulated sequences",
        description="Train REMOTE (or a variant/baseline) with the paper's recipe. DATA are "
        "bag directories from `remote convert`, dataset folders (SimCol layout by default, "
        "see --format) or sim:SEED:FRAMES[:SCENE[:WxH]] simulator specs. Writes last.pt, "
        "best.pt, log.csv and curves_*.png into --out. Unset loop options take the paper's "
        "defaults, or the checkpoint's values with --resume.",
    )
    p.add_argument("--data", nargs="+", required=True, metavar="DATA", help="training data")
    p.add_argument(
        "--val",
        nargs="+",
        default=[],
        metavar="DATA",
        help="validation data (the paper's metrics each --val-every epochs)",
    )
    p.add_argument(
        "--format",
        default="simcol",
        help="reader for dataset folders (simcol, endoslam, nepose, tum; default simcol)",
    )
    p.add_argument(
        "--config",
        help="named config (see `remote model info --list`) or a YAML file (default remote)",
    )
    p.add_argument(
        "--input-size",
        nargs=2,
        type=int,
        metavar=("H", "W"),
        help="override the config's input size (pixels, multiples of 8)",
    )
    p.add_argument(
        "--crop",
        nargs="+",
        metavar="CROP",
        help="crop of each native frame before resizing: 'center' (the centred square of "
        "side min(H, W) of each frame), X Y W H (pixels) or 'none'; stored in the checkpoint, "
        "so tracking uses it too",
    )
    p.add_argument("--out", default="runs/train", help="run directory (default runs/train)")
    p.add_argument("--resume", metavar="CKPT", help="continue from a last.pt")
    p.add_argument(
        "--init",
        metavar="CKPT",
        help="start from this checkpoint's architecture and weights (e.g. the shipped one, "
        "to fine-tune on your data) with a fresh optimiser and schedule",
    )
    p.add_argument("--epochs", type=int, help="total epochs (default 500)")
    p.add_argument("--batch-size", type=int, help="global batch size (default 32)")
    p.add_argument("--lr", type=float, help="Adam learning rate (default 1e-3)")
    p.add_argument("--lr-decay", type=float, help="lr factor per epoch (default 0.98)")
    p.add_argument("--adam-eps", type=float, help="Adam's epsilon (default 1e-8, PyTorch's)")
    p.add_argument(
        "--loss-init",
        nargs=2,
        type=float,
        metavar=("S_T", "S_Q"),
        help="initial log-variances of the geometric loss (default 0 -3, the "
        "paper's; translations are in metres, so -6.91 -3 is the paper's 0 in mm)",
    )
    add_frame_stride_argument(p, None, "default 4")
    add_keyframe_arguments(p)
    p.add_argument("--seed", type=int, help="seed of init, shuffling, augmentation (default 0)")
    p.add_argument("--workers", type=int, help="DataLoader worker processes (default 0)")
    p.add_argument("--steps-per-epoch", type=int, help="cap on batches per epoch")
    p.add_argument("--val-every", type=int, help="validate every N epochs (default 1)")
    p.add_argument(
        "--best-metric",
        choices=("ATE", "RTE", "ROT", "loss"),
        help="validation figure that picks best.pt (default ATE)",
    )
    p.add_argument(
        "--jitter",
        type=float,
        default=0.1,
        help="colour jitter strength for brightness/contrast/saturation/hue "
        "(default 0.1; 0 turns augmentation off)",
    )
    p.add_argument(
        "--mirror",
        action="store_true",
        help="also mirror pairs left-right / up-down, targets mirrored to match (docs/training.md)",
    )
    p.add_argument(
        "--bf16",
        action="store_true",
        default=None,
        help="bfloat16 autocast (CPU with AMX/AVX512-BF16, or GPU)",
    )
    p.add_argument(
        "--sync-batchnorm", action="store_true", default=None, help="SyncBatchNorm under torchrun"
    )
    p.add_argument(
        "--freeze-batchnorm",
        action="store_true",
        default=None,
        help="BatchNorm in eval mode (running statistics fixed)",
    )
    p.add_argument("--grad-clip", type=float, help="clip the gradient norm to this value")
    p.add_argument(
        "--time-limit",
        type=float,
        dest="time_limit_min",
        metavar="MINUTES",
        help="stop after the epoch that crosses this wall time",
    )
    p.add_argument(
        "--flow-weights",
        metavar="FILE",
        help="FastFlowNet weights (from `remote train-flow` or upstream)",
    )
    p.add_argument(
        "--shared-weights",
        metavar="FILE",
        help="local ImageNet weights for F_S: MambaOut-Tiny (official or timm names) for "
        "'mambaout', a torchvision resnet18/34 state dict for the ResNet kinds; strict "
        "(mismatched keys are an error naming them); nothing is downloaded",
    )
    p.add_argument(
        "--train-flow-net",
        action="store_true",
        help="also train the built-in FastFlowNet (default: frozen, as the paper)",
    )
    p.add_argument(
        "--cache-frames",
        action="store_true",
        help="keep preprocessed frames in memory after their first decode",
    )
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="torch CPU threads per process (default: torch's choice; 1 is much "
        "faster on a CPU shared with other busy processes)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_tf_label_arguments(p)
    p.set_defaults(func=run)


def _loop_config(args: argparse.Namespace, saved: dict | None):
    from remote_core.train.loop import TrainConfig

    values = {f.name: getattr(TrainConfig(), f.name) for f in fields(TrainConfig)}
    if saved:
        # "stride": the name of frame_stride in checkpoints written before the rename.
        saved = {("frame_stride" if k == "stride" else k): v for k, v in saved.items()}
        values.update({k: v for k, v in saved.items() if k in values})
    if args.time_limit_min is not None:
        args.time_limit_s = args.time_limit_min * 60.0
    else:
        args.time_limit_s = None
    if args.loss_init is not None:
        args.loss_init_s_t, args.loss_init_s_q = args.loss_init
    for name in _LOOP_OPTIONS:
        value = getattr(args, name, None)
        if value is not None:
            values[name] = value
    values["progress"] = not args.no_progress
    try:
        return TrainConfig(**values)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def _crop(words: list[str]) -> CropSpec | None:
    """``--crop`` as a crop: ``center``, ``none`` (whole frames) or four integers X Y W H."""
    from remote_core.frames import parse_crop_words

    try:
        return parse_crop_words(words)
    except ValueError as exc:
        raise UserError(f"--crop {' '.join(words)}: {exc}") from None


def _model(args: argparse.Namespace) -> tuple[Any, dict | None, dict | None]:
    """(model, metadata of the --resume checkpoint, metadata of the --init checkpoint)."""
    from remote_core.models import build_model
    from remote_core.models.checkpoint import CheckpointError, load_checkpoint
    from remote_core.models.config import ConfigError, resolve_config

    if args.resume and args.init:
        raise UserError("--resume continues a run and --init starts a new one: give one of them")
    if args.resume:
        try:
            model, metadata = load_checkpoint(args.resume)
        except CheckpointError as exc:
            raise UserError(str(exc)) from exc
        if "resume" not in metadata:
            raise UserError(f"{args.resume}: no training state in this checkpoint (use a last.pt)")
        return model, metadata, None
    if args.init:
        if args.config or args.input_size:
            raise UserError(
                "--init takes the architecture and input size from the checkpoint: "
                "drop --config / --input-size"
            )
        try:
            model, init_metadata = load_checkpoint(args.init)
        except CheckpointError as exc:
            raise UserError(str(exc)) from exc
        return model.train(), None, init_metadata
    try:
        config = resolve_config(args.config or "remote")
        if args.input_size:
            config = config.replace(input_size=tuple(args.input_size))
    except ConfigError as exc:
        raise UserError(str(exc)) from exc
    return build_model(config), None, None


def _flow_record(
    given: str | None, flow_weights: str | None, saved: dict | None, initial: dict | None
) -> dict | None:
    """The ``flow_provenance`` of this run: read from the ``--flow-weights`` file when given,
    else carried over from the resumed or --init checkpoint, else read from the inherited
    ``flow_weights`` path if that file is here; None when nothing says."""
    from remote_core.train.provenance import flow_provenance

    if given:
        return flow_provenance(given)
    carried = (saved or {}).get("flow_provenance") or (initial or {}).get("flow_provenance")
    if carried is not None:
        return carried
    if flow_weights and Path(flow_weights).is_file():
        return flow_provenance(flow_weights)
    return None


def run(args: argparse.Namespace) -> int:
    """Open the data, build or resume the model, train, report where the checkpoints are."""
    import torch

    from remote_core.data.tool_frame import camera_to_tool_to_list
    from remote_core.frames import parse_crop
    from remote_core.motion_prior import METADATA_KEY, fit_sequences_prior
    from remote_core.train.augment import ColorJitter
    from remote_core.train.distributed import init_distributed, shutdown_distributed
    from remote_core.train.intrinsics import training_intrinsics
    from remote_core.train.loop import (
        Trainer,
        git_provenance,
        seed_everything,
        training_provenance,
    )
    from remote_core.train.pairs import PairDataset
    from remote_core.train.recipe import (
        flow_networks,
        freeze_modules,
        load_flow_weights,
        load_shared_extractor_weights,
    )

    # Before the data are read or rendered (minutes), while the checkout is what was started.
    code_provenance = git_provenance()
    if args.threads is not None:
        if args.threads < 1:
            raise UserError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    try:
        ctx = init_distributed(args.device)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    try:
        seed_everything(args.seed if args.seed is not None else 0)
        model, saved, initial = _model(args)
        config = _loop_config(args, (saved or {}).get("train_config"))
        seed_everything(config.seed)
        notes = []
        try:
            if args.flow_weights:
                notes.append(load_flow_weights(model, args.flow_weights))
            if args.shared_weights:
                notes.append(load_shared_extractor_weights(model, args.shared_weights))
        except ValueError as exc:
            raise UserError(str(exc)) from exc
        if (
            model.shared_extractor is not None
            and not args.shared_weights
            and saved is None
            and initial is None
        ):
            notes.append(
                f"warning: the shared extractor F_S ({model.config.shared_extractor}) starts "
                "from scratch (no --shared-weights); the paper's F_S is ImageNet-pretrained "
                "and its 'Res' ablation shows that this matters: pass --shared-weights FILE "
                "(a local mambaout_tiny.pth, or a torchvision resnet18/34 .pth for the ResNet "
                "F_S kinds)"
            )
        frozen = [] if args.train_flow_net else flow_networks(model)
        frozen_count = freeze_modules(frozen)
        flow_weights = (
            args.flow_weights
            or (saved or {}).get("flow_weights")
            or (initial or {}).get("flow_weights")
        )
        try:
            flow_record = _flow_record(args.flow_weights, flow_weights, saved, initial)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
        if frozen and not flow_weights:
            notes.append(
                "warning: the built-in FastFlowNet is frozen at its random initialisation "
                "(no --flow-weights): the optical-flow modality sees no real flow; pass "
                "--flow-weights FILE (from `remote train-flow` or upstream) or --train-flow-net"
            )
        crop = _crop(args.crop) if args.crop else parse_crop((saved or {}).get("crop"))
        jitter = ColorJitter(*(4 * [args.jitter])) if args.jitter > 0 else None
        tf_labels = tf_labels_from_args(args)
        camera_to_tool = camera_to_tool_from_args(args)
        tool_x = None if tf_labels is not None else camera_to_tool
        train_sequences = open_sources(args.data, args.format, tf_labels, tool_x)
        val_sequences = open_sources(args.val, args.format, tf_labels, tool_x) if args.val else []
        try:
            train_set = PairDataset(
                train_sequences,
                frame_stride=config.frame_stride,
                spans=config.keyframe_rule().training_spans(),
                input_size=model.config.input_size,
                crop=crop,
                jitter=jitter,
                seed=config.seed,
                cache_frames=args.cache_frames,
                mirror=args.mirror,
            )
        except ValueError as exc:
            raise UserError(str(exc)) from exc
        metadata = {
            "data": list(args.data),
            "val": list(args.val),
            "data_format": args.format,
            "crop": crop if crop is None or isinstance(crop, str) else list(crop),
            "jitter": args.jitter,
            "mirror": args.mirror,
            "init": args.init or (saved or {}).get("init"),
            "init_provenance": (
                training_provenance(initial)
                if initial is not None
                else (saved or {}).get("init_provenance")
            ),
            "flow_weights": flow_weights,
            "flow_provenance": flow_record,
            "shared_weights": args.shared_weights or (saved or {}).get("shared_weights"),
            "flow_net_frozen": bool(frozen),
            "intrinsics": training_intrinsics(train_sequences, crop),
            METADATA_KEY: fit_sequences_prior(
                train_sequences, config.frame_stride, source=" ".join(map(str, args.data))
            ).to_metadata(),
            # X = T_tool_cam the labels were mapped to the camera with (T_world_cam =
            # T_world_tool @ X); `remote evaluate` scores in that tool frame by default.
            "camera_to_tool": (
                None if camera_to_tool is None else camera_to_tool_to_list(camera_to_tool)
            ),
            "notes": [*(saved or {}).get("notes", []), *notes],
        }
        if ctx.is_main:
            for note in notes:
                print(f"remote train: {note}", file=sys.stderr)
            print(
                f"remote train: {model.config.name} at {model.config.input_size[0]}x"
                f"{model.config.input_size[1]}, {len(train_set)} training pairs from "
                f"{len(train_sequences)} sequence(s), {len(val_sequences)} validation "
                f"sequence(s), {ctx.world_size} process(es) on {ctx.device}"
                + (f", {frozen_count} flow parameters frozen" if frozen_count else ""),
                file=sys.stderr,
            )
        try:
            trainer = Trainer(
                model,
                train_set,
                val_sequences,
                config,
                args.out,
                ctx=ctx,
                metadata=metadata,
                resume_state=(saved or {}).get("resume"),
                frozen=frozen,
                code_provenance=code_provenance,
            )
            result = trainer.fit()
        except (ValueError, FloatingPointError) as exc:
            raise UserError(str(exc)) from exc
    finally:
        shutdown_distributed(ctx)
    if ctx.is_main:
        best = (
            f", best {config.best_metric} {result.best_value:.6g} at epoch {result.best_epoch}"
            if result.best_value is not None
            else ""
        )
        print(
            f"remote train: {result.epochs_completed} epochs in {result.wall_time_s:.1f} s"
            f"{best}; checkpoints in {args.out}",
            file=sys.stderr,
        )
    return 0
