"""`remote finetune`: one labelled recording -> a checkpoint for that rig, in the labels' frame.

    remote finetune bags/my_labelled --out runs/my_rig.pt --time-limit 10
    remote evaluate bags/other --checkpoint runs/my_rig.pt --out runs/eval_other

Three steps inside one wall-clock budget (``--time-limit`` minutes, default 10):

1. calibrate: X = T_tool_cam by hand-eye (AX = XB, ``remote_core.handeye``) from the labels
   (the recording's poses, T_world_tool) and the base checkpoint's network's own relative
   motions on the recording (``remote_core.calibrate.HAND_EYE_TRACKER_OPTIONS``; ``--calibration
   FILE`` from `remote calibrate` skips this). When the motion
   determines X only roughly (a hand-held scope that barely turns), it takes the rough X and
   says how well it is known; when the solver cannot solve at all, it says why and goes on
   with X = identity: the network then learns the labels' frame directly, as the REMOTE
   authors train.
2. fine-tune the base checkpoint (default the shipped one) on camera poses T_world_tool @ X of
   the recording's first 80 %, validating on the last 20 % (``--val-fraction``) every epoch by
   tracking it, and keeping the epoch with the lowest validation ATE (the base's own weights
   when no epoch beats them). It keeps the base's keyframe rule (``--keyframe-motion-px``,
   ``--keyframe-max-span`` override it; 0 px: the fixed stride): the training pairs are
   sampled at the rule's spacings and the validation tracks by the rule, as the node will.
   Defaults for a tiny real dataset on a 2-core CPU: Adam at lr 1e-4, batches of 8, short
   epochs (10 steps) so the time limit is met to within one epoch, colour jitter 0.1 and
   mirroring, the flow network and the early extractor stages frozen.
3. write ``--out`` with ``camera_to_tool`` (X, 4x4), ``motion_prior`` (fitted on the training
   part), the keyframe rule, and ``finetune`` (base checkpoint and its SHA-256, the
   recording, X's calibration and residuals, the time limit, epochs, validation figures
   against both priors).

At the end it prints the validation tail's ATE / RTE / ROT as ratios to "no motion" and to
"constant velocity" (the training part's mean relative motion at every pair).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from remote_ros.cli import UserError, add_keyframe_arguments, keyframe_overrides
from remote_ros.cli._sources import open_sources

if TYPE_CHECKING:
    from remote_core.models.remote import PoseNet

DEFAULT_TIME_LIMIT_MIN = 10.0
RAW_NETWORK = {"fusion": False}
"""Validation scores the network's own chain, not the chain fused with a motion prior (the
tracker's default), so that epochs are chosen by what the network learnt."""
FINAL_RESERVE = 3.0
"""Validation passes kept back from the training budget: the final scoring and writing."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `finetune` subcommand."""
    parser = subparsers.add_parser(
        "finetune",
        help="calibrate X and fine-tune a checkpoint on one labelled recording",
        description="Estimate X = T_tool_cam by hand-eye from one labelled recording, fine-tune "
        "the base checkpoint on its camera poses (T_world_tool @ X) within --time-limit "
        "minutes, validating on its last part, and write a checkpoint with camera_to_tool, "
        "motion_prior and full provenance, so `remote evaluate --checkpoint` scores in the "
        "labels' frame. Prints the validation ratios to no motion and constant velocity.",
    )
    add_arguments(parser)


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def _fraction(text: str) -> float:
    value = _positive(float)(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"must be below 1, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `remote finetune` arguments (also used by the fast test)."""
    parser.add_argument(
        "labelled",
        metavar="LABELLED",
        help="the labelled recording: a bag, a dataset folder (--format) or a sim: spec",
    )
    parser.add_argument("--out", required=True, metavar="FILE", help="checkpoint to write")
    parser.add_argument(
        "--time-limit",
        type=_positive(float),
        default=DEFAULT_TIME_LIMIT_MIN,
        metavar="MIN",
        help=f"wall-clock budget in minutes for all three steps ({DEFAULT_TIME_LIMIT_MIN:g})",
    )
    parser.add_argument(
        "--checkpoint", metavar="BASE", help="checkpoint to start from (default: the shipped one)"
    )
    parser.add_argument(
        "--calibration", metavar="FILE", help="X from `remote calibrate` (skips the hand-eye)"
    )
    parser.add_argument("--format", default="simcol", help="reader for a dataset folder")
    parser.add_argument(
        "--val-fraction",
        type=_fraction,
        default=0.2,
        metavar="F",
        help="last fraction of the recording held out for validation (0.2)",
    )
    parser.add_argument("--lr", type=_positive(float), default=1e-4, help="Adam lr (1e-4)")
    parser.add_argument("--batch-size", type=_positive(int), default=8, help="pairs (8)")
    parser.add_argument(
        "--steps-per-epoch", type=_positive(int), default=10, help="steps between validations"
    )
    add_keyframe_arguments(parser)
    parser.add_argument("--threads", type=_positive(int), metavar="N", help="torch CPU threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--work", metavar="DIR", help="folder for the run's log and curves (default OUT.run)"
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)


def _say(text: str) -> None:
    print(f"remote finetune: {text}", file=sys.stderr, flush=True)


def _camera_to_tool(args: argparse.Namespace, tracker: Any, seq: Any, base: Path) -> tuple:
    """(X, the calibration record for the metadata) from --calibration or the hand-eye."""
    import numpy as np

    from remote_core.data.tool_frame import sequence_camera_to_tool
    from remote_core.handeye import HandEyeError, load_calibration
    from remote_core.handeye.solve import MAX_ROTATION_STD_DEG
    from remote_core.train.finetune import calibrate_camera_to_tool, calibration_record

    if args.calibration:
        try:
            calibration = load_calibration(args.calibration)
        except (OSError, ValueError) as exc:
            raise UserError(str(exc)) from exc
        source = f"file:{args.calibration}"
        return calibration.camera_to_tool, calibration_record(calibration, source)
    own = sequence_camera_to_tool(seq)
    if own is not None:
        _say(f"camera_to_tool from {args.labelled}'s metadata (no hand-eye)")
        return own, calibration_record(None, f"bag metadata:{args.labelled}") | {
            "camera_to_tool": own.tolist()
        }
    try:
        calibration = calibrate_camera_to_tool(tracker, seq, f"tracker:{base}")
    except HandEyeError as exc:
        _say(f"warning: {exc}; going on with X = identity (the labels' frame is learnt)")
        return np.eye(4), calibration_record(None, f"identity: hand-eye refused: {exc}")
    _say(calibration.describe())
    if calibration.rotation_std_deg > MAX_ROTATION_STD_DEG:
        _say(
            f"warning: X's rotation is known only to {calibration.rotation_std_deg:.1f} deg "
            f"(1-sigma; `remote calibrate` refuses above {MAX_ROTATION_STD_DEG:g}): record "
            "motion that turns the scope for a better X, or give --calibration"
        )
    record = calibration_record(calibration, calibration.source)
    return calibration.camera_to_tool, record


def run(args: argparse.Namespace) -> int:
    """Calibrate, fine-tune within the time limit, write the checkpoint, print the ratios."""
    started = time.monotonic()
    deadline = started + args.time_limit * 60.0
    import numpy as np
    import torch

    from remote_core.calibrate import HAND_EYE_TRACKER_OPTIONS
    from remote_core.evaluate import track_sequence
    from remote_core.frames import parse_crop
    from remote_core.keyframes import KeyframeRule, describe_rule
    from remote_core.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from remote_core.motion_prior import MotionPriorError, fit_sequences_prior
    from remote_core.tracker_options import TrackerOptions
    from remote_core.train.augment import ColorJitter
    from remote_core.train.finetune import (
        finetune_provenance,
        freeze_for_finetune,
        prior_comparison,
        split_recording,
    )
    from remote_core.train.intrinsics import training_intrinsics
    from remote_core.train.loop import TrainConfig, Trainer, git_provenance, training_provenance
    from remote_core.train.pairs import PairDataset
    from remote_core.train.provenance import file_sha256
    from remote_ros.cli.evaluate import _checkpoint_path

    code = git_provenance()
    out = Path(args.out)
    if not out.parent.is_dir():
        raise UserError(f"{out}: the output's folder {out.parent} does not exist")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    base = _checkpoint_path(args.checkpoint)
    try:
        model, base_metadata = load_checkpoint(base)
        options = TrackerOptions.resolve(
            base_metadata, HAND_EYE_TRACKER_OPTIONS, model=model, checkpoint=str(base)
        )
        ruled = TrackerOptions.resolve(
            base_metadata, keyframe_overrides(args), model=model, checkpoint=str(base)
        )
    except (CheckpointError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    rule = KeyframeRule(ruled.frame_stride, ruled.keyframe_motion_px, ruled.keyframe_max_span)
    sequences = open_sources([args.labelled], args.format)
    if len(sequences) != 1:
        raise UserError(f"{args.labelled}: holds {len(sequences)} sequences; give one recording")
    seq = sequences[0]
    stride = options.frame_stride
    X, calibration = _camera_to_tool(args, options.build(model), seq, base)
    # Each part needs a pair at the rule's latest keyframe: the tracker may wait that long.
    pair_span = rule.max_span if rule.adaptive else stride
    try:
        train_part, val_part = split_recording(seq, X, args.val_fraction, pair_span)
        prior = fit_sequences_prior([train_part], stride, source=f"{args.labelled} (training)")
    except (ValueError, MotionPriorError) as exc:
        hint = (
            f" ({describe_rule(rule)}: lower --keyframe-max-span, or --keyframe-motion-px 0 "
            "for the fixed stride)"
            if rule.adaptive
            else ""
        )
        raise UserError(f"{exc}{hint}") from exc
    tracking = {
        "frame_stride": stride,
        "crop": base_metadata.get("crop"),
        "keyframe_motion_px": rule.motion_px,
        "keyframe_max_span": rule.max_span,
    }

    def validate(net: torch.nn.Module) -> dict[str, Any]:
        net.eval()
        pose_net = cast("PoseNet", net)
        tracker = TrackerOptions.resolve(tracking, RAW_NETWORK, model=pose_net).build(pose_net)
        trajectory = track_sequence(tracker, val_part)
        return prior_comparison(trajectory, prior)

    clock = time.monotonic()
    before = validate(model)
    val_seconds = time.monotonic() - clock
    _say(
        f"{len(train_part)} training and {len(val_part)} validation frames, "
        f"{describe_rule(rule)}; base validation " + _ratios_text(before)
    )
    frozen = freeze_for_finetune(model)
    crop = parse_crop(base_metadata.get("crop"))
    base_config = base_metadata.get("train_config") or {}
    budget = deadline - time.monotonic() - FINAL_RESERVE * val_seconds
    if budget <= val_seconds:
        raise UserError(
            f"--time-limit {args.time_limit:g} min is used up by calibration and validation "
            f"({time.monotonic() - started:.0f} s so far); give more time"
        )
    try:
        config = TrainConfig(
            epochs=100_000,
            batch_size=args.batch_size,
            lr=args.lr,
            loss_init_s_t=float(base_config.get("loss_init_s_t", -6.91)),
            loss_init_s_q=float(base_config.get("loss_init_s_q", -3.0)),
            frame_stride=stride,
            keyframe_motion_px=rule.motion_px,
            keyframe_max_span=rule.max_span,
            seed=args.seed,
            steps_per_epoch=args.steps_per_epoch,
            best_metric="ATE",
            time_limit_s=budget,
            progress=not args.no_progress,
        )
        train_set = PairDataset(
            [train_part],
            frame_stride=stride,
            spans=rule.training_spans(),
            input_size=model.config.input_size,
            crop=crop,
            jitter=ColorJitter(0.1, 0.1, 0.1, 0.1),
            seed=args.seed,
            cache_frames=True,
            mirror=True,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    metadata = {
        "data": [args.labelled],
        "val": [f"{args.labelled} (last {args.val_fraction:.0%})"],
        "data_format": args.format,
        "crop": base_metadata.get("crop"),
        "jitter": 0.1,
        "mirror": True,
        "init": str(base),
        "init_provenance": training_provenance(base_metadata),
        "flow_weights": base_metadata.get("flow_weights"),
        "flow_provenance": base_metadata.get("flow_provenance"),
        "flow_net_frozen": True,
        "intrinsics": training_intrinsics([train_part], crop),
        "camera_to_tool": np.asarray(X, dtype=np.float64).tolist(),
        "motion_prior": prior.to_metadata(),
    }
    work = Path(args.work) if args.work else out.with_suffix(".run")
    trainer = Trainer(
        model,
        train_set,
        [val_part],
        config,
        work,
        metadata=metadata,
        frozen=frozen,
        code_provenance=code,
        validation_options=RAW_NETWORK,
    )
    try:
        result = trainer.fit()
    except (ValueError, FloatingPointError) as exc:
        raise UserError(str(exc)) from exc
    base_ate = before["model"]["ATE_m"]
    improved = result.best_value is not None and result.best_value < base_ate
    if improved:
        model, saved = load_checkpoint(work / "best.pt")
    else:
        model, _ = load_checkpoint(base)
        _, saved = load_checkpoint(work / "last.pt")
        _say("no epoch beat the base checkpoint on validation ATE: its weights are kept")
    after = validate(model)
    saved = {key: value for key, value in saved.items() if key != "resume"}
    saved["finetune"] = finetune_provenance(
        base_checkpoint=str(base),
        base_sha256=file_sha256(base),
        recording=args.labelled,
        recording_frames=len(seq),
        calibration=calibration,
        time_limit_min=args.time_limit,
        wall_time_s=round(time.monotonic() - started, 1),
        epochs_completed=result.epochs_completed,
        best_epoch=result.best_epoch if improved else 0,
        train_frames=len(train_part),
        val_frames=len(val_part),
        val_fraction=args.val_fraction,
        validation={"before": before, "after": after},
        settings={
            "lr": args.lr,
            "batch_size": args.batch_size,
            "steps_per_epoch": args.steps_per_epoch,
            "keyframe_rule": describe_rule(rule),
            "training_spans": list(rule.training_spans()),
            "frozen": [type(module).__name__ for module in frozen],
        },
    )
    save_checkpoint(out, model, saved)
    for spent in ("best.pt", "last.pt"):  # OUT holds the weights kept; logs and curves stay
        (work / spent).unlink(missing_ok=True)
    _say(f"{result.epochs_completed} epochs in {result.wall_time_s:.0f} s; wrote {out}")
    print(f"validation (last {args.val_fraction:.0%} of {args.labelled}): {_ratios_text(after)}")
    return 0


def _ratios_text(comparison: dict[str, Any]) -> str:
    """ATE / RTE / ROT of the model and its ratios to both priors, one line."""
    model = comparison["model"]
    ratios = comparison["ratios"]
    parts = [
        f"ATE {model['ATE_m'] * 1000:.3f} mm, RTE {model['RTE_m'] * 1000:.3f} mm, "
        f"ROT {model['ROT_deg']:.3f} deg"
    ]
    for name in ("no_motion", "constant_velocity"):
        r = ratios[name]
        parts.append(
            f"{r['ATE_m']:.2f} / {r['RTE_m']:.2f} / {r['ROT_deg']:.2f}x {name.replace('_', ' ')}"
        )
    return "; ".join(parts) + " (ATE / RTE / ROT)"
