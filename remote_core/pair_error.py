"""The network's measured per-pair error: the fusion filter's floor on its variance.

The innovations of a constant-velocity filter cannot tell a network's error from the camera's
motion when that error is smooth from pair to pair (a wrong rotation that drifts slowly looks
like a turn): without a head, the filter then trusts the network at its innovations' word and
its covariance is too narrow (on the simulator 5-9x on the rotation, bench/fusion_floor.py
--calibration). What bounds it is the network's error measured where the truth is known:
held-out labelled sequences, each pair's network motion against the true one. On a new video
the error is that large or larger (domain shift only adds), so it is the least variance the
filter gives the network (`remote_core.fusion.MotionFilter`).

Stored in a checkpoint's metadata under `METADATA_KEY` (``bench/fit_pair_error.py`` writes
it); read by `remote_core.tracker_options` like the motion prior.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

METADATA_KEY = "pair_error"
COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")


class PairErrorError(ValueError):
    """A pair error cannot be fitted or read (names what is wrong)."""


@dataclass(frozen=True)
class PairError:
    """Per-component RMS error of the network's pair motion at ``stride`` (camera frame of the
    pair's first frame; translation m, rotation vector rad)."""

    rms: tuple[float, ...]
    """RMS error [6]: tx, ty, tz (m), rx, ry, rz (rad)."""
    stride: int
    """Frame periods between the two frames of the pairs it was measured on."""
    pairs: int
    """How many pairs it was measured on."""
    source: str = ""
    """What it was measured on, in words (the held-out specs)."""

    def __post_init__(self) -> None:
        values = tuple(float(v) for v in self.rms)
        if len(values) != 6 or not all(math.isfinite(v) and v > 0 for v in values):
            raise PairErrorError(f"PairError.rms: expected 6 positive numbers, got {self.rms!r}")
        if int(self.stride) < 1 or int(self.pairs) < 1:
            raise PairErrorError(
                f"PairError: stride and pairs must be >= 1, got {self.stride}, {self.pairs}"
            )
        object.__setattr__(self, "rms", values)
        object.__setattr__(self, "stride", int(self.stride))
        object.__setattr__(self, "pairs", int(self.pairs))

    def variance(self, span: float) -> NDArray[np.float64]:
        """The error variance [6] for a pair of ``span`` frame periods (the RMS scaled with the
        span, as the motion is)."""
        return np.square(np.asarray(self.rms) * (span / self.stride))

    def to_metadata(self) -> dict[str, Any]:
        """Plain dict for checkpoint metadata (key `METADATA_KEY`)."""
        return {
            "rms": list(self.rms),
            "components": list(COMPONENTS),
            "stride": self.stride,
            "pairs": self.pairs,
            "source": self.source,
        }

    @classmethod
    def from_metadata(cls, data: Any) -> PairError:
        """The error stored by `to_metadata`; PairErrorError naming the bad field."""
        where = f"checkpoint metadata {METADATA_KEY!r}"
        if not isinstance(data, Mapping):
            raise PairErrorError(f"{where}: expected a mapping, got {type(data).__name__}")
        missing = [key for key in ("rms", "stride", "pairs") if key not in data]
        if missing:
            raise PairErrorError(f"{where}: lacks {missing}")
        try:
            return cls(data["rms"], data["stride"], data["pairs"], str(data.get("source", "")))
        except (TypeError, ValueError) as exc:
            raise PairErrorError(f"{where}: {exc}") from None


def fit_pair_error(
    predicted: ArrayLike, truth: ArrayLike, stride: int, source: str = ""
) -> PairError:
    """The RMS per component of ``predicted - truth`` (both [N, 6] pair motions,
    `remote_core.motion_prior.pose_to_motion`) at ``stride``; PairErrorError for bad shapes."""
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if predicted.ndim != 2 or predicted.shape[1] != 6 or predicted.shape != truth.shape:
        raise PairErrorError(
            f"fit_pair_error: expected two [N, 6] arrays, got {predicted.shape} and {truth.shape}"
        )
    if len(predicted) < 2:
        raise PairErrorError(f"fit_pair_error: need at least 2 pairs, got {len(predicted)}")
    # A component the network never missed still gets a floor (1e-9 m or rad).
    rms = np.maximum(np.sqrt(np.mean(np.square(predicted - truth), axis=0)), 1e-9)
    return PairError(tuple(float(v) for v in rms), stride, len(predicted), source)
