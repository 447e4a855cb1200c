"""Reproduce the structure of the REMOTE paper's comparison and ablation tables on simulator data.

Every learned model (REMOTE, its ablation variants and the seven comparison methods of the
paper's Table I, `remote model list`) is trained with the same budget: the same training
sequences, input size, batch size and number of optimiser steps, the same recipe (Adam, lr,
geometric loss with learnable weights, colour jitter) and, where the model has the built-in
FastFlowNet, the same frozen flow weights. All are then evaluated with the node's Tracker on
held-out simulator seeds (never seen in training), next to the classical VO peer (ground-truth
scale, labelled) and "no motion". Errors are pooled over all held-out frames / pairs (paper
protocol: mean ± std, no alignment) and printed in cm (SimCol's unit) and degrees.

Usage (what docs/results.md ran is written there with its wall times):

    python bench/reproduce_tables.py --steps 300 --batch-size 16 --out runs/tables

Writes ``tables.md`` (markdown tables) and ``tables.json`` (every number) into ``--out``.
This is a small-budget reproduction of the tables' *structure* on a 2-core CPU, not of the
paper's numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from remote_core.evaluate import no_motion, track_sequence
from remote_core.metrics import compute_errors, summarize
from remote_core.models import build_model, get_config
from remote_core.tracker_options import TrackerOptions
from remote_core.train.augment import ColorJitter
from remote_core.train.loop import TrainConfig, Trainer
from remote_core.train.pairs import PairDataset
from remote_core.train.recipe import flow_networks, freeze_modules, load_flow_weights
from remote_core.train.sources import simulate_sequence
from remote_core.vo_baseline import LABEL as VO_LABEL
from remote_core.vo_baseline import run_vo

COMPARISON = (
    "offsetnet",
    "posenet-resnet18",
    "attention-posenet",
    "fried",
    "posecorrnet",
    "dual-attention-posenet",
    "yang",
    "remote",
)
"""The eight methods of the paper's Table I, in its order (posenet-resnet18 for PoseResNet)."""
MODALITIES = ("remote-S", "remote-C", "remote-O", "remote-SC", "remote-SO", "remote-CO", "remote")
COMPONENTS = ("remote-res", "remote-womud", "remote-pre", "remote-fc", "remote")
METRICS = ("ATE", "CE", "DE", "RTE", "ROT")


def _seeds(text: str) -> list[int]:
    """ "500-503,510" -> [500, 501, 502, 503, 510]."""
    seeds: list[int] = []
    for part in text.split(","):
        if "-" in part:
            low, high = (int(v) for v in part.split("-"))
            seeds.extend(range(low, high + 1))
        elif part:
            seeds.append(int(part))
    return seeds


def pooled_metrics(trajectories: list) -> dict:
    """Paper metrics pooled over every frame / pair of several trajectories (metres, degrees)."""
    parts = {name: [] for name in METRICS}
    for trajectory in trajectories:
        errors = compute_errors(trajectory.stamps_ns, trajectory.ground_truth, trajectory.estimate)
        parts["ATE"].append(errors.ate)
        parts["CE"].append(errors.ce)
        parts["DE"].append(errors.de)
        parts["RTE"].append(errors.rte)
        parts["ROT"].append(errors.rot)
    result = {name: summarize(np.concatenate(values)) for name, values in parts.items()}
    result["frames"] = int(sum(len(v) for v in parts["ATE"]))
    result["pairs"] = int(sum(len(v) for v in parts["RTE"]))
    return result


def train_one(name: str, train_set: PairDataset, args: argparse.Namespace, out: Path):
    """Train config ``name`` for the shared budget; returns (model, wall seconds)."""
    torch.manual_seed(args.seed)
    model = build_model(get_config(name, input_size=tuple(args.input_size)))
    frozen = flow_networks(model)
    if frozen and args.flow_weights:
        load_flow_weights(model, args.flow_weights)
    freeze_modules(frozen)
    steps_per_epoch = min(args.steps, len(train_set) // args.batch_size)
    config = TrainConfig(
        epochs=math.ceil(args.steps / steps_per_epoch),
        batch_size=args.batch_size,
        lr=args.lr,
        steps_per_epoch=steps_per_epoch,
        seed=args.seed,
        bf16=args.bf16,
        loss_init_s_t=args.loss_init[0],
        loss_init_s_q=args.loss_init[1],
        progress=False,
    )
    start = time.perf_counter()
    Trainer(model, train_set, [], config, out / name, frozen=frozen).fit()
    return model.eval(), time.perf_counter() - start


def _row(label: str, metrics: dict) -> str:
    cells = []
    for name in METRICS:
        stats = metrics[name]
        scale = 100.0 if name in ("ATE", "RTE") else 1.0
        spec = ".4f" if name == "CE" else ".3f"
        cells.append(f"{stats['mean'] * scale:{spec}} ± {stats['std'] * scale:{spec}}")
    return f"| {label} | " + " | ".join(cells) + " |"


def _table(title: str, rows: list[tuple[str, dict]]) -> str:
    header = "| method | ATE (cm) | CE | DE (deg) | RTE (cm) | ROT (deg) |"
    lines = [f"### {title}", "", header, "|" + " --- |" * 6]
    lines += [_row(label, metrics) for label, metrics in rows]
    return "\n".join(lines) + "\n"


def write_tables(
    out: Path,
    args: argparse.Namespace,
    results: dict[str, dict],
    walls: dict[str, float],
    total_s: float,
    counts: tuple[int, int],
) -> str:
    """Write tables.md / tables.json with every table whose models are all scored; returns the
    markdown. Called after each model, so an interrupted run keeps what it finished."""
    sections = []
    if "comparison" in args.tables and all(n in results for n in COMPARISON):
        rows = [(n, results[n]) for n in COMPARISON]
        rows += [(VO_LABEL, results[VO_LABEL]), ("no motion", results["no motion"])]
        sections.append(_table("Comparison (held-out simulator seeds)", rows))
    if "modalities" in args.tables and all(n in results for n in MODALITIES):
        label = {"remote": "remote (SCO)"}
        sections.append(
            _table("Ablation: modalities", [(label.get(n, n), results[n]) for n in MODALITIES])
        )
    if "components" in args.tables and all(n in results for n in COMPONENTS):
        sections.append(
            _table("Ablation: F_S / F_J / F_P variants", [(n, results[n]) for n in COMPONENTS])
        )
    footer = (
        f"Budget per learned model: {args.steps} steps of batch {args.batch_size} at "
        f"{args.input_size[0]}x{args.input_size[1]}"
        f"{', mirror augmentation' if args.mirror else ''}; "
        f"{counts[0]} training sequences x "
        f"{args.train_frames} frames, {counts[1]} held-out x {args.test_frames} frames "
        f"({results['no motion']['frames']} scored frames). "
        "Wall time (s; training, for VO its run): "
        + ", ".join(f"{n} {w:.0f}" for n, w in walls.items())
        + f". Total {total_s:.0f} s.\n"
    )
    report = "\n".join(sections) + "\n" + footer
    (out / "tables.md").write_text(report)
    (out / "tables.json").write_text(
        json.dumps(
            {"args": vars(args), "results": results, "wall_s": walls, "total_s": total_s}, indent=2
        )
    )
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-seeds", default="500-515")
    parser.add_argument("--train-frames", type=int, default=150)
    parser.add_argument("--test-seeds", default="900-902")
    parser.add_argument("--test-frames", type=int, default=240)
    parser.add_argument("--render-size", type=int, default=128, help="simulator frame side")
    parser.add_argument("--input-size", nargs=2, type=int, default=(64, 64), metavar=("H", "W"))
    parser.add_argument("--steps", type=int, default=300, help="optimiser steps per model")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--loss-init", nargs=2, type=float, default=(-6.91, -3.0))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument(
        "--mirror",
        action="store_true",
        help="mirror augmentation (remote train --mirror) for every model",
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--flow-weights", help="FastFlowNet weights for every model with flow")
    parser.add_argument(
        "--tables",
        nargs="+",
        default=["comparison", "modalities", "components"],
        choices=["comparison", "modalities", "components"],
    )
    parser.add_argument("--out", default="runs/tables")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def sim(seed: int, frames: int):
        return simulate_sequence(f"sim:{seed}:{frames}:colon:{args.render_size}x{args.render_size}")

    train = [sim(s, args.train_frames) for s in _seeds(args.train_seeds)]
    test = [sim(s, args.test_frames) for s in _seeds(args.test_seeds)]
    print(
        f"rendered {len(train)} training and {len(test)} held-out sequences in "
        f"{time.perf_counter() - started:.0f} s",
        file=sys.stderr,
    )
    train_set = PairDataset(
        train,
        frame_stride=4,
        input_size=tuple(args.input_size),
        jitter=ColorJitter(),
        seed=args.seed,
        cache_frames=True,
        mirror=args.mirror,
    )

    results: dict[str, dict] = {}
    walls: dict[str, float] = {}
    results["no motion"] = pooled_metrics([no_motion(seq, 4) for seq in test])
    vo_start = time.perf_counter()
    vo = []
    for seq in test:
        run = run_vo(seq, 4)
        trajectory = no_motion(seq, 4)
        trajectory.estimate = run.poses
        vo.append(trajectory)
    results[VO_LABEL] = pooled_metrics(vo)
    walls[VO_LABEL] = time.perf_counter() - vo_start

    wanted: list[str] = []
    for table in args.tables:
        names = {"comparison": COMPARISON, "modalities": MODALITIES, "components": COMPONENTS}[
            table
        ]
        wanted += [n for n in names if n not in wanted]
    report = write_tables(
        out, args, results, walls, time.perf_counter() - started, (len(train), len(test))
    )
    for name in wanted:
        model, wall = train_one(name, train_set, args, out)
        # The node's tracker: TrackerOptions as every tool builds it (no checkpoint metadata
        # here; the paper's k = 4 given explicitly).
        tracker = TrackerOptions.resolve(None, {"frame_stride": 4}, model=model).build(model)
        trajectories = [track_sequence(tracker, seq) for seq in test]
        results[name] = pooled_metrics(trajectories)
        walls[name] = wall
        print(
            f"{name}: trained {args.steps} steps in {wall:.0f} s; ATE "
            f"{results[name]['ATE']['mean'] * 100:.3f} cm",
            file=sys.stderr,
        )
        report = write_tables(
            out, args, results, walls, time.perf_counter() - started, (len(train), len(test))
        )
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
