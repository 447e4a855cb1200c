"""Score a checkpoint against "no motion" on held-out bags with `remote evaluate`.

    python bench/shipped_vs_no_motion.py BAG... [--checkpoint CKPT] [--out runs/shipped_eval]

Runs `remote evaluate` (the node's tracker, paper protocol) on every bag, then prints one
markdown row per bag (each metric's mean over the bag's scored frames or pairs, next to the
"no motion" reference on the same frames, every scored frame at the initial pose, and the
ratio model / no motion of that bag), a row of the means over bags with the ratio of those
means, and a row with the lowest and highest per-bag ratio. A ratio of means can hide a bag
where the model is worse than not moving; the per-bag rows and the range show it. A second
table gives, per bag, the ratios to the better of the priors `remote evaluate` scores beside
"no motion" ("constant velocity" from the checkpoint's training motion prior, "online constant
velocity" from the tracker's own past; metrics.json ``ratio_to_best_prior``) and which prior
was the better one. ``--fusion off`` passes through (the network's raw motion). Lengths in
``--unit`` (cm, SimCol's unit, by default; mm for nasal data, as NEPose reports), angles in
degrees. A BAG may be anything `remote evaluate` takes, ``sim:`` specs included.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

METRICS = ("ATE", "RTE", "ROT", "DE", "CE")
LENGTHS = ("ATE", "RTE")
UNITS = {"cm": 100.0, "mm": 1000.0}


def _cell(value: float, reference: float, scale: float) -> str:
    return f"{value * scale:.3f} / {reference * scale:.3f} ({value / reference:.2f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+")
    parser.add_argument("--checkpoint", help="default: the shipped checkpoint")
    parser.add_argument("--out", default="runs/shipped_eval")
    parser.add_argument("--threads", default="1")
    parser.add_argument("--workers", default="1", help="`remote evaluate --workers` (1)")
    parser.add_argument("--unit", choices=tuple(UNITS), default="cm", help="length unit (cm)")
    parser.add_argument("--fusion", choices=("on", "off"), help="`remote evaluate --fusion`")
    args = parser.parse_args(argv)
    scales = {m: UNITS[args.unit] if m in LENGTHS else 1.0 for m in METRICS}
    remote = shutil.which("remote")
    if remote is None:
        print("the `remote` command is not on PATH (source install/setup.bash)", file=sys.stderr)
        return 2
    rows, model_means, still_means = [], {m: [] for m in METRICS}, {m: [] for m in METRICS}
    prior_rows = []
    ratios: dict[str, list[float]] = {m: [] for m in METRICS}
    for bag in args.bags:
        out = Path(args.out) / Path(bag).name
        command = [remote, "evaluate", bag, "--out", str(out), "--threads", args.threads]
        command += ["--workers", args.workers]
        if args.checkpoint:
            command += ["--checkpoint", args.checkpoint]
        if args.fusion:
            command += ["--fusion", args.fusion]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            print(done.stderr, file=sys.stderr)
            return done.returncode
        wall = time.perf_counter() - start
        result = json.loads((out / "metrics.json").read_text())
        still = json.loads((out / "run.json").read_text())["no_motion"]
        cells = []
        for m in METRICS:
            value, reference = result[m]["mean"], still[m]["mean"]
            model_means[m].append(value)
            still_means[m].append(reference)
            ratios[m].append(value / reference)
            cells.append(_cell(value, reference, scales[m]))
        name = Path(bag).name
        rows.append(f"| {name} | {result['frames']} | " + " | ".join(cells) + f" | {wall:.0f} |")
        prior_cells = [
            f"{result['ratio_to_best_prior'][m]:.2f} (x {result['best_prior'][m]['name']})"
            for m in ("ATE", "RTE", "ROT")
        ]
        prior_rows.append(f"| {name} | " + " | ".join(prior_cells) + " |")
    mean_cells, range_cells = [], []
    for m in METRICS:
        value = sum(model_means[m]) / len(model_means[m])
        reference = sum(still_means[m]) / len(still_means[m])
        mean_cells.append(_cell(value, reference, scales[m]))
        range_cells.append(f"{min(ratios[m]):.2f}-{max(ratios[m]):.2f}")
    header = (
        f"| bag | scored frames | ATE {args.unit} | RTE {args.unit} | ROT deg | DE deg | CE "
        "| wall s |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- |"
    )
    print("cells: model / no motion (ratio), means over scored frames or pairs")
    print(header)
    print("\n".join(rows))
    print("| **mean over bags** (ratio of the means) | | " + " | ".join(mean_cells) + " | |")
    print("| ratio per bag (lowest-highest) | | " + " | ".join(range_cells) + " | |")
    print("\nratio to the better prior per metric (which prior in brackets)")
    print("| bag | ATE | RTE | ROT |\n| --- | --- | --- | --- |")
    print("\n".join(prior_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
