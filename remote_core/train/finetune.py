"""Fine-tuning on one labelled recording: the parts of `remote finetune` that need no ROS.

A labelled recording's poses are a tool's (an optical tracker's marker, a robot's flange),
T_world_tool. ``calibrate_camera_to_tool`` estimates X = T_tool_cam by hand-eye (AX = XB,
``remote_core.handeye``) from the labels and the base checkpoint's own relative motions;
``split_recording`` turns the labels into camera poses T_world_cam = T_world_tool @ X and cuts
the recording in time into a training head and a validation tail (``LabelledSpan`` views, no
frame copied). ``freeze_for_finetune`` fixes what a tiny real dataset must not move (the flow
network, the stem and first stages of both extractors). ``prior_comparison`` scores a tracked
trajectory against "no motion" and "constant velocity" (the mean relative motion of the
training head applied at every pair, ``remote_core.motion_prior``) on the same frames.
Poses: 4x4 float64, metres, camera optical frame; relative a->b = inv(T_a) @ T_b.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from torch import nn

from remote_core.data.sequence import Sequence
from remote_core.data.tool_frame import label_poses
from remote_core.evaluate import Trajectory, held_still
from remote_core.handeye import HandEyeCalibration, HandEyeError
from remote_core.motion_prior import MotionPrior, motion_to_pose
from remote_core.tracker import Tracker

RELAXED_ROTATION_STD_DEG = 10.0
"""The hand-eye's refusal limit on X's rotation 1-sigma (degrees) for a second try when the
strict one refuses: an X known to some degrees still beats none for fine-tuning."""

HAND_EYE_SPANS = (1, 4, 16)
"""Keyframe spans of the hand-eye pairs (``remote_core.handeye.span_pairs``)."""

FROZEN_EARLY_STAGES = 2
"""Stages of the shared extractor F_S (after its stem) kept fixed when fine-tuning."""


class LabelledSpan(Sequence):
    """Frames ``start`` .. ``stop - 1`` of ``base`` (any SequenceLike) with the poses ``poses``
    [stop - start, 4, 4] (T_world_cam, metres; NaN where not valid) in place of the base's."""

    def __init__(
        self, base: Any, start: int, stop: int, poses: ArrayLike, valid: ArrayLike, name: str
    ) -> None:
        super().__init__(
            name=name,
            stamps_ns=np.asarray(base.stamps_ns[start:stop], dtype=np.int64),
            poses=poses,
            valid=valid,
            K=base.K,
            native_unit=base.native_unit,
            source_format=str(getattr(base, "source_format", "unknown")),
            conversion=f"frames {start}-{stop - 1} of {base.name}, poses T_world_tool @ X",
            source_path=getattr(base, "source_path", None),
        )
        self._base = base
        self._start = int(start)

    def _read_frame(self, index: int) -> NDArray[np.uint8]:
        return self._base.frame(self._start + index)


def camera_poses(tool_poses: ArrayLike, camera_to_tool: ArrayLike) -> NDArray[np.float64]:
    """T_world_cam = T_world_tool @ X for every pose ([N, 4, 4]; NaN stays NaN)."""
    return np.asarray(tool_poses, dtype=np.float64) @ np.asarray(camera_to_tool, np.float64)


def split_recording(
    seq: Any, camera_to_tool: ArrayLike, val_fraction: float, frame_stride: int
) -> tuple[LabelledSpan, LabelledSpan]:
    """(training head, validation tail) of ``seq`` in camera poses T_world_tool @ X, the labels
    being ``remote_core.data.tool_frame.label_poses(seq)`` (a converted bag's own X is taken
    out first): the tail is the last
    ``val_fraction`` of the frames. ValueError naming the recording when either part has fewer
    than two valid poses ``frame_stride`` apart (nothing to train or to score)."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"validation fraction must be in (0, 1), got {val_fraction}")
    count = len(seq)
    split = math.floor(count * (1.0 - val_fraction))
    poses = camera_poses(label_poses(seq), camera_to_tool)
    valid = np.asarray(seq.valid, dtype=bool)
    parts = []
    for label, start, stop in (("train", 0, split), ("val", split, count)):
        ok = valid[start:stop]
        pairs = (
            int(np.sum(ok[frame_stride:] & ok[:-frame_stride]))
            if stop - start > frame_stride
            else 0
        )
        if pairs == 0:
            raise ValueError(
                f"{seq.name}: its {label} part (frames {start}-{stop - 1} of {count}, the last "
                f"{val_fraction:.0%} for validation) has no pair of valid poses {frame_stride} "
                "frames apart; record a longer sequence or change the validation fraction"
            )
        parts.append(LabelledSpan(seq, start, stop, poses[start:stop], ok, f"{seq.name}:{label}"))
    return parts[0], parts[1]


def calibrate_camera_to_tool(
    tracker: Tracker, seq: Any, source: str, spans: Iterable[int] = HAND_EYE_SPANS
) -> HandEyeCalibration:
    """Hand-eye X = T_tool_cam from ``seq``'s labels and the relative motions ``tracker``
    predicts on its frames over keyframe ``spans`` (``remote_core.calibrate.calibrate_sequence``,
    what `remote calibrate` runs). When the solver's default limit refuses, it tries again at
    ``RELAXED_ROTATION_STD_DEG``, then with no limit: a rough X (the result's
    ``rotation_std_deg`` says how well it is known) leaves the fine-tune a small misalignment to
    learn, where the identity would leave the whole camera-to-marker rotation (about 140 deg on
    the authors' rig; on the domain-shifted simulator case a rough X fine-tuned to 0.10x the
    no-motion ATE, the identity to 0.53x: docs/training.md). Raises
    ``remote_core.handeye.HandEyeError`` with the reason when even that fails (too few pairs,
    no finite motion)."""
    from remote_core.calibrate import calibrate_sequence

    for limit in (None, RELAXED_ROTATION_STD_DEG):
        try:
            if limit is None:
                return calibrate_sequence(seq, tracker, spans=tuple(spans), source=source)
            return calibrate_sequence(
                seq, tracker, spans=tuple(spans), source=source, max_rotation_std_deg=limit
            )
        except HandEyeError:
            continue
    return calibrate_sequence(
        seq, tracker, spans=tuple(spans), source=source, max_rotation_std_deg=math.inf
    )


def freeze_for_finetune(model: nn.Module) -> list[nn.Module]:
    """Stop gradients of what a tiny real dataset must not move: the built-in FastFlowNet, the
    stem and first ``FROZEN_EARLY_STAGES`` stages of F_S, and F_J's stem and first layer.
    Returns the frozen modules (for the training loop to keep in eval mode)."""
    from remote_core.train.recipe import flow_networks, freeze_modules

    frozen: list[nn.Module] = list(flow_networks(model))
    shared = getattr(model, "shared_extractor", None)
    if shared is not None:
        stem = getattr(shared, "stem", None)
        stages = list(getattr(shared, "stages", []))[:FROZEN_EARLY_STAGES]
        frozen += [module for module in (stem, *stages) if module is not None]
    joint = getattr(model, "joint_extractor", None)
    if joint is not None:
        frozen += [
            getattr(joint, name) for name in ("conv1", "bn1", "layer1") if hasattr(joint, name)
        ]
    freeze_modules(frozen)
    return frozen


def constant_velocity(trajectory: Trajectory, prior: MotionPrior) -> Trajectory:
    """The "constant velocity" reference on ``trajectory``'s scored frames: from the first
    ground-truth pose, the prior's mean relative motion (per ``prior.stride`` frames) applied
    over each gap between scored frames, scaled by gap / stride."""
    mean = np.concatenate([prior.translation_m, prior.rotation_vector_rad])
    poses = [trajectory.ground_truth[0]]
    for gap in np.diff(trajectory.indices):
        poses.append(poses[-1] @ motion_to_pose(mean * float(gap) / prior.stride))
    return replace(trajectory, estimate=np.asarray(poses), relative_estimates=[])


def _means(trajectory: Trajectory) -> dict[str, float]:
    errors = trajectory.errors()
    return {
        "ATE_m": float(errors.ate.mean()),
        "RTE_m": float(errors.rte.mean()),
        "ROT_deg": float(errors.rot.mean()),
    }


def prior_comparison(
    trajectory: Trajectory, prior: MotionPrior, constant_velocity_poses: ArrayLike | None = None
) -> dict[str, Any]:
    """Means of ATE / RTE (metres) and ROT (degrees) of ``trajectory`` and of "no motion" and
    "constant velocity" on the same frames, and the trajectory's ratio to each.
    ``constant_velocity_poses`` [M, 4, 4]: that prior's poses when it was chained in another
    frame and mapped to ``trajectory``'s (``LabelFrame.to_labels``); default: ``prior``
    chained from the first ground-truth pose in ``trajectory``'s frame."""
    model = _means(trajectory)
    if constant_velocity_poses is None:
        cv = constant_velocity(trajectory, prior)
    else:
        cv = replace(trajectory, estimate=np.asarray(constant_velocity_poses, dtype=np.float64))
    references = {
        "no_motion": _means(held_still(trajectory)),
        "constant_velocity": _means(cv),
    }
    ratios = {
        name: {key: model[key] / max(ref[key], 1e-12) for key in model}
        for name, ref in references.items()
    }
    return {"frames": len(trajectory.indices), "model": model, **references, "ratios": ratios}


def calibration_record(calibration: HandEyeCalibration | None, source: str) -> dict[str, Any]:
    """The metadata record of where X came from: the hand-eye result (X, scale, residuals,
    condition, pairs) or, without one, only ``source``."""
    if calibration is None:
        return {"source": source}
    return {
        "source": source,
        "camera_to_tool": np.asarray(calibration.camera_to_tool).tolist(),
        "translation_scale": calibration.translation_scale,
        "rotation_residual_deg": calibration.rotation_residual_deg,
        "translation_residual_m": calibration.translation_residual_m,
        "condition": calibration.condition,
        "rotation_std_deg": calibration.rotation_std_deg,
        "pairs": calibration.pairs,
    }


REQUIRED_PROVENANCE = (
    "base_checkpoint",
    "base_sha256",
    "recording",
    "calibration",
    "time_limit_min",
    "epochs_completed",
    "best_epoch",
    "validation",
    "train_frames",
    "val_frames",
)
"""Keys ``finetune_provenance`` always fills (the fast test checks them)."""


def finetune_provenance(**fields: Any) -> dict[str, Any]:
    """The ``finetune`` metadata record; ValueError naming the first of
    ``REQUIRED_PROVENANCE`` that is missing."""
    missing = [key for key in REQUIRED_PROVENANCE if key not in fields]
    if missing:
        raise ValueError(f"fine-tune provenance is missing {', '.join(missing)}")
    return dict(fields)


def complete_metadata(metadata: Mapping[str, Any]) -> list[str]:
    """What a fine-tuned checkpoint's metadata lacks of ``camera_to_tool`` (a 4x4),
    ``motion_prior`` and the ``finetune`` record; empty when complete."""
    lacking = []
    X = np.asarray(metadata.get("camera_to_tool", []), dtype=np.float64)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        lacking.append("camera_to_tool")
    if not metadata.get("motion_prior"):
        lacking.append("motion_prior")
    record = metadata.get("finetune") or {}
    lacking += [f"finetune.{key}" for key in REQUIRED_PROVENANCE if key not in record]
    return lacking
