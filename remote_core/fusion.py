"""Fusion of each pair's network motion with a motion prior: the chain's floor is its prior.

A small per-component filter over the pair motion ``m`` (6-vector: translation m, rotation
vector rad; `remote_core.motion_prior.pose_to_motion`), three levels:

* a velocity ``v`` (the motion per pair the camera keeps up, "constant velocity") follows a
  random walk that may revert to an anchor: ``v_t = a v_{t-1} + (1 - a) mu + eta``,
  ``eta ~ N(0, Q)``; the anchor ``mu`` is the checkpoint's training motion prior (its mean
  per-pair motion, scaled to the pair's span), or zero motion without one. The velocity starts
  at mu; by default ``a = 1`` for the translation: it then follows the video's own motion and
  never reverts (on the simulator, reverting to the training mean cost the sub-pixel-motion case
  1.8x, docs/results.md); ``a = 0.8`` per pair for the rotation, which reverts to mu's within a
  few pairs (`FusionSettings.rotation_persistence`);
* the pair's own motion ``m_t = v_t + w``, ``w ~ N(0, S)``: the pair-to-pair jitter, S from the
  training prior's ``jitter_std`` (its spread where it has none; without a prior
  `FusionSettings.default_jitter_std`); the velocity starts with the prior's spread;
* the network's measurement ``z_t = m_t + e``, ``e ~ N(0, R_t)`` with ``R_t`` the network's
  per-pair variance (``2 b^2`` of its Laplace head, and at least the checkpoint's measured
  pair error, `remote_core.pair_error`) times the label-free image check's inflation
  (`image_inflation`: the prediction does not explain the measured flow), and at least what
  the innovations say: their mean square over recent pairs (an exponential window of
  `FusionSettings.innovation_window` pairs) less the prior's variance. So a head that claims
  more confidence than its misses of the prior allow is overruled within a few tens of pairs
  (a network that is noise on the user's video gets the noise's variance). Without a head,
  ``R_t`` is that online estimate alone, starting at S, and at least the measured pair error
  (0.05 S without one): the pair error is a floor, never a claim of confidence.

Per pair, with ``P`` the velocity variance after the prediction step and ``C = P + S``:
the fused motion is ``v + C / (C + R) (z - v)`` with variance ``C R / (C + R)``; the velocity
is updated with gain ``P / (C + R)``. So an uninformative network (R >> C) yields the prior
(constant velocity, variance C) and a confident, consistent one (R << C) its own motion. All
variances are diagonal (components independent), which keeps the algebra per component.

The gain deliberately starts the velocity more certain than it is (at S's spread, not the
motion's): the chain then learns the video's speed over several pairs rather than taking the
first pair's word, which on the simulator's hard cases is worth more than it costs
(bench/fusion_floor.py). The published variance is that estimator's true variance under the
honest model, not the tuned one: a second velocity variance ``P_h`` starts at the motion's own
spread (the training prior's, or `FusionSettings.default_motion_std`), the rotation's reverting
with a stationary spread of the motion's (``Q_h = (1 - a^2)`` spread squared), and is carried
with the same gains (Joseph form): with ``w = C / (C + R)`` and ``C_h = P_h + S``, the pair's
variance is ``(1 - w)^2 C_h + w^2 R`` (``C R / (C + R)`` when ``P_h = P``), and
``P_h <- (1 - g)^2 P_h + g^2 (S + R)`` with the velocity's gain ``g``.

The fused variances are the relative pose's covariance, times the checkpoint's calibration
scale where it has one (`remote_core.covariance_calibration`); the tracker chains them, with
their correlation from pair to pair, into the published pose covariance
(`remote_core.pose_covariance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.motion_prior import MotionPrior
from remote_core.pair_error import PairError

# The head predicts b for log q (half the angle); the rotation vector is twice log q.
_LOG_Q_TO_ROTATION_VECTOR = 2.0


@dataclass(frozen=True)
class FusionSettings:
    """Constants of the filter (module docstring); the defaults are the tracker's."""

    velocity_persistence: float = 1.0
    """``a`` of the translation: how much of the velocity carries to the next pair (1: never
    reverts to mu)."""
    rotation_persistence: float = 0.8
    """``a`` of the rotation vector: a scope's turn does not keep up for long, and a network
    biased in rotation that the image check down-weights would otherwise leak its bias into
    the velocity (bench/fusion_floor.py's ``biased`` case: ROT 1.36x -> 1.01x the better prior
    at 0.8, the good case 0.90x -> 0.78x; docs/results.md)."""
    velocity_change: float = 0.1
    """Q as a fraction of S: how fast the velocity may change per pair."""
    default_jitter_std: tuple[float, ...] = (2.2e-4, 2.2e-4, 2.2e-4, 3.3e-3, 3.3e-3, 3.3e-3)
    """S's standard deviations (m, rad per pair of the reference stride) without a training
    prior: the pair-to-pair change of the shipped file's training motion (0.21-0.23 mm and
    0.15-0.23 deg per k = 4 pair, docs/results.md), whose motion is NOTES §6's hand-held nasal
    endoscope's. (It was 1 mm and 0.29 deg, the motion itself rather than its change: the
    filter then trusted a network biased like NOTES §6's real footage, bench/fusion_floor.py
    ``biased`` ATE 1.55x -> 0.95x the better prior, and its covariance was 10-250x too wide.)"""
    default_motion_std: tuple[float, ...] = (1e-3, 1e-3, 1e-3, 5.2e-3, 5.2e-3, 5.2e-3)
    """The spread of the motion itself (m, rad per pair of the reference stride) without a
    training prior, for the published variance (module docstring): NOTES §6's hand-held nasal
    endoscope moves 0.17-0.19 mm and 0.04-0.07 deg per frame (median; p90 0.29-0.35 mm and
    0.07-0.13 deg), so about 1 mm and 0.3 deg per k = 4 pair."""
    innovation_window: int = 20
    """Pairs over which the innovations' mean square is taken (an exponential window)."""
    max_inflation: float = 1e4
    """Upper bound of the image check's inflation of R."""
    image_ratio_good: float = 0.5
    """Image-check ratio up to which the prediction is taken as explaining the flow."""
    image_inflation_power: float = 4.0
    """R grows as ``(ratio / image_ratio_good) ** power`` above that."""

    def __post_init__(self) -> None:
        for name in ("velocity_persistence", "rotation_persistence"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.velocity_change < 0 or self.innovation_window < 1 or self.max_inflation < 1:
            raise ValueError("velocity_change >= 0, innovation_window >= 1, max_inflation >= 1")
        for name in ("default_jitter_std", "default_motion_std"):
            values = getattr(self, name)
            if len(values) != 6 or min(values) <= 0:
                raise ValueError(f"{name}: 6 positive numbers, got {values}")


def network_variance(log_scale: ArrayLike) -> NDArray[np.float64]:
    """Per-component variance [6] of the motion (translation m^2, rotation vector rad^2) from
    the head's Laplace log-scales [6] (translation m, log q rad): ``2 b^2``, the rotation's
    times 4 (the rotation vector is twice log q)."""
    b = np.exp(np.asarray(log_scale, dtype=np.float64))
    b = b * np.array([1.0, 1.0, 1.0, *(3 * [_LOG_Q_TO_ROTATION_VECTOR])])
    return 2.0 * b * b


def image_inflation(ratio: float, settings: FusionSettings) -> float:
    """Factor on the network's variance from the image check's ratio (1 where the prediction
    explains the flow, or the ratio is unknown: NaN; the largest, `max_inflation`, where the
    images do not match: infinite)."""
    if math.isnan(ratio) or ratio <= settings.image_ratio_good:
        return 1.0
    factor = (ratio / settings.image_ratio_good) ** settings.image_inflation_power
    return float(min(factor, settings.max_inflation))


@dataclass(frozen=True)
class FusedMotion:
    """What the filter made of one pair (all [6]: translation m, rotation vector rad)."""

    motion: NDArray[np.float64]
    """The fused pair motion."""
    variance: NDArray[np.float64]
    """Its per-component variance (the honest model's, module docstring, times the calibration
    scale)."""
    prior_motion: NDArray[np.float64]
    """The prior's motion for this pair (constant velocity)."""
    prior_variance: NDArray[np.float64]
    """The prior's variance (C = P + S)."""
    network_motion: NDArray[np.float64]
    """The network's motion."""
    network_variance: NDArray[np.float64]
    """The variance the filter gave the network (R, after inflations)."""
    network_weight: NDArray[np.float64]
    """C / (C + R) per component: 1 is the network's motion, 0 the prior's."""
    image_inflation: float
    """The image check's factor on the network's variance."""
    innovation_inflation: float
    """How much the innovations raised R over the head's (times the image factor), the
    largest component's; 1 without a head."""


@dataclass
class MotionFilter:
    """The filter of the module docstring; one per tracker, reset with it."""

    training_prior: MotionPrior | None = None
    reference_stride: int = 4
    """The stride (frame periods) the state and S refer to without a training prior (with one:
    its stride)."""
    settings: FusionSettings = field(default_factory=FusionSettings)
    pair_error: PairError | None = None
    """The network's measured per-pair error (checkpoint metadata ``pair_error``): the least
    variance the network gets; None: none known."""
    variance_scale: tuple[float, ...] | None = None
    """Factor [6] on the published variance (`FusedMotion.variance`) from the checkpoint's
    covariance calibration; it changes no gain and no pose. None: 1."""
    _velocity: NDArray[np.float64] = field(init=False, repr=False)
    _velocity_var: NDArray[np.float64] = field(init=False, repr=False)
    _honest_var: NDArray[np.float64] = field(init=False, repr=False)
    _innovation_power: NDArray[np.float64] = field(init=False, repr=False)
    pairs: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the past: the velocity back to the anchor (training prior or zero motion)."""
        self._velocity = self.anchor(self._reference_stride())
        stride = self._reference_stride()
        spread = None if self.training_prior is None else self.training_prior.std
        # The velocity starts as uncertain as the training motion spreads (or as S).
        self._velocity_var = (
            self.jitter(stride).copy() if spread is None else np.square(np.maximum(spread, 1e-9))
        )
        self._honest_var = self.motion_spread(stride)
        self._innovation_power = np.zeros(6)
        self.pairs = 0

    def _reference_stride(self) -> float:
        if self.training_prior is not None:
            return float(self.training_prior.stride)
        return float(self.reference_stride)

    def anchor(self, span: float) -> NDArray[np.float64]:
        """mu for a pair of ``span`` frame periods: the training prior's mean scaled to it, or
        zero motion."""
        if self.training_prior is None:
            return np.zeros(6)
        return self.training_prior.mean * (span / self.training_prior.stride)

    def jitter(self, span: float) -> NDArray[np.float64]:
        """S [6] for a pair of ``span`` frame periods (spread scaled with the span)."""
        if self.training_prior is None:
            std = np.asarray(self.settings.default_jitter_std)
        elif self.training_prior.jitter_std is not None:
            std = np.maximum(np.asarray(self.training_prior.jitter_std), 1e-9)
        else:
            std = np.maximum(self.training_prior.std, 1e-9)
        return np.square(std * (span / self._reference_stride()))

    def motion_spread(self, span: float) -> NDArray[np.float64]:
        """The motion's own variance [6] around mu for a pair of ``span`` frame periods: the
        training prior's spread, or `FusionSettings.default_motion_std`."""
        if self.training_prior is None:
            std = np.asarray(self.settings.default_motion_std)
        else:
            std = np.maximum(self.training_prior.std, 1e-9)
        return np.square(std * (span / self._reference_stride()))

    def _persistence(self) -> NDArray[np.float64]:
        return np.repeat(
            [self.settings.velocity_persistence, self.settings.rotation_persistence], 3
        )

    def predict(self, span: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The prior for the next pair of ``span`` frame periods: (motion [6], variance C [6]).
        Does not change the state."""
        velocity, velocity_var = self._predicted_velocity(span)
        return velocity, velocity_var + self.jitter(span)

    def _predicted_velocity(self, span: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a = self._persistence()
        stride = self._reference_stride()
        # The state is per reference stride; a pair of another span scales it.
        scale = span / stride
        velocity = a * self._velocity + (1.0 - a) * self.anchor(stride)
        variance = a * a * self._velocity_var + self.settings.velocity_change * self.jitter(stride)
        return velocity * scale, variance * scale * scale

    def _predicted_honest_var(self, span: float) -> NDArray[np.float64]:
        """``P_h`` after the prediction step for a pair of ``span`` (module docstring)."""
        a = self._persistence()
        stride = self._reference_stride()
        change = self.settings.velocity_change * self.jitter(stride)
        change[3:] = (1.0 - a[3:] ** 2) * self.motion_spread(stride)[3:]
        return (a * a * self._honest_var + change) * (span / stride) ** 2

    def update(
        self,
        network_motion: ArrayLike,
        network_variance: ArrayLike | None,
        span: float,
        image_ratio: float = math.nan,
    ) -> FusedMotion:
        """Fuse one pair: the network's motion [6] with its variance [6] (None: no head, the
        variance is estimated online), over ``span`` frame periods, with the image check's
        ``image_ratio`` (NaN: not run). Returns the fused motion; advances the state."""
        z = np.asarray(network_motion, dtype=np.float64)
        if z.shape != (6,) or not np.all(np.isfinite(z)):
            raise ValueError(f"network_motion: expected 6 finite numbers, got {z.tolist()}")
        prior, velocity_var = self._predicted_velocity(span)
        jitter = self.jitter(span)
        spread = velocity_var + jitter
        innovation = z - prior
        image = image_inflation(image_ratio, self.settings)
        if network_variance is None:
            base = None
        else:
            base = np.asarray(network_variance, dtype=np.float64)
            if base.shape != (6,) or not np.all(np.isfinite(base)) or np.any(base <= 0):
                raise ValueError(f"network_variance: expected 6 positive numbers, got {base}")
        floor = None if self.pair_error is None else self.pair_error.variance(span)
        if base is not None and floor is not None:
            base = np.maximum(base, floor)
        # The innovations' power is kept per reference stride, so pairs of other spans (pairs
        # in flight, dropped frames) add to it in one unit.
        stride_scale = self._reference_stride() / span
        if self.pairs == 0:
            # Before any evidence the network is taken at its word (without a head: R = S).
            self._innovation_power = (spread + (jitter if base is None else base)) * stride_scale**2
        alpha = 1.0 / self.settings.innovation_window
        self._innovation_power = (1 - alpha) * self._innovation_power + alpha * (
            innovation * stride_scale
        ) ** 2
        # What the innovations say the network's variance is: their power less the prior's.
        observed = self._innovation_power / stride_scale**2 - spread
        if base is None:
            least = 0.05 * jitter if floor is None else np.maximum(floor, 0.05 * jitter)
            r = np.maximum(observed, least) * image
            innovation_factor = 1.0
        else:
            r = np.maximum(base * image, observed)
            innovation_factor = float(np.max(r / (base * image)))
        weight = spread / (spread + r)
        motion = prior + weight * innovation
        honest_var = self._predicted_honest_var(span)
        variance = (1.0 - weight) ** 2 * (honest_var + jitter) + weight**2 * r
        if self.variance_scale is not None:
            variance = variance * np.asarray(self.variance_scale)
        gain = velocity_var / (spread + r)
        self._velocity = (prior + gain * innovation) * stride_scale
        self._velocity_var = (1.0 - gain) * velocity_var * stride_scale**2
        honest_var = (1.0 - gain) ** 2 * honest_var + gain**2 * (jitter + r)
        self._honest_var = honest_var * stride_scale**2
        self.pairs += 1
        return FusedMotion(
            motion=motion,
            variance=variance,
            prior_motion=prior,
            prior_variance=spread,
            network_motion=z,
            network_variance=r,
            network_weight=weight,
            image_inflation=image,
            innovation_inflation=innovation_factor,
        )
