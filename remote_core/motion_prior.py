"""The motion prior: what a pair's relative motion is before the network has looked at it.

A `MotionPrior` is the per-pair mean relative motion of a training set at one stride, in the
camera frame of the pair's first frame (``inv(T_a) @ T_b``), with the per-axis spread around it.
``remote train`` and ``remote finetune`` store it in the checkpoint's metadata under
``"motion_prior"`` (`to_metadata`); `from_metadata` reads it back. "Constant velocity" in
``remote evaluate`` applies its mean at every pair; the tracker's fusion
(`remote_core.fusion`) uses mean and spread as one of its priors.

Motion as a 6-vector ("twist" here): ``[tx, ty, tz]`` metres and the rotation vector
``[rx, ry, rz]`` radians (axis times the full angle), `pose_to_motion` / `motion_to_pose`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import make_pose, quat_exp, quat_log, quat_to_rot, rot_to_quat

METADATA_KEY = "motion_prior"
"""The checkpoint metadata entry that holds `MotionPrior.to_metadata`."""


_VECTOR_FIELDS = ("translation_m", "rotation_vector_rad", "translation_std_m", "rotation_std_rad")


class MotionPriorError(ValueError):
    """A motion prior cannot be fitted or read (names what is wrong)."""


def pose_to_motion(T: ArrayLike) -> NDArray[np.float64]:
    """Relative pose(s) [..., 4, 4] -> motion [..., 6]: translation (m), rotation vector (rad)."""
    T = np.asarray(T, dtype=np.float64)
    rotation_vector = 2.0 * quat_log(rot_to_quat(T[..., :3, :3]))
    return np.concatenate([T[..., :3, 3], rotation_vector], axis=-1)


def motion_to_pose(motion: ArrayLike) -> NDArray[np.float64]:
    """Motion [..., 6] (translation m, rotation vector rad) -> relative pose [..., 4, 4]."""
    m = np.asarray(motion, dtype=np.float64)
    if m.shape[-1] != 6:
        raise ValueError(f"motion: expected [..., 6], got shape {m.shape}")
    return make_pose(quat_to_rot(quat_exp(0.5 * m[..., 3:])), m[..., :3])


@dataclass(frozen=True)
class MotionPrior:
    """Per-pair mean relative motion at stride ``stride`` and its per-axis spread (camera frame
    of the pair's first frame)."""

    translation_m: tuple[float, float, float]
    """Mean relative translation [3], metres."""
    rotation_vector_rad: tuple[float, float, float]
    """Mean relative rotation vector [3] (axis x full angle), radians."""
    translation_std_m: tuple[float, float, float]
    """Per-axis standard deviation of the relative translation around the mean, metres."""
    rotation_std_rad: tuple[float, float, float]
    """Per-axis standard deviation of the rotation vector around the mean, radians."""
    stride: int
    """Frame periods between the two frames of the pairs it was fitted on."""
    pairs: int
    """How many pairs it was fitted on."""
    source: str = ""
    """What it was fitted on, in words (e.g. the training data specs)."""
    jitter_std: tuple[float, ...] | None = None
    """Per-component standard deviation [6] of the change of the motion from one pair to the
    next within a sequence (translation m, rotation vector rad), over sqrt(2): how far a pair
    strays from constant velocity. None when not fitted (`std` stands in for it)."""

    def __post_init__(self) -> None:
        for name in _VECTOR_FIELDS:
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise MotionPriorError(
                    f"MotionPrior.{name}: expected 3 finite numbers, got {getattr(self, name)!r}"
                )
            if "std" in name and min(values) < 0:
                raise MotionPriorError(f"MotionPrior.{name}: negative spread {values}")
            object.__setattr__(self, name, values)
        if self.jitter_std is not None:
            jitter = tuple(float(v) for v in self.jitter_std)
            if len(jitter) != 6 or not all(math.isfinite(v) and v >= 0 for v in jitter):
                raise MotionPriorError(
                    f"MotionPrior.jitter_std: expected 6 finite numbers >= 0, got {jitter}"
                )
            object.__setattr__(self, "jitter_std", jitter)
        if int(self.stride) < 1 or int(self.pairs) < 1:
            raise MotionPriorError(
                f"MotionPrior: stride and pairs must be >= 1, got {self.stride}, {self.pairs}"
            )
        object.__setattr__(self, "stride", int(self.stride))
        object.__setattr__(self, "pairs", int(self.pairs))

    @property
    def mean(self) -> NDArray[np.float64]:
        """Mean motion [6]: translation (m), rotation vector (rad)."""
        return np.array([*self.translation_m, *self.rotation_vector_rad])

    @property
    def std(self) -> NDArray[np.float64]:
        """Per-component spread [6] around `mean`, same units."""
        return np.array([*self.translation_std_m, *self.rotation_std_rad])

    def relative_pose(self, stride: int | None = None) -> NDArray[np.float64]:
        """The mean motion as a relative pose [4, 4]; at another ``stride`` scaled linearly
        (constant velocity: k frame periods of motion per pair)."""
        factor = 1.0 if stride is None else stride / self.stride
        return motion_to_pose(self.mean * factor)

    def to_metadata(self) -> dict[str, Any]:
        """Plain dict for checkpoint metadata (key `METADATA_KEY`)."""
        return {
            "translation_m": list(self.translation_m),
            "rotation_vector_rad": list(self.rotation_vector_rad),
            "translation_std_m": list(self.translation_std_m),
            "rotation_std_rad": list(self.rotation_std_rad),
            "stride": self.stride,
            "pairs": self.pairs,
            "source": self.source,
            "jitter_std": None if self.jitter_std is None else list(self.jitter_std),
        }

    @classmethod
    def from_metadata(cls, data: Mapping[str, Any]) -> MotionPrior:
        """The prior stored by `to_metadata`; MotionPriorError naming the bad field."""
        if not isinstance(data, Mapping):
            raise MotionPriorError(
                f"checkpoint metadata {METADATA_KEY!r}: expected a mapping, got "
                f"{type(data).__name__}"
            )
        needed = (*_VECTOR_FIELDS, "stride", "pairs")
        missing = [key for key in needed if key not in data]
        if missing:
            raise MotionPriorError(f"checkpoint metadata {METADATA_KEY!r}: lacks {missing}")
        try:
            return cls(
                **{key: data[key] for key in needed},
                source=str(data.get("source", "")),
                jitter_std=data.get("jitter_std"),
            )
        except (TypeError, ValueError) as exc:
            raise MotionPriorError(f"checkpoint metadata {METADATA_KEY!r}: {exc}") from None


def fit_motion_prior(
    relative_poses: Iterable[ArrayLike],
    stride: int,
    source: str = "",
    jitter_std: ArrayLike | None = None,
) -> MotionPrior:
    """The mean and per-axis spread of ``relative_poses`` ([N, 4, 4] ``inv(T_a) @ T_b`` at
    ``stride`` frame periods), as a `MotionPrior`. MotionPriorError for no pairs or non-finite
    poses."""
    if not isinstance(relative_poses, np.ndarray):
        relative_poses = list(relative_poses)
    poses = np.asarray(relative_poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise MotionPriorError(
            f"fit_motion_prior: expected relative poses [N >= 1, 4, 4], got shape {poses.shape}"
        )
    if not np.all(np.isfinite(poses)):
        raise MotionPriorError("fit_motion_prior: relative poses contain non-finite values")
    motion = pose_to_motion(poses)
    mean = motion.mean(axis=0)
    std = motion.std(axis=0)
    return MotionPrior(
        translation_m=tuple(mean[:3]),
        rotation_vector_rad=tuple(mean[3:]),
        translation_std_m=tuple(std[:3]),
        rotation_std_rad=tuple(std[3:]),
        stride=stride,
        pairs=len(poses),
        source=source,
        jitter_std=None if jitter_std is None else tuple(np.asarray(jitter_std, float)),
    )


def sequence_relative_poses(poses: ArrayLike, valid: ArrayLike, stride: int) -> NDArray[np.float64]:
    """Relative poses ``inv(T_i) @ T_{i+stride}`` [N, 4, 4] of one sequence's T_world_cam
    [M, 4, 4] where both ends are ``valid`` [M]."""
    T = np.asarray(poses, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    if len(T) <= stride:
        return np.zeros((0, 4, 4))
    a, b = T[:-stride], T[stride:]
    keep = ok[:-stride] & ok[stride:]
    return np.linalg.inv(a[keep]) @ b[keep]


def prior_from_metadata(metadata: Mapping[str, Any] | None) -> MotionPrior | None:
    """The checkpoint metadata's motion prior, None when it has none (or ``metadata`` is None)."""
    if not metadata or metadata.get(METADATA_KEY) is None:
        return None
    return MotionPrior.from_metadata(metadata[METADATA_KEY])


def fit_sequences_prior(sequences: Iterable[Any], stride: int, source: str = "") -> MotionPrior:
    """`fit_motion_prior` over every ``stride``-pair with valid ground truth of ``sequences``
    (objects with ``poses`` [M, 4, 4] T_world_cam and ``valid`` [M], as `remote_core.data`
    sequences have). MotionPriorError when they hold no such pair."""
    parts, changes = [], []
    for seq in sequences:
        relative = sequence_relative_poses(seq.poses, seq.valid, stride)
        parts.append(relative)
        motion = pose_to_motion(relative) if len(relative) else np.zeros((0, 6))
        if len(motion) > stride:
            # Consecutive pairs (i, i+k) and (i+k, i+2k); gaps from invalid frames are rare.
            changes.append(motion[stride:] - motion[:-stride])
    relative = np.concatenate(parts) if parts else np.zeros((0, 4, 4))
    if len(relative) == 0:
        raise MotionPriorError(f"no pair at stride {stride} has valid ground truth at both ends")
    jitter = np.concatenate(changes).std(axis=0) / math.sqrt(2.0) if changes else None
    return fit_motion_prior(relative, stride, source, jitter)
