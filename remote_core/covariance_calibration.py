"""The fused covariance's calibration: a per-component variance scale and the pair errors'
correlation time, fitted on held-out labelled sequences.

The fusion filter's variance (`remote_core.fusion`) is the estimator's under an honest model,
but the network's real errors are not that model's: they are larger on some components than
its measured pair error says, and they persist from pair to pair. Both are measured where the
truth is known and stored in the checkpoint's metadata under `METADATA_KEY`:

* ``scale`` [6]: the mean square of the pairs' normalised errors (error / published std) per
  component; the filter's published variance is multiplied by it, so the pairs' normalised
  errors have unit variance on the fit sequences;
* ``correlation_frames`` [6]: ``tau`` per component of `remote_core.pose_covariance`, chosen
  so that the chained poses' normalised errors have unit variance too: the least sum over the
  components of their squared log mean squares, the poses' covariances replayed from the pairs,
  searched over a grid (one ``tau`` for all, then each component in turn, three rounds).

``bench/fit_covariance.py`` fits it (on top of what the checkpoint already has: the scales
compose); read by `remote_core.tracker_options` like the pair error. Perturbations and units as
`remote_core.pose_covariance` (translation m, rotation vector rad, camera frame).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.pair_error import COMPONENTS
from remote_core.pose_covariance import PoseCovariance, carry_joint, persistence

METADATA_KEY = "covariance_calibration"

CORRELATION_GRID = (0.0, *(float(v) for v in np.geomspace(2.0, 2048.0, 31)))
"""The ``tau`` (frame periods) the fit tries."""


class CalibrationError(ValueError):
    """A calibration cannot be fitted or read (names what is wrong)."""


@dataclass(frozen=True)
class CovarianceCalibration:
    """What the fused covariance is corrected by (module docstring)."""

    scale: tuple[float, ...]
    """Variance factor [6] per component (tx, ty, tz, rx, ry, rz) on the filter's variance."""
    correlation_frames: tuple[float, ...]
    """``tau`` [6]: frame periods over which a pair's normalised error decays, per component
    (0: independent)."""
    pairs: int
    """How many pairs it was fitted on."""
    sequences: int
    """How many sequences those pairs came from."""
    source: str = ""
    """What it was fitted on, in words (the sequences, the keyframe rule)."""

    def __post_init__(self) -> None:
        scale = tuple(float(v) for v in self.scale)
        if len(scale) != 6 or not all(math.isfinite(v) and v > 0 for v in scale):
            raise CalibrationError(
                f"CovarianceCalibration.scale: expected 6 positive numbers, got {self.scale!r}"
            )
        tau = tuple(float(v) for v in np.broadcast_to(self.correlation_frames, (6,)))
        if not all(math.isfinite(v) and v >= 0 for v in tau):
            raise CalibrationError(
                "CovarianceCalibration.correlation_frames: expected 6 numbers >= 0, got "
                f"{self.correlation_frames!r}"
            )
        if int(self.pairs) < 1 or int(self.sequences) < 1:
            raise CalibrationError(
                "CovarianceCalibration: pairs and sequences must be >= 1, got "
                f"{self.pairs}, {self.sequences}"
            )
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "correlation_frames", tau)
        object.__setattr__(self, "pairs", int(self.pairs))
        object.__setattr__(self, "sequences", int(self.sequences))

    def to_metadata(self) -> dict[str, Any]:
        """Plain dict for checkpoint metadata (key `METADATA_KEY`)."""
        return {
            "scale": list(self.scale),
            "components": list(COMPONENTS),
            "correlation_frames": list(self.correlation_frames),
            "pairs": self.pairs,
            "sequences": self.sequences,
            "source": self.source,
        }

    @classmethod
    def from_metadata(cls, data: Any) -> CovarianceCalibration:
        """The calibration stored by `to_metadata`; CalibrationError naming the bad field."""
        where = f"checkpoint metadata {METADATA_KEY!r}"
        if not isinstance(data, Mapping):
            raise CalibrationError(f"{where}: expected a mapping, got {type(data).__name__}")
        missing = [
            key for key in ("scale", "correlation_frames", "pairs", "sequences") if key not in data
        ]
        if missing:
            raise CalibrationError(f"{where}: lacks {missing}")
        try:
            return cls(
                data["scale"],
                data["correlation_frames"],
                data["pairs"],
                data["sequences"],
                str(data.get("source", "")),
            )
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: {exc}") from None

    def describe(self) -> str:
        """One line for logs, e.g. ``scale 0.3-2.2, tau 16-128 frames, 499 pairs``."""
        scale, tau = self.scale, self.correlation_frames
        return (
            f"scale {min(scale):.2g}-{max(scale):.2g}, tau {min(tau):.0f}-{max(tau):.0f} "
            f"frames, {self.pairs} pairs"
        )


def describe_calibration(calibration: CovarianceCalibration | None) -> str:
    """`CovarianceCalibration.describe`, or what None means."""
    if calibration is None:
        return "none (the filter's variance, pairs independent)"
    return calibration.describe()


@dataclass(frozen=True)
class CalibrationPair:
    """One chained pair of a labelled sequence, as the tracker published it."""

    relative: NDArray[np.float64]
    """The chained relative pose [4, 4] (T_anchor_frame)."""
    variance: NDArray[np.float64]
    """Its published variance [6]."""
    span: float
    """Frame periods from the anchor to the frame."""
    pair_error: NDArray[np.float64]
    """Chained motion less the true motion [6]."""
    pose_error: NDArray[np.float64]
    """The pose's body-frame error after the pair [6]: ``log(inv(T_est) T_true)``."""


def pair_normalised_error_variance(
    sequences: Sequence[Sequence[CalibrationPair]], scale: ArrayLike = 1.0
) -> NDArray[np.float64]:
    """Mean square [6] of the pairs' error / std, their variances times ``scale``."""
    z = [
        pair.pair_error / np.sqrt(pair.variance * np.asarray(scale, dtype=np.float64))
        for sequence in sequences
        for pair in sequence
    ]
    if not z:
        raise CalibrationError("no pairs to calibrate on")
    return np.mean(np.square(z), axis=0)


def pose_normalised_error_variance(
    sequences: Sequence[Sequence[CalibrationPair]],
    scale: ArrayLike = 1.0,
    correlation_frames: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Mean square [6] of the chained poses' error / std, the covariance replayed from each
    sequence's pairs (variances times ``scale``) with ``correlation_frames`` (``tau`` [6], or
    one for all)."""
    tau = np.broadcast_to(np.asarray(correlation_frames, dtype=np.float64), (6,))
    return _replayed(sequences, scale, tau[None])[0]


def _replayed(
    sequences: Sequence[Sequence[CalibrationPair]], scale: ArrayLike, taus: ArrayLike
) -> NDArray[np.float64]:
    """`pose_normalised_error_variance` [G, 6] for each row of ``taus`` [G, 6] at once."""
    scale = np.asarray(scale, dtype=np.float64)
    taus = np.asarray(taus, dtype=np.float64)
    start = PoseCovariance.start().joint
    total, count = np.zeros((len(taus), 6)), 0
    for sequence in sequences:
        joint = np.broadcast_to(start, (len(taus), 12, 12))
        for pair in sequence:
            phi = persistence(pair.span, taus)
            joint = carry_joint(joint, pair.relative, pair.variance * scale, phi)
            total += np.square(pair.pose_error) / np.diagonal(joint, axis1=1, axis2=2)[:, :6]
            count += 1
    if count == 0:
        raise CalibrationError("no pairs to calibrate on")
    return total / count


def fit_covariance_calibration(
    sequences: Sequence[Sequence[CalibrationPair]],
    source: str = "",
    grid: Sequence[float] = CORRELATION_GRID,
    rounds: int = 3,
) -> CovarianceCalibration:
    """The scale from the pairs, then the ``tau`` [6] of ``grid`` whose replayed poses'
    normalised error variances are nearest 1 (module docstring)."""
    sequences = [list(sequence) for sequence in sequences if sequence]
    pairs = sum(len(sequence) for sequence in sequences)
    if pairs < 2:
        raise CalibrationError(f"need at least 2 pairs to calibrate on, got {pairs}")
    scale = np.maximum(pair_normalised_error_variance(sequences), 1e-6)
    values = np.asarray(grid, dtype=np.float64)

    def best(candidates: NDArray[np.float64]) -> NDArray[np.float64]:
        nees = _replayed(sequences, scale, candidates)
        miss = np.sum(np.square(np.log(np.maximum(nees, 1e-12))), axis=1)
        return candidates[int(np.argmin(miss))]

    tau = best(np.repeat(values[:, None], 6, axis=1))
    for _ in range(rounds):
        for component in range(6):
            candidates = np.repeat(tau[None], len(values), axis=0)
            candidates[:, component] = values
            tau = best(candidates)
    return CovarianceCalibration(
        tuple(scale.tolist()), tuple(tau.tolist()), pairs, len(sequences), source
    )
