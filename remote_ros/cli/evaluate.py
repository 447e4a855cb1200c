"""`remote evaluate BAG`: run the offline tracker over a bag and report the paper's metrics.

The bag (from `remote convert`; dataset folders and ``sim:`` specs work too) is read without DDS,
its frames pushed through ``remote_core.tracker.Tracker`` (the node's tracker) from the
ground-truth pose of its first frame, and the scored frames evaluated with
``remote_core.metrics.evaluate_trajectory`` (the JSON of `remote metrics`). Writes into --out:
``metrics.json``, ``table.txt`` (paper layout, dataset's native unit; also the "no motion"
reference on the same frames: every scored frame at the initial pose), ``estimate.tum`` and
``ground_truth.tum``, ``trajectory_3d.png``, ``trajectory_views.png``, ``errors.png`` and the
result bag ``result_bag/`` (see ``_evaluate_outputs``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from remote_ros.cli import UserError
from remote_ros.cli._sources import open_sources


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
    p.add_argument(
        "--stride",
        type=int,
        help="frame stride k (default: the checkpoint's training stride, else 4)",
    )
    p.add_argument(
        "--crop",
        nargs=4,
        type=int,
        metavar=("X", "Y", "W", "H"),
        help="crop of each frame (default: the checkpoint's training crop)",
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
    p.add_argument("--threads", type=int, metavar="N", help="torch CPU threads")
    p.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16"),
        default="auto",
        help="network arithmetic (default auto: bf16 where the device has native bf16)",
    )
    p.add_argument("--no-bag", action="store_true", help="skip the result bag")
    p.set_defaults(func=run)


def _checkpoint_path(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        return default_checkpoint()
    except MissingAssetError as exc:
        raise UserError(str(exc)) from exc


def run(args: argparse.Namespace) -> int:
    """Track, score, write every output; print the table."""
    from remote_core.evaluate import EvaluationError, track_sequence
    from remote_core.metrics import format_table, write_metrics_json
    from remote_core.models.checkpoint import CheckpointError, load_checkpoint
    from remote_core.tracker import FrameError, Tracker
    from remote_core.tum import write_tum
    from remote_ros.cli._evaluate_outputs import plot_errors, plot_trajectories, write_result_bag

    if args.threads is not None:
        import torch

        torch.set_num_threads(max(1, args.threads))
    checkpoint = _checkpoint_path(args.checkpoint)
    try:
        model, metadata = load_checkpoint(checkpoint, map_location=args.device)
    except CheckpointError as exc:
        raise UserError(str(exc)) from exc
    sequences = open_sources([args.bag], args.format)
    if len(sequences) != 1:
        raise UserError(f"{args.bag}: holds {len(sequences)} sequences; evaluate one at a time")
    seq = sequences[0]
    stride = args.stride or int(metadata.get("frame_stride") or 4)
    crop = args.crop or metadata.get("crop")
    unit = seq.native_unit if args.unit == "auto" else args.unit
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        tracker = Tracker(
            model,
            frame_stride=stride,
            crop=tuple(crop) if crop else None,
            device=args.device,
            precision=args.precision,
        )
        trajectory = track_sequence(tracker, seq)
        errors = trajectory.errors(args.protocol)
        result = trajectory.metrics(args.protocol)
    except (EvaluationError, FrameError, ValueError) as exc:
        raise UserError(f"{args.bag}: {exc}") from exc
    table = format_table(result, unit)
    reference = _no_motion(trajectory).metrics("paper") if args.protocol == "paper" else None
    title = f"{seq.name} ({model.config.name}, k={stride})"
    write_metrics_json(out / "metrics.json", result)
    if args.json:
        write_metrics_json(args.json, result)
    text = f"{title}\n{table}\n"
    if reference is not None:
        still = format_table(reference, unit)
        text += f"\nno motion (every scored frame at the initial pose)\n{still}\n"
    (out / "table.txt").write_text(text)
    (out / "run.json").write_text(
        json.dumps(
            {
                "bag": str(args.bag),
                "checkpoint": str(checkpoint),
                "config": model.config.name,
                "frame_stride": stride,
                "crop": list(crop) if crop else None,
                "unit": unit,
                "tracker_states": trajectory.states,
                "scored_frames": len(trajectory.indices),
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
        f"(tracker: {states}); outputs in {out}",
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
    return 0


def _no_motion(trajectory):
    """The same scored frames with every estimate at the initial pose ("no motion")."""
    from dataclasses import replace

    import numpy as np

    still = np.repeat(trajectory.ground_truth[:1], len(trajectory.indices), axis=0)
    return replace(trajectory, estimate=still, relative_estimates=[])
