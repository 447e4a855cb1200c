"""FastFlowNet training: pre-training on exact simulator flow, fine-tuning on TV-L1 pseudo-labels.

The paper (Eq. 1) fine-tunes FastFlowNet on the target videos with Dual TV-L1 flow as the label
and the multi-scale robust loss of PWC-Net/IRR (``remote_core.losses.MultiScaleFlowLoss``).
Two datasets feed the same loop:

- ``GroundTruthFlowPairs``: pairs (i, i+k) of sequences with depth and intrinsics (simulator
  output, SimCol3D) and their exact rigid-scene flow with its validity mask
  (``remote_core.sim.exact_flow``, occlusion-checked with frame i+k's depth), computed at native
  resolution and area-resized to the input size (u, v rescaled; a pixel is valid when its whole
  footprint was).
- ``PseudoLabelFlowPairs``: pairs of any video; the label is the teacher's flow (Dual TV-L1)
  computed on the frames at input size through a disk ``FlowCache``; every pixel counts.

Both give ``prev``, ``cur`` (RGB [3, H, W] in [0, 1], prepared by the tracker's
``prepare_frame``), ``flow`` [2, H, W] (pixels at input size, prev -> cur) and ``valid`` [H, W].
Checkpoints are ``{"format": FLOW_FORMAT, "state_dict", "metadata"}`` (``flow_last.pt``,
``flow_best.pt``), which ``remote_core.models.fastflownet.load_fastflownet_weights`` reads.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Sequence, Sized
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from remote_core.frames import CropSpec, prepare_frame, resolve_crop
from remote_core.losses import MultiScaleFlowLoss
from remote_core.models.fastflownet import FastFlowNet
from remote_core.train.flow_cache import FlowCache
from remote_core.train.pairs import valid_pairs
from remote_core.train.provenance import FLOW_FORMAT

FLOW_LOG_COLUMNS = ("epoch", "lr", "train_loss", "val_epe_px", "epoch_s")


def _resize_flow(
    flow: NDArray[np.float32], valid: NDArray[np.bool_], size: tuple[int, int]
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Area-resize flow HxWx2 (pixels) and its mask to ``size`` (height, width)."""
    height, width = flow.shape[:2]
    if (height, width) == tuple(size):
        return flow, valid
    masked = np.where(valid[..., None], flow, 0.0).astype(np.float32)
    dsize = (size[1], size[0])
    coverage = cv2.resize(valid.astype(np.float32), dsize, interpolation=cv2.INTER_AREA)
    summed = cv2.resize(masked, dsize, interpolation=cv2.INTER_AREA)
    out = summed / np.maximum(coverage, 1e-6)[..., None]
    out[..., 0] *= size[1] / width
    out[..., 1] *= size[0] / height
    return out.astype(np.float32), coverage > 0.999


class _FlowPairs(Dataset):
    """Shared indexing and frame preparation of the two flow datasets."""

    def __init__(
        self,
        sequences: Sequence,
        frame_stride: int,
        input_size: tuple[int, int],
        crop: CropSpec | None,
        need_valid_poses: bool,
    ) -> None:
        self.sequences = list(sequences)
        self.frame_stride = int(frame_stride)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.crop = crop
        self.pairs: list[tuple[int, int, int]] = []
        for s, seq in enumerate(self.sequences):
            valid = (
                np.asarray(seq.valid, dtype=bool) if need_valid_poses else np.ones(len(seq), bool)
            )
            self.pairs.extend((s, a, b) for a, b in valid_pairs(valid, self.frame_stride))
        if not self.pairs:
            raise ValueError(
                f"no frame pair at stride {self.frame_stride} in the flow training data"
            )

    def __len__(self) -> int:
        return len(self.pairs)

    def _frames(self, s: int, a: int, b: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        seq = self.sequences[s]
        return (
            prepare_frame(seq.frame(a), self.input_size, self.crop),
            prepare_frame(seq.frame(b), self.input_size, self.crop),
        )

    @staticmethod
    def _item(prev, cur, flow, valid) -> dict[str, torch.Tensor]:
        return {
            "prev": torch.from_numpy(prev),
            "cur": torch.from_numpy(cur),
            "flow": torch.from_numpy(np.ascontiguousarray(flow.transpose(2, 0, 1))),
            "valid": torch.from_numpy(np.ascontiguousarray(valid)),
        }


class GroundTruthFlowPairs(_FlowPairs):
    """Pairs with exact flow from depth + poses + K (see the module docstring)."""

    def __init__(
        self,
        sequences: Sequence,
        frame_stride: int = 4,
        input_size: tuple[int, int] = (224, 224),
        crop: CropSpec | None = None,
    ) -> None:
        super().__init__(sequences, frame_stride, input_size, crop, need_valid_poses=True)
        for seq in self.sequences:
            if seq.K is None or seq.depth(0) is None:
                raise ValueError(
                    f"sequence {seq.name!r}: ground-truth flow needs depth maps and intrinsics"
                )

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        from remote_core.sim import exact_flow

        s, a, b = self.pairs[index]
        seq = self.sequences[s]
        depth_a, depth_b = seq.depth(a), seq.depth(b)
        K = np.array(seq.K, dtype=np.float64)
        box = resolve_crop(self.crop, depth_a.shape[1], depth_a.shape[0])
        if box is not None:
            x, y, w, h = box
            depth_a, depth_b = depth_a[y : y + h, x : x + w], depth_b[y : y + h, x : x + w]
            K[0, 2] -= x
            K[1, 2] -= y
        flow, valid = exact_flow(depth_a, seq.poses[a], seq.poses[b], K, depth_j=depth_b)
        flow, valid = _resize_flow(flow, valid, self.input_size)
        prev, cur = self._frames(s, a, b)
        return self._item(prev, cur, flow, valid)


class PseudoLabelFlowPairs(_FlowPairs):
    """Pairs labelled by a teacher flow (TV-L1) through a disk cache; no poses needed."""

    def __init__(
        self,
        sequences: Sequence,
        teacher: FlowCache,
        frame_stride: int = 4,
        input_size: tuple[int, int] = (224, 224),
        crop: CropSpec | None = None,
    ) -> None:
        super().__init__(sequences, frame_stride, input_size, crop, need_valid_poses=False)
        self.teacher = teacher

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        s, a, b = self.pairs[index]
        prev, cur = self._frames(s, a, b)
        flow = self.teacher.estimate(_uint8(prev), _uint8(cur))
        return self._item(prev, cur, flow, np.ones(flow.shape[:2], dtype=bool))


def _uint8(image: NDArray[np.float32]) -> NDArray[np.uint8]:
    return np.ascontiguousarray((image.transpose(1, 2, 0) * 255.0).round().astype(np.uint8))


def held_out_split(dataset: _FlowPairs, fraction: float) -> tuple[list[int], list[int]]:
    """(training indices, held-out indices) of ``dataset``'s pairs, split in time per sequence:
    a sequence's last ``fraction`` of frames (at least one pair's span) is held out; a pair is
    training when both frames precede that tail, held out when both lie in it, and dropped when
    it straddles the boundary, so no frame is seen in both. ValueError when either side is
    empty (the message gives the counts)."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"held-out fraction must be in (0, 1), got {fraction}")
    starts = [
        min(len(seq) - 1 - dataset.frame_stride, int(np.floor(len(seq) * (1.0 - fraction))))
        for seq in dataset.sequences
    ]
    train, held_out = [], []
    for index, (s, a, b) in enumerate(dataset.pairs):
        if b < starts[s]:
            train.append(index)
        elif a >= starts[s]:
            held_out.append(index)
    if not train or not held_out:
        frames = ", ".join(str(len(seq)) for seq in dataset.sequences)
        raise ValueError(
            f"splitting the last {fraction:.0%} of each sequence ({frames} frames) off at frame "
            f"stride {dataset.frame_stride} leaves {len(train)} training and {len(held_out)} "
            "held-out pairs; both need at least one (give more frames or another fraction)"
        )
    return train, held_out


@dataclass
class FlowTrainConfig:
    """Settings of the flow loop (lr per Adam step; decay per epoch; seconds)."""

    epochs: int = 20
    batch_size: int = 8
    lr: float = 1e-4
    lr_decay: float = 0.98
    seed: int = 0
    workers: int = 0
    steps_per_epoch: int | None = None
    time_limit_s: float | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or not 0 < self.lr_decay <= 1:
            raise ValueError(f"FlowTrainConfig: invalid settings {asdict(self)}")


@dataclass
class FlowTrainResult:
    """Summary of a flow run: epochs, wall time, per-epoch rows, best validation EPE."""

    epochs_completed: int
    wall_time_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    best_epe_px: float | None = None
    best_epoch: int | None = None
    """The epoch ``flow_best.pt`` holds (lowest validation EPE, or training loss without
    validation data)."""
    last_checkpoint: Path | None = None
    best_checkpoint: Path | None = None


def end_point_error(net: FastFlowNet, dataset: Dataset, batch_size: int = 8) -> float:
    """Mean end-point error (pixels at input size) of ``net`` over the valid pixels."""
    was_training = net.training
    net.eval()
    total, count = 0.0, 0
    device = next(net.parameters()).device
    with torch.inference_mode():
        for batch in DataLoader(dataset, batch_size=batch_size):
            pred = net.estimate(batch["prev"].to(device), batch["cur"].to(device)).cpu()
            error = torch.linalg.vector_norm(pred - batch["flow"], dim=1)
            mask = batch["valid"]
            total += float(error[mask].sum())
            count += int(mask.sum())
    net.train(was_training)
    return total / max(count, 1)


def save_flow_checkpoint(path: Path, net: FastFlowNet, metadata: dict[str, Any]) -> None:
    """Write ``{"format", "state_dict", "metadata"}`` atomically to ``path``."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(
            {"format": FLOW_FORMAT, "state_dict": net.state_dict(), "metadata": metadata}, tmp
        )
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_log(out_dir: Path, rows: list[dict[str, float]]) -> None:
    with open(out_dir / "flow_log.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=FLOW_LOG_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: "" if row.get(k) is None else f"{row[k]:.9g}" for k in FLOW_LOG_COLUMNS}
            )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    epochs = [r["epoch"] for r in rows]
    ax.plot(epochs, [r["train_loss"] for r in rows], label="train loss (multi-scale)")
    if any(r.get("val_epe_px") is not None for r in rows):
        twin = ax.twinx()
        points = [(r["epoch"], r["val_epe_px"]) for r in rows if r.get("val_epe_px") is not None]
        twin.plot(*zip(*points, strict=True), color="tab:red", label="validation EPE [px]")
        twin.set_ylabel("EPE [px]")
        twin.legend(loc="upper center")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out_dir / "flow_curves.png")
    plt.close(fig)


def train_flow(
    net: FastFlowNet,
    dataset: Dataset,
    config: FlowTrainConfig,
    out_dir: str | Path,
    val_dataset: Dataset | None = None,
    metadata: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
) -> FlowTrainResult:
    """Train ``net`` with the multi-scale robust loss; checkpoints and logs in ``out_dir``."""
    if not isinstance(dataset, Sized):
        raise TypeError(f"train_flow: dataset must have a length, got {type(dataset).__name__}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(device)
    net.to(device).train()
    criterion = MultiScaleFlowLoss()
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, config.lr_decay)
    generator = torch.Generator().manual_seed(config.seed)
    history: list[dict[str, float]] = []
    best: float | None = None
    best_epoch: int | None = None
    start = time.perf_counter()
    last_path, best_path = out_dir / "flow_last.pt", out_dir / "flow_best.pt"
    for epoch in range(config.epochs):
        epoch_start = time.perf_counter()
        loader = DataLoader(
            dataset,
            batch_size=config.batch_size,
            shuffle=True,
            drop_last=len(dataset) >= config.batch_size,
            num_workers=config.workers,
            generator=generator,
        )
        steps = (
            len(loader)
            if config.steps_per_epoch is None
            else min(len(loader), config.steps_per_epoch)
        )
        total = 0.0
        bar = tqdm(
            total=steps,
            desc=f"flow epoch {epoch + 1}/{config.epochs}",
            unit="batch",
            disable=not config.progress,
            leave=False,
        )
        for step, batch in enumerate(loader):
            if step >= steps:
                break
            levels = net(batch["prev"].to(device), batch["cur"].to(device))
            loss = criterion(levels, batch["flow"].to(device), batch["valid"].to(device))
            if not torch.isfinite(loss):
                raise FloatingPointError(f"flow epoch {epoch + 1} step {step}: loss {loss.item()}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach())
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
            bar.update(1)
        bar.close()
        row: dict[str, float] = {
            "epoch": epoch + 1,
            "lr": optimizer.param_groups[0]["lr"],
            "train_loss": total / steps,
        }
        scheduler.step()
        if val_dataset is not None:
            row["val_epe_px"] = end_point_error(net, val_dataset, config.batch_size)
        row["epoch_s"] = time.perf_counter() - epoch_start
        history.append(row)
        wall = time.perf_counter() - start
        meta = {
            **(metadata or {}),
            "flow_train_config": asdict(config),
            "epochs_completed": epoch + 1,
            "wall_time_s": round(wall, 3),
            "history": history,
        }
        save_flow_checkpoint(last_path, net, meta)
        score = row.get("val_epe_px", row["train_loss"])
        if best is None or score < best:
            best, best_epoch = score, epoch + 1
            save_flow_checkpoint(best_path, net, meta)
        _write_log(out_dir, history)
        if config.time_limit_s is not None and wall >= config.time_limit_s:
            break
    return FlowTrainResult(
        epochs_completed=len(history),
        wall_time_s=time.perf_counter() - start,
        history=history,
        best_epe_px=best if val_dataset is not None else None,
        best_epoch=best_epoch,
        last_checkpoint=last_path,
        best_checkpoint=best_path,
    )
