"""Keyframe rules on the simulator's hard cases: the fixed stride against keyframes by motion.

    python bench/keyframe_rule.py --frames 120 --rules 0:16 1.5:16 2.5:16 4:24 1.5:8 1.5:12 1:16

A rule is ``PX:K`` (`remote_core.keyframes`: a frame from the stride on is the next keyframe
once the image has moved PX pixels at the network input, at the latest K frame periods after the
last; ``0:K`` is the paper's fixed stride). For each of bench/fusion_floor.py's cases and each
rule, the shipped file (fp32, one thread) tracks the sequence with fusion off (the network
alone) and on, and the means of ATE, RTE and ROT are divided by those of "no motion" and of the
better prior (no motion or online constant velocity) on the same frames (bench/fusion_floor.py's
`floor_case`). Prints one Markdown row per case, rule and chain with the number of pairs and
their median span.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fusion_floor import CASES, case_sequence, floor_case

METRICS = ("ATE", "RTE", "ROT")


def parse_rule(text: str) -> tuple[float, int]:
    """``PX:K`` as (motion px, max span)."""
    try:
        motion, span = text.split(":")
        return float(motion), int(span)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a rule is PX:K (e.g. 1.5:16), got {text!r}") from None


def rows(checkpoint: str, case: str, seq, rule: tuple[float, int]) -> list[str]:
    """Two Markdown rows, the network alone and fused: ratios to no motion and to the better
    prior (bench/fusion_floor.py's `floor_case` with the rule)."""
    motion_px, max_span = rule
    result = floor_case(
        checkpoint,
        seq,
        degraded=case == "biased",
        keyframe_motion_px=motion_px,
        keyframe_max_span=max_span,
    )
    report = result["report"]
    still = report["priors"]["no_motion"]
    spans = np.diff(result["indices"])
    out = []
    for chain, key in (("network", "raw"), ("fused", "fused")):
        means = result[key]
        to_still = " / ".join(f"{means[m] / still[m]:.2f}" for m in METRICS)
        to_best = " / ".join(f"{means[m] / report['best_prior'][m]['mean']:.2f}" for m in METRICS)
        out.append(
            f"| {case} | {motion_px:g}:{max_span} | {chain} | {len(spans)} | "
            f"{np.median(spans):.0f} | {to_still} | {to_best} |"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="remote_ros/data/remote_sim.pt")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    parser.add_argument(
        "--rules", nargs="+", type=parse_rule, default=[(0.0, 16), (1.5, 16)], metavar="PX:K"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(
        "| case | rule | chain | pairs | median span | to no motion | to the better prior |\n"
        "| --- | --- | --- | --- | --- | --- | --- |"
    )
    for case in args.cases:
        seq = case_sequence(case, args.frames)
        for rule in args.rules:
            print("\n".join(rows(args.checkpoint, case, seq, rule)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
