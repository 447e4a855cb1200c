"""The pose-network training loop: the paper's recipe, validation, checkpoints, resume, logs.

Recipe defaults (paper, NOTES §2): Adam, lr 1e-3 decayed x0.98 per epoch, global batch 32,
stride k = 4, 500 epochs, the geometric loss with learnable weights (optimised with the net),
initial log-variances s_t = 0, s_q = -3. Translations are metres here; s_t = 0 in metres weights
translation errors ~1000x less than s_t = 0 in millimetres would (the NEPose unit), so short
runs should start s_t near ln(typical L1 in metres), e.g. ln(1e-3) = -6.91 (docs/training.md).

Per epoch: shuffled pairs (``DistributedSampler``; one code path for 1 process and torchrun,
see ``distributed``), forward + backward + Adam step per batch, then (rank 0, every
``val_every`` epochs) validation with the paper's metrics by running the same ``Tracker`` the
node and ``remote evaluate`` use over each validation sequence. Checkpoints: ``last.pt`` every
epoch and ``best.pt`` when the chosen validation metric improves, both through
``remote_core.models.checkpoint`` with the model config and the training metadata; ``last.pt``
also carries the optimiser, scheduler and loss state so ``resume`` continues exactly where it
stopped (randomness is a function of (seed, epoch), no RNG state needs saving).
"""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from remote_core.evaluate import evaluate_sequences
from remote_core.keyframes import KeyframeRule
from remote_core.losses import GeometricLoss
from remote_core.models.checkpoint import save_checkpoint
from remote_core.models.remote import PoseNet
from remote_core.train.distributed import (
    DistContext,
    barrier,
    mean_over_ranks,
    wrap_ddp,
)
from remote_core.train.logs import write_csv, write_curves
from remote_core.train.pairs import PairDataset

#: Validation figures the best checkpoint can be chosen by (means over the validation set).
BEST_METRICS = ("ATE", "RTE", "ROT", "loss")


@dataclass
class TrainConfig:
    """Everything the loop needs besides model and data (units: seconds, metres)."""

    epochs: int = 500
    batch_size: int = 32
    lr: float = 1e-3
    lr_decay: float = 0.98
    adam_eps: float = 1e-8
    loss_init_s_t: float = 0.0
    loss_init_s_q: float = -3.0
    frame_stride: int = 4
    keyframe_motion_px: float = 0.0
    """The keyframe rule the checkpoint is tracked with (`remote_core.keyframes`; 0: the fixed
    stride); training samples its pair spacings (`KeyframeRule.training_spans`)."""
    keyframe_max_span: int = 16
    seed: int = 0
    workers: int = 0
    steps_per_epoch: int | None = None
    val_every: int = 1
    best_metric: str = "ATE"
    bf16: bool = False
    sync_batchnorm: bool = False
    freeze_batchnorm: bool = False
    grad_clip: float | None = None
    time_limit_s: float | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        checks = {
            "epochs": self.epochs >= 1,
            "batch_size": self.batch_size >= 1,
            "lr": self.lr > 0,
            "lr_decay": 0 < self.lr_decay <= 1,
            "adam_eps": self.adam_eps > 0,
            "frame_stride": self.frame_stride >= 1,
            "workers": self.workers >= 0,
            "steps_per_epoch": self.steps_per_epoch is None or self.steps_per_epoch >= 1,
            "val_every": self.val_every >= 1,
            "best_metric": self.best_metric in BEST_METRICS,
            "grad_clip": self.grad_clip is None or self.grad_clip > 0,
            "time_limit_s": self.time_limit_s is None or self.time_limit_s > 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            name = bad[0]
            raise ValueError(f"TrainConfig.{name}: invalid value {getattr(self, name)!r}")
        try:
            self.keyframe_rule()
        except ValueError as exc:
            raise ValueError(f"TrainConfig: {exc}") from None

    def keyframe_rule(self) -> KeyframeRule:
        """The keyframe rule of ``frame_stride``, ``keyframe_motion_px``, ``keyframe_max_span``."""
        return KeyframeRule(self.frame_stride, self.keyframe_motion_px, self.keyframe_max_span)


@dataclass
class TrainResult:
    """What a finished ``fit`` reports (rank 0 has the paths and metrics)."""

    epochs_completed: int
    wall_time_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    best_value: float | None = None
    best_epoch: int | None = None
    last_checkpoint: Path | None = None
    best_checkpoint: Path | None = None


class PoseTrainingStep(nn.Module):
    """Model + geometric loss in one module, so DDP averages the gradients of both."""

    def __init__(self, model: PoseNet, criterion: GeometricLoss) -> None:
        super().__init__()
        self.model = model
        self.criterion = criterion

    def forward(
        self, prev: torch.Tensor, cur: torch.Tensor, target: torch.Tensor, flow: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Loss (scalar) and the predictions [B, 7] for one batch."""
        pred = self.model(prev, cur, flow)
        return self.criterion(pred.float(), target), pred


PACKAGE_DIRS = ("remote_core", "msg_bridge", "remote_ros")
"""The code of the repository whose untracked files make a checkout dirty (`git_provenance`)."""


def _git(where: Path, *args: str) -> str | None:
    """stdout of ``git args`` run in ``where``; None when git fails or is missing."""
    try:
        out = subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_provenance(path: Path | None = None) -> dict[str, Any]:
    """Where the code that trains comes from: ``git_rev`` (``git rev-parse HEAD`` of the
    repository holding ``path``, default this file) and ``git_dirty``: True when that checkout
    differs from the revision, i.e. a tracked file is modified, staged or deleted anywhere in
    the repository, or an untracked (and not ignored) file lies in one of `PACKAGE_DIRS` (new
    code that could have run); untracked files elsewhere (runs, data, notes) do not count. Both
    None outside a git checkout or without git."""
    where = Path(path or __file__).resolve().parent
    revision = _git(where, "rev-parse", "HEAD")
    status = _git(where, "status", "--porcelain=v1", "--untracked-files=all")
    if revision is None or status is None:
        return {"git_rev": None, "git_dirty": None}
    dirty = False
    for line in status.splitlines():
        code, name = line[:2], line[3:]
        if code != "??" or name.split("/", 1)[0] in PACKAGE_DIRS:
            dirty = True
            break
    return {"git_rev": revision.strip() or None, "git_dirty": dirty}


PROVENANCE_KEYS = (
    "data", "val", "init", "flow_weights", "flow_provenance", "shared_weights", "train_config",
    "epochs_completed", "best", "wall_time_s", "git_rev", "git_dirty", "output_calibration",
    "init_provenance",
)  # fmt: skip
"""The metadata keys that say how a checkpoint was made (`training_provenance`)."""


def training_provenance(metadata: Mapping[str, Any]) -> dict[str, Any]:
    """How the checkpoint with ``metadata`` was made, for one trained from it (``--init``): its
    data specs (with their seeds), validation data, own init, flow / shared weights, loop
    settings, epochs, git revision, output calibration and its own ``init_provenance``, so a
    chain of runs keeps every stage's recipe."""
    return {key: metadata[key] for key in PROVENANCE_KEYS if key in metadata}


def _batchnorm_to_eval(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.eval()


class Trainer:
    """Trains ``model`` on ``train_set`` and validates on ``val_sequences``.

    ``metadata`` (data specs and anything else a reader of the checkpoint should know) is
    stored in every checkpoint beside the loop's own entries. ``resume_state`` is the
    ``metadata["resume"]`` of a ``last.pt`` to continue from (the model passed in must carry
    that checkpoint's weights). ``frozen`` modules (e.g. the FastFlowNet, see
    ``recipe.freeze_modules``) are kept in eval mode while the rest trains. ``code_provenance``
    is `git_provenance` as the command started (None: taken now, when the data are ready).
    """

    def __init__(
        self,
        model: PoseNet,
        train_set: PairDataset,
        val_sequences: Sequence,
        config: TrainConfig,
        out_dir: str | Path,
        ctx: DistContext | None = None,
        metadata: dict[str, Any] | None = None,
        resume_state: dict[str, Any] | None = None,
        frozen: Sequence[nn.Module] = (),
        code_provenance: dict[str, Any] | None = None,
        validation_options: Mapping[str, Any] | None = None,
    ) -> None:
        """``validation_options``: TrackerOptions fields for the validation tracker on top of
        the training stride and crop (e.g. ``{"fusion": False}`` to score the network alone)."""
        self.config = config
        self.validation_options = dict(validation_options or {})
        self.ctx = ctx or DistContext()
        if config.batch_size % self.ctx.world_size:
            raise ValueError(
                f"batch size {config.batch_size} is not divisible by the {self.ctx.world_size} "
                "processes (the batch size is global)"
            )
        self.out_dir = Path(out_dir)
        self.train_set = train_set
        self.val_sequences = list(val_sequences)
        self.metadata = dict(metadata or {})
        # The code that trains is the checkout's as the run starts (commits made while it runs
        # do not change the process).
        self.code_provenance = (
            git_provenance() if code_provenance is None else dict(code_provenance)
        )
        self.model = model
        self.frozen = list(frozen)
        self.criterion = GeometricLoss(config.loss_init_s_t, config.loss_init_s_q)
        self.step_module = wrap_ddp(
            PoseTrainingStep(model, self.criterion), self.ctx, config.sync_batchnorm
        )
        trainable = [p for p in self.step_module.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(trainable, lr=config.lr, eps=config.adam_eps)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, config.lr_decay)
        self.history: list[dict[str, float]] = []
        self.start_epoch = 0
        self.wall_time_s = 0.0
        self.best_value: float | None = None
        self.best_epoch: int | None = None
        if resume_state is not None:
            self._load_resume_state(resume_state)

    # -- state ---------------------------------------------------------------------------

    def _load_resume_state(self, state: dict[str, Any]) -> None:
        self.criterion.load_state_dict(state["criterion"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.start_epoch = int(state["epochs_completed"])
        self.wall_time_s = float(state["wall_time_s"])
        self.best_value = state.get("best_value")
        self.best_epoch = state.get("best_epoch")
        self.history = [dict(row) for row in state.get("history", [])]

    def _resume_state(self, epochs_completed: int) -> dict[str, Any]:
        return {
            "criterion": self.criterion.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epochs_completed": epochs_completed,
            "wall_time_s": self.wall_time_s,
            "best_value": self.best_value,
            "best_epoch": self.best_epoch,
            "history": [dict(row) for row in self.history],
        }

    def _tracking_metadata(self) -> dict[str, Any]:
        """The metadata that sets a tracker's preprocessing (`remote_core.tracker_options`):
        the training stride, keyframe rule and crop (a list, ``"center"`` or None), so
        validation, the node and ``remote evaluate`` cut and pair frames as training did."""
        crop = self.train_set.crop
        listed = crop if crop is None or isinstance(crop, str) else [int(v) for v in crop]
        rule = self.config.keyframe_rule()
        return {
            "frame_stride": rule.stride,
            "crop": listed,
            "keyframe_motion_px": rule.motion_px,
            "keyframe_max_span": rule.max_span,
        }

    def _checkpoint_metadata(self, epochs_completed: int, metrics: dict | None) -> dict[str, Any]:
        return {
            **self.metadata,
            "train_config": asdict(self.config),
            **self._tracking_metadata(),
            "epochs_completed": epochs_completed,
            "wall_time_s": round(self.wall_time_s, 3),
            "world_size": self.ctx.world_size,
            "train_pairs": len(self.train_set),
            **self.code_provenance,
            "torch_version": str(torch.__version__),
            "metrics": metrics,
            "best": {
                "metric": self.config.best_metric,
                "value": self.best_value,
                "epoch": self.best_epoch,
            },
        }

    # -- one epoch -----------------------------------------------------------------------

    def _loader(self, epoch: int) -> DataLoader:
        sampler: DistributedSampler[int] = DistributedSampler(
            self.train_set,
            num_replicas=self.ctx.world_size,
            rank=self.ctx.rank,
            shuffle=True,
            seed=self.config.seed,
            drop_last=True,
        )
        sampler.set_epoch(epoch)
        self.train_set.set_epoch(epoch)
        local_batch = self.config.batch_size // self.ctx.world_size
        return DataLoader(
            self.train_set,
            batch_size=local_batch,
            sampler=sampler,
            num_workers=self.config.workers,
            drop_last=True,
            pin_memory=self.ctx.device.type == "cuda",
        )

    def _autocast(self):
        if not self.config.bf16:
            return nullcontext()
        return torch.autocast(device_type=self.ctx.device.type, dtype=torch.bfloat16)

    def train_epoch(self, epoch: int) -> dict[str, float]:
        """One pass over the training pairs; returns mean loss figures and throughput."""
        self.step_module.train()
        for module in self.frozen:
            module.eval()
        if self.config.freeze_batchnorm:
            _batchnorm_to_eval(self.step_module)
        loader = self._loader(epoch)
        steps = len(loader)
        if self.config.steps_per_epoch is not None:
            steps = min(steps, self.config.steps_per_epoch)
        if steps == 0:
            raise ValueError(
                f"{len(self.train_set)} training pairs make no full batch of "
                f"{self.config.batch_size}; lower --batch-size or add data"
            )
        sums = {"train_loss": 0.0, "train_trans_l1_m": 0.0, "train_rot_log_l1": 0.0}
        start = time.perf_counter()
        bar = tqdm(
            total=steps,
            desc=f"epoch {epoch + 1}/{self.config.epochs}",
            unit="batch",
            disable=not (self.config.progress and self.ctx.is_main),
            leave=False,
        )
        for step, batch in enumerate(loader):
            if step >= steps:
                break
            batch = {k: v.to(self.ctx.device, non_blocking=True) for k, v in batch.items()}
            with self._autocast():
                loss, pred = self.step_module(
                    batch["prev"], batch["cur"], batch["target"], batch.get("flow")
                )
            if not torch.isfinite(loss):
                raise FloatingPointError(f"epoch {epoch + 1} step {step}: loss is {loss.item()}")
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.config.grad_clip is not None:
                nn.utils.clip_grad_norm_(self.step_module.parameters(), self.config.grad_clip)
            self.optimizer.step()
            with torch.no_grad():
                trans_l1, rot_l1 = self.criterion.errors(pred.float(), batch["target"])
            sums["train_loss"] += float(loss.detach())
            sums["train_trans_l1_m"] += float(trans_l1)
            sums["train_rot_log_l1"] += float(rot_l1)
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
            bar.update(1)
        bar.close()
        elapsed = time.perf_counter() - start
        figures = mean_over_ranks({k: v / steps for k, v in sums.items()}, self.ctx)
        figures["samples_per_s"] = steps * self.config.batch_size / elapsed
        return figures

    def validate(self) -> dict[str, float]:
        """Paper metrics over the validation sequences through the Tracker (rank 0 only)."""
        model = self.model  # the module step_module wraps, not a copy
        was_training = model.training
        model.eval()
        try:
            summary = evaluate_sequences(
                model,
                self.val_sequences,
                self.criterion,
                metadata=self._tracking_metadata(),
                **self.validation_options,
            )
        finally:
            model.train(was_training)
        return summary

    # -- the run -------------------------------------------------------------------------

    def fit(self) -> TrainResult:
        """Train from ``start_epoch`` to ``config.epochs``; checkpoints and logs on rank 0."""
        cfg = self.config
        if self.ctx.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        last_path = self.out_dir / "last.pt"
        best_path = self.out_dir / "best.pt"
        epochs_done = self.start_epoch
        run_start = time.perf_counter()
        wall_at_start = self.wall_time_s
        for epoch in range(self.start_epoch, cfg.epochs):
            epoch_start = time.perf_counter()
            row: dict[str, float] = {"epoch": epoch + 1, "lr": self.optimizer.param_groups[0]["lr"]}
            row.update(self.train_epoch(epoch))
            weights = self.criterion.weights()
            row["loss_s_t"] = weights["translation_log_var"]
            row["loss_s_q"] = weights["rotation_log_var"]
            self.scheduler.step()
            metrics = None
            validate = self.val_sequences and (
                (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs
            )
            if validate and self.ctx.is_main:
                metrics = self.validate()
                row.update({f"val_{k}": v for k, v in metrics.items()})
            row["epoch_s"] = time.perf_counter() - epoch_start
            self.wall_time_s = wall_at_start + time.perf_counter() - run_start
            epochs_done = epoch + 1
            if self.ctx.is_main:
                self.history.append(row)
                improved = self._update_best(metrics, epochs_done)
                self._write_outputs(epochs_done, metrics, improved, last_path, best_path)
            barrier(self.ctx)
            if (
                cfg.time_limit_s is not None
                and self.wall_time_s - wall_at_start >= cfg.time_limit_s
            ):
                break
        return TrainResult(
            epochs_completed=epochs_done,
            wall_time_s=self.wall_time_s,
            history=self.history,
            best_value=self.best_value,
            best_epoch=self.best_epoch,
            last_checkpoint=last_path if self.ctx.is_main else None,
            best_checkpoint=best_path if self.ctx.is_main and best_path.exists() else None,
        )

    def _update_best(self, metrics: dict[str, float] | None, epochs_done: int) -> bool:
        if metrics is None:
            return False
        key = "loss" if self.config.best_metric == "loss" else f"{self.config.best_metric}_m"
        key = {"ROT_m": "ROT_deg"}.get(key, key)
        value = metrics.get(key)
        if value is None or not math.isfinite(value):
            return False
        if self.best_value is None or value < self.best_value:
            self.best_value, self.best_epoch = float(value), epochs_done
            return True
        return False

    def _write_outputs(
        self,
        epochs_done: int,
        metrics: dict[str, float] | None,
        improved: bool,
        last_path: Path,
        best_path: Path,
    ) -> None:
        model = self.model
        metadata = self._checkpoint_metadata(epochs_done, metrics)
        save_checkpoint(last_path, model, {**metadata, "resume": self._resume_state(epochs_done)})
        if improved:
            save_checkpoint(best_path, model, metadata)
        write_csv(self.out_dir / "log.csv", self.history)
        write_curves(self.out_dir, self.history)


def seed_everything(seed: int) -> None:
    """Seed torch and numpy's global generators (model init, dropout)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
