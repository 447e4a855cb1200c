"""Train the per-pair uncertainty head of a checkpoint with the rest of the network frozen.

    python bench/train_uncertainty.py remote_ros/data/remote_sim.pt \
        runs/uncertainty/remote_sim_u.pt [--data SPEC...] [--held-out SPEC...] [--steps 3000]

The network's weights are kept; a heteroscedastic head (``RemoteConfig.uncertainty_head``, one
linear layer on the pose decoder's pooled features) is added and trained with the Laplace NLL of
the geometric loss (`remote_core.losses.LaplaceNLL`) on every stride-k pair of the ``--data``
simulator sequences (domain-randomised like the shipped file's training data, other seeds).
Because everything but the head is frozen, each pair's pooled features and prediction are
computed once and the head is fitted on them (full batch, Adam). Prints the NLL on the training
pairs and on the ``--held-out`` pairs as it falls, and at the end the held-out calibration: the
variance of the normalised errors ``e / (sqrt(2) b)`` per component (1 is calibrated). The
output checkpoint keeps the input's metadata and adds ``uncertainty_training`` (data, steps,
the NLL before and after, the calibration figures).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from remote_core.frames import prepare_frame
from remote_core.geometry import pose_to_vec, relative_pose
from remote_core.losses import LaplaceNLL, pose_residuals
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.models.remote import PoseNet, _split_cache, build_model
from remote_core.train.sources import simulate_sequence

COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")


def _specs(first: int, last: int, scene: str, frames: int) -> list[str]:
    return [f"sim:{s}:{frames}:{scene}:160x160:random" for s in range(first, last + 1)]


DEFAULT_DATA = _specs(7000, 7007, "nasal", 60) + _specs(7100, 7103, "colon", 60)
DEFAULT_HELD_OUT = _specs(7900, 7902, "nasal", 60) + _specs(7910, 7910, "colon", 60)


def with_uncertainty_head(model: PoseNet) -> PoseNet:
    """A copy of ``model`` with an (untrained) uncertainty head and the same weights."""
    if model.has_uncertainty:
        return model
    twin = build_model(model.config.replace(uncertainty_head=True))
    result = twin.load_state_dict(model.state_dict(), strict=False)
    if result.unexpected_keys or any(
        not k.startswith("uncertainty_head.") for k in result.missing_keys
    ):
        raise ValueError(f"weights do not carry over: {result}")
    return twin.eval()


@torch.inference_mode()
def pair_features(
    model: PoseNet, spec: str, stride: int, crop, batch: int = 8
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pooled features [N, C], predictions [N, 7], targets [N, 7]) of every stride pair of
    the simulator sequence ``spec``, preprocessed as the tracker does."""
    seq = simulate_sequence(spec)
    size = model.config.input_size
    frames = torch.stack(
        [torch.from_numpy(prepare_frame(seq.frame(i), size, crop)) for i in range(len(seq))]
    )
    poses = np.asarray(seq.poses)
    pooled, predicted, targets = [], [], []
    for start in range(0, len(seq) - stride, batch):
        a = torch.arange(start, min(start + batch, len(seq) - stride))
        b = a + stride
        prev, cur = frames[a], frames[b]
        both = model._encode(torch.cat([prev, cur]), with_pyramid=True)
        prev_cache, cur_cache = _split_cache(both, len(a))
        fused = model._fuse(prev, cur, prev_cache, cur_cache, None)
        features = model.pose_decoder.pooled(fused)
        pooled.append(features.numpy())
        predicted.append(model.pose_output(model.pose_decoder.head_of(features)).numpy())
        targets.append(
            np.stack(
                [pose_to_vec(relative_pose(poses[i], poses[j])) for i, j in zip(a, b, strict=True)]
            )
        )
    return np.concatenate(pooled), np.concatenate(predicted), np.concatenate(targets)


def _collect(model: PoseNet, specs: list[str], stride: int, crop, label: str):
    parts = []
    for n, spec in enumerate(specs):
        started = time.perf_counter()
        parts.append(pair_features(model, spec, stride, crop))
        print(f"{label} {n + 1}/{len(specs)} {spec}: {len(parts[-1][0])} pairs "
              f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
    return tuple(torch.from_numpy(np.concatenate(p)).float() for p in zip(*parts, strict=True))


def calibration(head, features, predicted, targets) -> dict:
    """NLL and per-component variance of the normalised errors e / (sqrt(2) b)."""
    with torch.no_grad():
        log_scale = head(features)
        nll = float(LaplaceNLL()(predicted, targets, log_scale))
        z = pose_residuals(predicted, targets) / (math.sqrt(2.0) * torch.exp(log_scale))
    variance = z.pow(2).mean(dim=0)
    return {
        "nll": nll,
        "normalised_error_variance": dict(zip(COMPONENTS, variance.tolist(), strict=True)),
        "pairs": len(features),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source")
    parser.add_argument("target", help="a NEW file (refuses to overwrite the source)")
    parser.add_argument("--data", nargs="+", default=DEFAULT_DATA)
    parser.add_argument("--held-out", nargs="+", default=DEFAULT_HELD_OUT)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    if Path(args.target).resolve() == Path(args.source).resolve():
        parser.error("target must be a new file, not the source")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    base, metadata = load_checkpoint(args.source)
    model = with_uncertainty_head(base)
    stride = int(metadata.get("frame_stride", 4))
    crop = metadata.get("crop")
    train = _collect(model, args.data, stride, crop, "data")
    held = _collect(model, args.held_out, stride, crop, "held-out")
    head = model.uncertainty_head
    assert head is not None
    # Start at the log of the mean absolute error per component: the best constant head.
    with torch.no_grad():
        residual = pose_residuals(train[1], train[2]).abs().mean(dim=0)
        head.linear.bias.copy_(residual.clamp_min(1e-9).log() - head.offset)
    before = {"data": calibration(head, *train), "held_out": calibration(head, *held)}
    optimiser = torch.optim.AdamW(head.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    nll = LaplaceNLL()
    best_state, best_value = None, math.inf
    for step in range(args.steps + 1):
        if step % 250 == 0 or step == args.steps:
            with torch.no_grad():
                held_nll = float(nll(held[1], held[2], head(held[0])))
                train_nll = float(nll(train[1], train[2], head(train[0])))
            print(f"step {step}: NLL data {train_nll:.4f}, held-out {held_nll:.4f}",
                  file=sys.stderr, flush=True)  # fmt: skip
            if held_nll < best_value:
                best_value = held_nll
                best_state = {k: v.clone() for k, v in head.state_dict().items()}
        if step == args.steps:
            break
        optimiser.zero_grad()
        loss = nll(train[1], train[2], head(train[0]))
        loss.backward()
        optimiser.step()
    assert best_state is not None
    head.load_state_dict(best_state)
    after = {"data": calibration(head, *train), "held_out": calibration(head, *held)}
    metadata = dict(metadata)
    metadata["uncertainty_training"] = {
        "source": str(args.source),
        "data": list(args.data),
        "held_out": list(args.held_out),
        "steps": args.steps,
        "lr": args.lr,
        "weight_decay": args.weight_decay,
        "frozen": "every weight but uncertainty_head",
        "before": before,
        "after": after,
        "command": "python bench/train_uncertainty.py " + " ".join(argv or sys.argv[1:]),
    }
    save_checkpoint(args.target, model, metadata, half=True)
    for when, figures in (("before", before), ("after", after)):
        for split, values in figures.items():
            variance = ", ".join(
                f"{k} {v:.2f}" for k, v in values["normalised_error_variance"].items()
            )
            print(f"{when} {split}: NLL {values['nll']:.4f} ({values['pairs']} pairs); "
                  f"var(e / std) {variance}")  # fmt: skip
    print(f"wrote {args.target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
