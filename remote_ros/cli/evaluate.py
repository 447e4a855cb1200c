"""`remote evaluate BAG`: run the offline tracker over a bag and report the paper's metrics.

The bag (from `remote convert`; dataset folders and ``sim:`` specs work too) is read without DDS,
its frames pushed through ``remote_core.tracker.Tracker`` (the node's tracker) from the
ground-truth pose of its first frame, and the scored frames evaluated with
``remote_core.metrics.evaluate_trajectory`` (the JSON of `remote metrics`). Writes into --out:
``metrics.json``, ``table.txt`` (paper layout, dataset's native unit; also the "no motion"
reference on the same frames: every scored frame at the initial pose), ``estimate.tum`` and
``ground_truth.tum``, ``trajectory_3d.png``, ``trajectory_views.png``, ``errors.png`` and the
result bag ``result_bag/`` (see ``_evaluate_outputs``).

Labels in a tool's frame (``remote_core.label_frame``): X = T_tool_cam comes from
``--camera-to-tool`` or ``--calibration FILE`` (`remote calibrate`'s YAML; its translation_scale
multiplies the tracker's relative translations), else the checkpoint's metadata
``camera_to_tool``, else the bag's (``remote.camera_to_tool``), else the identity. The tracker
runs in the camera frame from T_world_tool_0 @ X; ``estimate.tum``, ``ground_truth.tum``, the
plots, the result bag and the metrics are in the labels' frame, and ``metrics.json`` says which
(``label_frame``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from remote_ros.cli import (
    UserError,
    add_frame_stride_argument,
    add_keyframe_arguments,
    keyframe_overrides,
)
from remote_ros.cli._sources import (
    add_tf_label_arguments,
    camera_to_tool_from_args,
    open_sources,
    tf_labels_from_args,
)

if TYPE_CHECKING:
    from msg_bridge.bag.sequence_like import SequenceLike
    from remote_core.frames import CropSpec
    from remote_core.label_frame import LabelFrame


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `evaluate` subcommand."""
    p = subparsers.add_parser(
        "evaluate",
        help="track a bag offline with a checkpoint and report the paper's metrics",
        description="Run the tracker (no DDS) over BAG and write metrics (JSON keys of "
        "`remote metrics`), the paper-layout table, TUM trajectories, plots and a result bag.",
    )
    p.add_argument("bag", metavar="BAG", help="bag directory (or dataset folder / sim: spec)")
    p.add_argument(
        "--checkpoint",
        metavar="CKPT",
        help="model checkpoint (default: the shipped remote_ros/data/remote_sim.pt)",
    )
    p.add_argument("--out", default="runs/evaluate", help="output folder (default runs/evaluate)")
    p.add_argument("--json", metavar="FILE", help="also write the metrics JSON here")
    p.add_argument("--format", default="simcol", help="reader when BAG is a dataset folder")
    add_frame_stride_argument(p, None, "default: the checkpoint's training stride, else 4")
    add_keyframe_arguments(p)
    p.add_argument(
        "--crop",
        nargs="+",
        metavar="CROP",
        help="crop of each frame before resizing: 'center' (the centred square of each frame), "
        "X Y W H (pixels) or 'none' (whole frames) (default: the checkpoint's training crop)",
    )
    p.add_argument(
        "--protocol",
        choices=("paper", "simcol"),
        default="paper",
        help="metrics protocol (default paper)",
    )
    p.add_argument(
        "--unit",
        choices=("auto", "mm", "cm", "m"),
        default="auto",
        help="table/plot unit (default: the dataset's native unit)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument(
        "--threads",
        default="auto",
        metavar="N",
        help="CPU threads for inference (default auto: the free cores, probed 1 against N)",
    )
    p.add_argument(
        "--workers",
        default="auto",
        metavar="N",
        help="keyframe pairs run at once, one engine thread each (the same poses): a count, or "
        "auto (default: the free cores on a CPU, 1 on a GPU); 1 runs one pair at a time on "
        "--threads threads",
    )
    p.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16", "int8"),
        help="network arithmetic (default auto: bf16 where the device has native bf16; int8 "
        "runs on ONNX Runtime)",
    )
    p.add_argument(
        "--backend",
        choices=("auto", "torch", "onnxruntime"),
        default="auto",
        help="inference engine (default auto: torch on a GPU or an AMX CPU, else ONNX Runtime "
        "int8 when it passes its accuracy check, built once and then read from the build "
        "cache; torch: the PyTorch network as trained)",
    )
    p.add_argument(
        "--fusion",
        choices=("on", "off"),
        help="fuse each pair with the motion prior (default on); off: the network's own "
        "motion, the paper's raw numbers",
    )
    p.add_argument("--no-bag", action="store_true", help="skip the result bag")
    p.add_argument(
        "--calibration",
        metavar="FILE",
        help="camera-to-tool calibration YAML from `remote calibrate` (instead of "
        "--camera-to-tool): score in the labels' tool frame, with its translation_scale applied "
        "to the tracker's relative translations",
    )
    add_tf_label_arguments(p)
    p.set_defaults(func=run)


def _checkpoint_path(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        return default_checkpoint()
    except MissingAssetError as exc:
        raise UserError(str(exc)) from exc


def _threads(text: str) -> int | str:
    """``--threads``: ``auto`` or a count >= 1; UserError otherwise."""
    from remote_core.perf.backends import parse_count

    try:
        return parse_count(text, "--threads")
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _workers(text: str, device: str) -> int:
    """``--workers``: a count >= 1, or ``auto`` (`auto_workers`: the free cores on a CPU, 1 on
    any other device); UserError otherwise."""
    from remote_core.perf.backends import parse_count
    from remote_core.perf.threads import auto_workers

    try:
        count = parse_count(text, "--workers")
        return count if isinstance(count, int) else auto_workers(device)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Track, score, write every output; print the table."""
    from msg_bridge.bag import BagError
    from remote_core.data import FrameReadError
    from remote_core.evaluate import (
        EvaluationError,
        format_prior_lines,
        held_still,
        prior_report,
        track_sequence,
    )
    from remote_core.frames import NO_CROP, FrameError
    from remote_core.metrics import LENGTH_UNITS, format_table, write_metrics_json
    from remote_core.models.checkpoint import CheckpointError
    from remote_core.pipeline import overlap_refusal
    from remote_core.tracker_options import load_tracker
    from remote_core.tum import write_tum
    from remote_ros.cli._evaluate_outputs import plot_errors, plot_trajectories, write_result_bag

    checkpoint = _checkpoint_path(args.checkpoint)
    workers = _workers(args.workers, args.device)
    overrides = {
        "frame_stride": args.frame_stride,
        "precision": args.precision,
        "backend": args.backend,
        # Workers run one engine thread each: no start-up probe for them.
        "threads": 1 if workers > 1 and args.threads == "auto" else _threads(args.threads),
        "fusion": None if args.fusion is None else args.fusion == "on",
        **keyframe_overrides(args),
    }
    if args.crop:
        # An override of None is "not given": whole frames are asked for by name.
        overrides["crop"] = _crop(args.crop) or NO_CROP
    try:
        tracker, options, metadata = load_tracker(
            checkpoint, device=args.device, override_label="option", **overrides
        )
    except (CheckpointError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    if args.workers == "auto" and overlap_refusal(tracker) is not None:
        workers = 1
    sequences = open_sources([args.bag], args.format, tf_labels_from_args(args))
    if len(sequences) != 1:
        raise UserError(f"{args.bag}: holds {len(sequences)} sequences; evaluate one at a time")
    labelled = sequences[0]
    label_frame = _label_frame(args, metadata, checkpoint, labelled)
    print(f"remote evaluate: label frame: {label_frame.source}", file=sys.stderr)
    seq = label_frame.camera_sequence(labelled)
    stride = options.frame_stride
    crop = options.crop
    print(f"remote evaluate: tracker options: {options.describe()}", file=sys.stderr)
    unit = seq.native_unit if args.unit == "auto" else args.unit
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        started = time.perf_counter()
        trajectory = track_sequence(
            tracker, seq, unreadable=(BagError, FrameReadError), workers=workers
        )
        tracking_s = time.perf_counter() - started
        trajectory = label_frame.to_labels(trajectory, labelled)
        errors = trajectory.errors(args.protocol)
        result = trajectory.metrics(args.protocol)
        result |= prior_report(trajectory, seq, args.protocol)
    except (EvaluationError, FrameError, ValueError) as exc:
        raise UserError(f"{args.bag}: {exc}") from exc
    if trajectory.unreadable:
        index, reason = trajectory.unreadable[0]
        print(
            f"remote evaluate: warning: {len(trajectory.unreadable)} frame(s) could not be read "
            f"and were skipped, as the node skips them (first: frame {index}: {reason})",
            file=sys.stderr,
        )
    table = format_table(result, unit)
    reference = held_still(trajectory).metrics("paper") if args.protocol == "paper" else None
    title = f"{seq.name} ({tracker.model.config.name}, k={stride})"
    result["label_frame"] = label_frame.to_json()
    write_metrics_json(out / "metrics.json", result)
    if args.json:
        write_metrics_json(args.json, result)
    text = f"{title}\n{table}\n"
    if reference is not None:
        still = format_table(reference, unit)
        text += f"\nno motion (every scored frame at the initial pose)\n{still}\n"
    priors = format_prior_lines(result, LENGTH_UNITS.get(unit, 1.0), unit)
    text += f"\n{priors}\n"
    (out / "table.txt").write_text(text)
    (out / "run.json").write_text(
        json.dumps(
            {
                "bag": str(args.bag),
                "checkpoint": str(checkpoint),
                "config": tracker.model.config.name,
                "frame_stride": stride,
                "crop": crop if crop is None or isinstance(crop, str) else list(crop),
                "tracker_options": options.describe(),
                "unit": unit,
                "tracker_states": trajectory.states,
                "unreadable_frames": [
                    {"index": index, "reason": reason} for index, reason in trajectory.unreadable
                ],
                "scored_frames": len(trajectory.indices),
                "workers": workers,
                "tracking_wall_s": round(tracking_s, 3),
                "pairs_per_s": round(len(trajectory.relative_estimates) / max(tracking_s, 1e-9), 3),
                "frames_in_sequence": len(seq),
                "no_motion": reference,
            },
            indent=2,
        )
        + "\n"
    )
    write_tum(out / "estimate.tum", trajectory.stamps_ns, trajectory.estimate)
    write_tum(out / "ground_truth.tum", trajectory.stamps_ns, trajectory.ground_truth)
    plot_trajectories(out, trajectory.estimate, trajectory.ground_truth, unit, title)
    plot_errors(out, errors, unit, title)
    if not args.no_bag:
        write_result_bag(
            out / "result_bag", trajectory.stamps_ns, trajectory.estimate, trajectory.ground_truth
        )
    states = ", ".join(f"{k} {v}" for k, v in sorted(trajectory.states.items()))
    print(
        f"remote evaluate: {seq.name}: {len(trajectory.indices)} scored frames of {len(seq)} "
        f"(tracker: {states}); {len(trajectory.relative_estimates)} pairs in {tracking_s:.1f} s "
        f"(reading the frames included), {workers} worker(s); outputs in {out}",
        file=sys.stderr,
    )
    print(table)
    if reference is not None:
        ratios = ", ".join(
            f"{k} {result[k]['mean'] / reference[k]['mean']:.3f}"
            for k in ("ATE", "RTE", "ROT")
            if reference[k]["mean"] > 0
        )
        print(f"ratio to no motion (means): {ratios}")
    print(priors)
    return 0


def _label_frame(
    args: argparse.Namespace, metadata: dict | None, checkpoint: Path, seq: SequenceLike
) -> LabelFrame:
    """X by the order --camera-to-tool / --calibration > the checkpoint's camera_to_tool > the
    bag's > identity (module docstring); UserError naming the file for a bad one."""
    from remote_core.data.tool_frame import camera_to_tool_from_metadata, sequence_camera_to_tool
    from remote_core.handeye import load_calibration
    from remote_core.label_frame import LabelFrame

    if args.calibration is not None and args.camera_to_tool is not None:
        raise UserError("--calibration and --camera-to-tool both give camera_to_tool: pick one")
    if args.calibration is not None:
        try:
            calibration = load_calibration(args.calibration)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
        source = f"calibration:{args.calibration}"
        return LabelFrame(calibration.camera_to_tool, source, calibration.translation_scale, source)
    if args.camera_to_tool is not None:
        given = camera_to_tool_from_args(args)
        assert given is not None  # --camera-to-tool was given
        return LabelFrame(given, "--camera-to-tool")
    stored = (metadata or {}).get("camera_to_tool")
    if stored is not None:
        where = f"{checkpoint}: metadata"
        try:
            return LabelFrame(
                camera_to_tool_from_metadata(stored, where), f"checkpoint:{checkpoint}"
            )
        except ValueError as exc:
            raise UserError(str(exc)) from exc
    own = sequence_camera_to_tool(seq)
    if own is not None:
        try:
            return LabelFrame(own, f"bag metadata:{args.bag}")
        except ValueError as exc:
            raise UserError(f"{args.bag}: {exc}") from exc
    return LabelFrame.identity()


def _crop(words: list[str]) -> CropSpec | None:
    """``--crop`` as a crop: ``center``, ``none`` (whole frames) or four integers X Y W H."""
    from remote_core.frames import parse_crop_words

    try:
        return parse_crop_words(words)
    except ValueError as exc:
        raise UserError(f"--crop {' '.join(words)}: {exc}") from None
