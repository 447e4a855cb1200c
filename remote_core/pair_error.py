"""The network's measured per-pair error: the fusion filter's floor on its variance.

The innovations of a constant-velocity filter cannot tell a network's error from the camera's
motion when that error is smooth from pair to pair (a wrong rotation that drifts slowly looks
like a turn): without a head, the filter then trusts the network at its innovations' word and
its covariance is too narrow (on the simulator 5-9x on the rotation, bench/fusion_floor.py
--calibration). What bounds it is the network's error measured where the truth is known:
held-out labelled sequences, each pair's network motion against the true one. On a new video
the error is that large or larger (domain shift only adds), so it is the least variance the
filter gives the network (`remote_core.fusion.MotionFilter`).

The error does not grow with the span as the motion does: on the simulator the forward (z)
translation error of the shipped file grows faster than the span (0.20 mm at 4 frames, 1.10 mm at
13-16) and the rotation's slower (rx 0.18 -> 0.47 deg), so a checkpoint tracked with keyframes by
image motion (`remote_core.keyframes`) also stores the error measured at longer spans
(``at_spans``); `PairError.variance` interpolates between the measured spans (log-log, per
component) and scales the nearest one with the span outside them.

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
class SpanError:
    """The RMS error [6] of pairs of about ``span`` frame periods (their mean span)."""

    span: float
    rms: tuple[float, ...]
    pairs: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "rms", _checked_rms(self.rms, "SpanError.rms"))
        if not (math.isfinite(float(self.span)) and float(self.span) > 0) or int(self.pairs) < 1:
            raise PairErrorError(
                f"SpanError: span must be > 0 and pairs >= 1, got {self.span}, {self.pairs}"
            )
        object.__setattr__(self, "span", float(self.span))
        object.__setattr__(self, "pairs", int(self.pairs))


def _checked_rms(rms: Any, name: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in rms)
    if len(values) != 6 or not all(math.isfinite(v) and v > 0 for v in values):
        raise PairErrorError(f"{name}: expected 6 positive numbers, got {rms!r}")
    return values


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
    at_spans: tuple[SpanError, ...] = ()
    """The error measured at longer spans (module docstring); empty: ``rms`` alone."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "rms", _checked_rms(self.rms, "PairError.rms"))
        if int(self.stride) < 1 or int(self.pairs) < 1:
            raise PairErrorError(
                f"PairError: stride and pairs must be >= 1, got {self.stride}, {self.pairs}"
            )
        object.__setattr__(self, "stride", int(self.stride))
        object.__setattr__(self, "pairs", int(self.pairs))
        spans = tuple(sorted(self.at_spans, key=lambda entry: entry.span))
        if any(entry.span <= self.stride for entry in spans) or len(
            {entry.span for entry in spans}
        ) != len(spans):
            raise PairErrorError(
                f"PairError.at_spans: spans must differ and exceed the stride {self.stride}, "
                f"got {[entry.span for entry in spans]}"
            )
        object.__setattr__(self, "at_spans", spans)

    def variance(self, span: float) -> NDArray[np.float64]:
        """The error variance [6] for a pair of ``span`` frame periods: between measured spans
        the RMS interpolated log-log per component; outside them the nearest measured RMS
        scaled with the span, as the motion is."""
        spans = np.array([float(self.stride), *(entry.span for entry in self.at_spans)])
        rms = np.array([self.rms, *(entry.rms for entry in self.at_spans)])
        if span <= spans[0] or len(spans) == 1:
            return np.square(rms[0] * (span / spans[0]))
        if span >= spans[-1]:
            return np.square(rms[-1] * (span / spans[-1]))
        upper = int(np.searchsorted(spans, span))
        lower = upper - 1
        weight = math.log(span / spans[lower]) / math.log(spans[upper] / spans[lower])
        log_rms = (1.0 - weight) * np.log(rms[lower]) + weight * np.log(rms[upper])
        return np.exp(2.0 * log_rms)

    def to_metadata(self) -> dict[str, Any]:
        """Plain dict for checkpoint metadata (key `METADATA_KEY`)."""
        return {
            "rms": list(self.rms),
            "components": list(COMPONENTS),
            "stride": self.stride,
            "pairs": self.pairs,
            "source": self.source,
            "at_spans": [
                {"span": entry.span, "rms": list(entry.rms), "pairs": entry.pairs}
                for entry in self.at_spans
            ],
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
            at_spans = tuple(
                SpanError(entry["span"], entry["rms"], entry["pairs"])
                for entry in data.get("at_spans") or ()
            )
            return cls(
                data["rms"], data["stride"], data["pairs"], str(data.get("source", "")), at_spans
            )
        except (TypeError, ValueError, KeyError) as exc:
            raise PairErrorError(f"{where}: {exc}") from None


def _rms(predicted: ArrayLike, truth: ArrayLike, what: str) -> NDArray[np.float64]:
    """The RMS per component of ``predicted - truth`` (both [N, 6]); PairErrorError naming
    ``what`` for bad shapes or fewer than 2 pairs."""
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if predicted.ndim != 2 or predicted.shape[1] != 6 or predicted.shape != truth.shape:
        raise PairErrorError(
            f"{what}: expected two [N, 6] arrays, got {predicted.shape} and {truth.shape}"
        )
    if len(predicted) < 2:
        raise PairErrorError(f"{what}: need at least 2 pairs, got {len(predicted)}")
    # A component the network never missed still gets a floor (1e-9 m or rad).
    return np.maximum(np.sqrt(np.mean(np.square(predicted - truth), axis=0)), 1e-9)


def fit_pair_error(
    predicted: ArrayLike, truth: ArrayLike, stride: int, source: str = ""
) -> PairError:
    """The RMS per component of ``predicted - truth`` (both [N, 6] pair motions,
    `remote_core.motion_prior.pose_to_motion`) at ``stride``; PairErrorError for bad shapes."""
    predicted = np.asarray(predicted, dtype=np.float64)
    rms = _rms(predicted, truth, "fit_pair_error")
    return PairError(tuple(float(v) for v in rms), stride, len(predicted), source)


def fit_span_errors(
    predicted: ArrayLike, truth: ArrayLike, spans: ArrayLike, stride: int, min_pairs: int = 10
) -> tuple[SpanError, ...]:
    """The error at spans longer than ``stride``: the pairs (``predicted``, ``truth`` [N, 6],
    ``spans`` [N] frame periods) binned by span into (stride, 2 stride], (2 stride, 3 stride],
    ...; each bin of at least ``min_pairs`` pairs gives the RMS of its errors, each scaled
    linearly from its own span to the bin's mean span."""
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    spans = np.asarray(spans, dtype=np.float64)
    if spans.shape != (len(predicted),):
        raise PairErrorError(f"fit_span_errors: {len(spans)} spans for {len(predicted)} pairs")
    bins = np.ceil(spans / stride).astype(int)
    out = []
    for b in sorted(set(bins[bins >= 2].tolist())):
        chosen = bins == b
        if np.count_nonzero(chosen) < min_pairs:
            continue
        mean_span = float(np.mean(spans[chosen]))
        scale = (mean_span / spans[chosen])[:, None]
        rms = _rms(predicted[chosen] * scale, truth[chosen] * scale, f"span bin {b}")
        out.append(SpanError(mean_span, tuple(float(v) for v in rms), int(np.sum(chosen))))
    return tuple(out)
