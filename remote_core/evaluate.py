"""Offline evaluation core: run the Tracker over a Sequence and score it with the paper's metrics.

The very ``remote_core.tracker.Tracker`` the ROS node runs turns the sequence's frames and stamps
into poses, so ``remote evaluate``, validation during training and the benchmark all report
poses the node would have published. The tracker starts at the ground-truth pose of the first
frame with valid ground truth (the paper's "known initial pose") and frames before it are
skipped. Scored frames: those the tracker gives a pose estimate for (INITIALIZED / TRACKING,
i.e. frames 0, k, 2k, ... on a clean stream) that have valid ground truth; frames it re-anchors
on or loses are counted, not scored. Metrics come from ``remote_core.metrics.evaluate_trajectory``
(the same function and JSON keys as ``remote metrics``).

``no_motion`` is the "no motion" reference: every keyframe keeps the initial pose.
`prior_report` scores the priors beside it on the same frames: "constant velocity" (the
checkpoint's training ``motion_prior`` applied at every pair) and "online constant velocity"
(the tracker's own filter prior, `remote_core.fusion`, from its past pairs), with the ratios of
the tracker's means to the better prior per metric, the label-free checks and the calibration
of the fused covariance.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from remote_core.covariance_report import covariance_report
from remote_core.geometry import pose_to_vec, relative_pose
from remote_core.metrics import MetricsError, compute_errors, summarize_errors
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.pipeline import answers
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker
from remote_core.tracker_options import TrackerOptions

if TYPE_CHECKING:
    from remote_core.models.remote import PoseNet


class EvaluationError(ValueError):
    """A sequence cannot be evaluated (no valid ground truth, too few tracked frames)."""


@dataclass
class Trajectory:
    """Poses at the scored frames of one sequence (T_world_cam [M, 4, 4], metres).

    ``indices`` are frame indices into the sequence, ``stamps_ns`` their stamps;
    ``states`` counts the tracker's answers by state over the whole run.
    """

    name: str
    indices: NDArray[np.int64]
    stamps_ns: NDArray[np.int64]
    estimate: NDArray[np.float64]
    ground_truth: NDArray[np.float64]
    states: dict[str, int] = field(default_factory=dict)
    relative_estimates: list[tuple[int, int, NDArray[np.float64]]] = field(default_factory=list)
    unreadable: list[tuple[int, str]] = field(default_factory=list)
    """(frame index, reason) of the frames that could not be read and were skipped."""
    prior_estimates: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    """Prior name -> its poses [M, 4, 4] at the scored frames, chained along the tracker's
    pairs: ``constant_velocity`` (when the tracker has a training prior) and
    ``online_constant_velocity``."""
    pair_checks: list[dict[str, Any]] = field(default_factory=list)
    """Per tracked pair: ``anchor``, ``frame`` (indices), ``image_ratio``, ``image_motion_px``
    (median measured motion, pixels at the network input), ``consistency``
    (None or [translation, rotation deg]), ``motion`` and ``variance`` [6] (the chained pair's
    and its variance, None without one), ``pose_covariance`` [6, 6] (the published pose
    covariance after the pair, None without one)."""

    def metrics(self, protocol: str = "paper") -> dict:
        """The metrics JSON document (``remote_core.metrics``) of this trajectory."""
        return summarize_errors(self.errors(protocol))

    def errors(self, protocol: str = "paper"):
        """Per-frame and per-pair errors (``remote_core.metrics.TrajectoryErrors``)."""
        try:
            return compute_errors(self.stamps_ns, self.ground_truth, self.estimate, protocol)
        except MetricsError as exc:
            raise EvaluationError(f"sequence {self.name!r}: {exc}") from exc


def _first_valid(seq) -> int:
    valid = np.flatnonzero(np.asarray(seq.valid, dtype=bool))
    if valid.size == 0:
        raise EvaluationError(f"sequence {seq.name!r}: no frame has a valid ground-truth pose")
    return int(valid[0])


def track_sequence(
    tracker: Tracker,
    seq,
    unreadable: tuple[type[Exception], ...] = (),
    workers: int = 1,
) -> Trajectory:
    """Push every frame of ``seq`` (from its first frame with valid GT) through ``tracker``.

    A frame whose read raises one of ``unreadable`` (e.g. a bag's undecodable image) is skipped
    as the node skips a bad message: the tracker never sees it, its anchor stays, and the frame
    is listed in ``Trajectory.unreadable`` with the reason. ``workers`` > 1 runs that many pairs
    at once (`remote_core.pipeline.answers`: the same poses, one engine thread per worker)."""
    start = _first_valid(seq)
    gt = np.asarray(seq.poses, dtype=np.float64)
    valid = np.asarray(seq.valid, dtype=bool)
    stamps = np.asarray(seq.stamps_ns, dtype=np.int64)
    index_of_stamp = {int(s): i for i, s in enumerate(stamps)}
    tracker.reset(initial_pose=gt[start])
    indices, poses, relatives = [], [], []
    skipped: list[tuple[int, str]] = []
    states: Counter[str] = Counter()
    read: list[int] = []
    """Frame index of each frame handed to the tracker."""
    training_prior = tracker.motion_filter.training_prior
    chains = {"online_constant_velocity": gt[start].copy()}
    if training_prior is not None:
        chains["constant_velocity"] = gt[start].copy()
    prior_poses: dict[str, list[NDArray[np.float64]]] = {name: [] for name in chains}
    checks: list[dict[str, Any]] = []

    def frames() -> Iterator[tuple[NDArray[np.uint8], int]]:
        for i in range(start, len(seq)):
            try:
                rgb = seq.frame(i)
            except unreadable as exc:
                skipped.append((i, str(exc)))
                continue
            read.append(i)
            yield rgb, int(stamps[i])

    for position, answer in answers(tracker, frames(), workers):
        i = read[position]
        states[str(answer.state)] += 1
        if (
            answer.state == TrackState.TRACKING
            and answer.anchor_stamp_ns is not None
            and answer.relative is not None
        ):
            anchor = index_of_stamp[answer.anchor_stamp_ns]
            relatives.append((anchor, i, answer.relative))
            if answer.fusion is not None:
                prior = motion_to_pose(answer.fusion.prior_motion)
                chains["online_constant_velocity"] = chains["online_constant_velocity"] @ prior
            if training_prior is not None:
                step = training_prior.relative_pose(i - anchor)
                chains["constant_velocity"] = chains["constant_velocity"] @ step
            variance = None
            if answer.fusion is not None and tracker.fusion:
                variance = answer.fusion.variance.tolist()
            elif answer.fusion is not None and answer.fusion.network_variance is not None:
                variance = answer.fusion.network_variance.tolist()
            checks.append(
                {
                    "anchor": anchor,
                    "frame": i,
                    "image_ratio": answer.image_ratio,
                    "image_motion_px": answer.image_motion_px,
                    "consistency": answer.consistency,
                    "motion": pose_to_motion(answer.relative).tolist(),
                    "variance": variance,
                    "pose_covariance": (
                        None if answer.covariance is None else answer.covariance.tolist()
                    ),
                }
            )
        if answer.is_estimate and valid[i]:
            indices.append(i)
            poses.append(answer.pose)
            for name, pose in chains.items():
                prior_poses[name].append(pose.copy())
    idx = np.asarray(indices, dtype=np.int64)
    return Trajectory(
        name=seq.name,
        indices=idx,
        stamps_ns=stamps[idx],
        estimate=np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
        ground_truth=gt[idx],
        states=dict(states),
        relative_estimates=relatives,
        unreadable=skipped,
        prior_estimates={
            name: np.asarray(values, dtype=np.float64).reshape(-1, 4, 4)
            for name, values in prior_poses.items()
        },
        pair_checks=checks,
    )


def no_motion(seq, frame_stride: int) -> Trajectory:
    """The "no motion" reference: the first valid GT pose held at frames start, start + k, ..."""
    start = _first_valid(seq)
    valid = np.asarray(seq.valid, dtype=bool)
    idx = np.arange(start, len(seq), frame_stride)
    idx = idx[valid[idx]]
    gt = np.asarray(seq.poses, dtype=np.float64)
    return Trajectory(
        name=seq.name,
        indices=idx,
        stamps_ns=np.asarray(seq.stamps_ns, dtype=np.int64)[idx],
        estimate=np.repeat(gt[start][None], len(idx), axis=0),
        ground_truth=gt[idx],
    )


def held_still(trajectory: Trajectory) -> Trajectory:
    """The "no motion" reference on ``trajectory``'s own scored frames: every estimate at the
    first scored frame's ground-truth pose (the initial pose), no relative estimates."""
    still = np.repeat(trajectory.ground_truth[:1], len(trajectory.indices), axis=0)
    return replace(trajectory, estimate=still, relative_estimates=[])


def relative_loss(trajectory: Trajectory, seq, criterion: torch.nn.Module) -> float | None:
    """``criterion`` (e.g. GeometricLoss) over the tracked pairs' relative poses, or None."""
    gt = np.asarray(seq.poses, dtype=np.float64)
    valid = np.asarray(seq.valid, dtype=bool)
    pred, target = [], []
    for a, b, rel in trajectory.relative_estimates:
        if valid[a] and valid[b]:
            pred.append(pose_to_vec(rel))
            target.append(pose_to_vec(relative_pose(gt[a], gt[b])))
    if not pred:
        return None
    with torch.no_grad():
        value = criterion(
            torch.tensor(np.asarray(pred), dtype=torch.float32),
            torch.tensor(np.asarray(target), dtype=torch.float32),
        )
    return float(value)


def evaluate_sequences(
    model: PoseNet,
    sequences: Sequence,
    criterion: torch.nn.Module | None = None,
    *,
    metadata: Mapping[str, Any] | None = None,
    **overrides: Any,
) -> dict[str, float]:
    """Validation summary of ``model`` over ``sequences`` (paper protocol).

    The tracker's options are `TrackerOptions.resolve` of ``metadata`` (checkpoint metadata,
    e.g. the training run's ``frame_stride`` and ``crop``) and ``overrides`` (TrackerOptions
    fields, None: not given). Returns means weighted by scored frames (ATE, CE, DE) or pairs
    (RTE, ROT) over all sequences: ``ATE_m``, ``RTE_m`` (metres), ``ROT_deg``, ``DE_deg``
    (degrees), ``CE``; ``loss`` (the criterion on the tracked relative poses) when
    ``criterion`` is given.
    """
    device = next(model.parameters()).device
    options = TrackerOptions.resolve(metadata, overrides, model=model)
    tracker = options.build(model, device=device)
    sums: Counter[str] = Counter()
    losses = []
    for seq in sequences:
        trajectory = track_sequence(tracker, seq)
        errors = trajectory.errors()
        frames, pairs = len(errors.ate), len(errors.rte)
        sums["frames"] += frames
        sums["pairs"] += pairs
        sums["ATE_m"] += errors.ate.sum()
        sums["CE"] += errors.ce.sum()
        sums["DE_deg"] += errors.de.sum()
        sums["RTE_m"] += errors.rte.sum()
        sums["ROT_deg"] += errors.rot.sum()
        if criterion is not None:
            loss = relative_loss(trajectory, seq, criterion)
            if loss is not None:
                losses.append((loss, pairs))
    summary = {key: float(sums[key] / sums["frames"]) for key in ("ATE_m", "CE", "DE_deg")} | {
        key: float(sums[key] / sums["pairs"]) for key in ("RTE_m", "ROT_deg")
    }
    if losses:
        summary["loss"] = float(sum(v * n for v, n in losses) / max(sum(n for _, n in losses), 1))
    return summary


PRIOR_NAMES = ("no_motion", "constant_velocity", "online_constant_velocity")
"""The priors `prior_report` scores, in order."""
SCORED = ("ATE", "RTE", "ROT")


def _finite(value: float | None) -> float | None:
    """``value`` for JSON: None where it is not a finite number."""
    return None if value is None or not math.isfinite(value) else float(value)


def prior_report(trajectory: Trajectory, seq, protocol: str = "paper") -> dict[str, Any]:
    """The priors beside the tracker on its scored frames, the label-free checks and the
    covariance's calibration, as a JSON-ready dict:

    - ``priors``: name -> ``{ATE, RTE, ROT}`` means (m, m, deg) or ``{"missing": why}``;
    - ``best_prior``: metric -> ``{name, mean}``, the better prior per metric;
    - ``ratio_to_best_prior``: metric -> tracker mean / best prior's mean;
    - ``label_free``: medians over the pairs of the image-check ratio (below 1: the predictions
      explain the measured flow) and of the self-consistency disagreement, with counts;
    - ``covariance``: per component, the mean square of the pairs' and of the poses' normalised
      errors (error / published std; 1 when calibrated, `remote_core.covariance_report`),
      ``None`` where none had a variance.
    """
    model = trajectory.metrics(protocol)
    priors: dict[str, dict[str, Any]] = {}
    for name in PRIOR_NAMES:
        if name == "no_motion":
            reference = held_still(trajectory)
        elif name in trajectory.prior_estimates:
            reference = replace(trajectory, estimate=trajectory.prior_estimates[name])
        else:
            why = (
                "the checkpoint has no motion_prior metadata (trained before `remote train` "
                "stored it)"
                if name == "constant_velocity"
                else "the tracker gave no fused pairs"
            )
            priors[name] = {"missing": why}
            continue
        metrics = reference.metrics(protocol)
        priors[name] = {key: float(metrics[key]["mean"]) for key in SCORED}
    best: dict[str, dict[str, Any]] = {}
    ratios: dict[str, float | None] = {}
    for key in SCORED:
        scored = [(values[key], name) for name, values in priors.items() if key in values]
        mean, name = min(scored)
        best[key] = {"name": name, "mean": mean}
        ratios[key] = _finite(model[key]["mean"] / mean) if mean > 0 else None
    return {
        "priors": priors,
        "best_prior": best,
        "ratio_to_best_prior": ratios,
        "label_free": _label_free(trajectory.pair_checks),
        "covariance": covariance_report(trajectory, seq),
    }


def _label_free(checks: list[dict[str, Any]]) -> dict[str, Any]:
    ratios = [c["image_ratio"] for c in checks if math.isfinite(c["image_ratio"])]
    agreement = [c["consistency"] for c in checks if c["consistency"] is not None]
    translation = [t for t, _r in agreement if math.isfinite(t)]
    motion = [c["image_motion_px"] for c in checks if math.isfinite(c["image_motion_px"])]
    return {
        "image_ratio_median": _finite(float(np.median(ratios))) if ratios else None,
        "image_ratio_pairs": len(ratios),
        "image_motion_px_median": _finite(float(np.median(motion))) if motion else None,
        "image_unmatched_pairs": sum(c["image_ratio"] == math.inf for c in checks),
        "consistency_translation_median": (
            _finite(float(np.median(translation))) if translation else None
        ),
        "consistency_rotation_median_deg": (
            _finite(float(np.median([r for _t, r in agreement]))) if agreement else None
        ),
        "consistency_pairs": len(agreement),
    }


def format_prior_lines(report: dict[str, Any], unit_scale: float, unit: str) -> str:
    """The priors and ratios of `prior_report` as table lines (lengths in ``unit``)."""
    lines = [f"priors on the same frames (means; ATE, RTE in {unit}, ROT in deg)"]
    for name, values in report["priors"].items():
        if "missing" in values:
            lines.append(f"  {name}: missing ({values['missing']})")
            continue
        lines.append(
            f"  {name}: ATE {values['ATE'] * unit_scale:.4g}, "
            f"RTE {values['RTE'] * unit_scale:.4g}, ROT {values['ROT']:.4g}"
        )
    ratios = ", ".join(
        f"{key} {ratio:.3f} (x {report['best_prior'][key]['name']})"
        for key, ratio in report["ratio_to_best_prior"].items()
        if ratio is not None
    )
    lines.append(f"  ratio to the better prior: {ratios}")
    covariance = report["covariance"]
    for level, key in (("pairs", "normalised_error_variance"),
                       ("poses", "pose_normalised_error_variance")):  # fmt: skip
        if covariance[key] is not None:
            values = " ".join(
                f"{name} {v:.2f}" if v is not None else f"{name} -"
                for name, v in covariance[key].items()
            )
            lines.append(
                f"  covariance, {covariance[level]} {level}: mean square of error / std "
                f"(1: calibrated) {values}"
            )
    return "\n".join(lines)
