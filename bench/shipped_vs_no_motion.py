"""Score a checkpoint against "no motion" on held-out bags with `remote evaluate`.

    python bench/shipped_vs_no_motion.py BAG... [--checkpoint CKPT] [--out runs/shipped_eval]

Runs `remote evaluate` (the node's tracker, paper protocol) on every bag, then prints one
markdown row per bag and the mean over bags of each metric's per-bag mean, next to the
"no motion" reference on the same frames (every scored frame at the initial pose) and the
ratio model / no motion. Lengths in cm (SimCol's unit), angles in degrees.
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
SCALE = {"ATE": 100.0, "RTE": 100.0}


def _cell(value: float, reference: float, scale: float) -> str:
    return f"{value * scale:.3f} / {reference * scale:.3f} ({value / reference:.2f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+")
    parser.add_argument("--checkpoint", help="default: the shipped checkpoint")
    parser.add_argument("--out", default="runs/shipped_eval")
    parser.add_argument("--threads", default="1")
    args = parser.parse_args(argv)
    remote = shutil.which("remote")
    if remote is None:
        print("the `remote` command is not on PATH (source install/setup.bash)", file=sys.stderr)
        return 2
    rows, model_means, still_means = [], {m: [] for m in METRICS}, {m: [] for m in METRICS}
    for bag in args.bags:
        out = Path(args.out) / Path(bag).name
        command = [remote, "evaluate", bag, "--out", str(out), "--threads", args.threads]
        if args.checkpoint:
            command += ["--checkpoint", args.checkpoint]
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
            scale = SCALE.get(m, 1.0)
            cells.append(_cell(value, reference, scale))
        name = Path(bag).name
        rows.append(f"| {name} | {result['frames']} | " + " | ".join(cells) + f" | {wall:.0f} |")
    mean_cells = []
    for m in METRICS:
        value = sum(model_means[m]) / len(model_means[m])
        reference = sum(still_means[m]) / len(still_means[m])
        scale = SCALE.get(m, 1.0)
        mean_cells.append(_cell(value, reference, scale))
    header = ("| bag | scored frames | ATE cm | RTE cm | ROT deg | DE deg | CE | wall s |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- |")
    print("cells: model / no motion (ratio), means over scored frames or pairs")
    print(header)
    print("\n".join(rows))
    print("| **mean over bags** | | " + " | ".join(mean_cells) + " | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
