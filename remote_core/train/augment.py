"""Photometric augmentation for training pairs: colour jitter that never touches geometry.

The predecessor code jitters brightness, contrast, saturation and hue by 0.1 (NOTES §1). This is
a numpy re-implementation (no torchvision) on float RGB images in [0, 1]:

- brightness: ``x * b``, ``b ~ U[1 - brightness, 1 + brightness]``
- contrast: ``(x - mean_gray) * c + mean_gray``, ``c ~ U[1 - contrast, 1 + contrast]``
- saturation: ``(x - gray) * s + gray`` per pixel, ``s ~ U[1 - saturation, 1 + saturation]``
- hue: a rotation of the chroma plane of YIQ by ``2 pi h``, ``h ~ U[-hue, hue]`` (a turn
  fraction, as torchvision's hue factor); YIQ rotation is the linear stand-in for an HSV hue shift.

The same parameters are applied to both frames of a pair (``jitter_pair``), so the brightness
constancy the flow and the pose cues rely on holds within a pair while the appearance varies
between pairs. Poses are untouched by construction.

Mirroring (``mirror_pose``) is the one geometric augmentation: flipping both frames left-right
(and/or up-down) is what a mirrored scene would show, so the relative pose becomes S T S with
S = diag(-1, 1, 1, 1) (or diag(1, -1, 1, 1)): a proper rigid motion again (t -> S t, R -> S R S).
It is exact when the principal point is the image centre (the simulator's camera) and a close
approximation otherwise. It balances the left/right and up/down (and roll) statistics of the
training motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatImage = NDArray[np.float32]

_GRAY = np.array([0.299, 0.587, 0.114], dtype=np.float32)
_RGB_TO_YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=np.float64
)
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ)


@dataclass(frozen=True)
class JitterParams:
    """One draw of jitter factors (multiplicative factors; ``hue`` in turns)."""

    brightness: float
    contrast: float
    saturation: float
    hue: float


@dataclass(frozen=True)
class ColorJitter:
    """Colour-jitter ranges (each >= 0; 0 disables that part). Defaults as the predecessor."""

    brightness: float = 0.1
    contrast: float = 0.1
    saturation: float = 0.1
    hue: float = 0.1

    def __post_init__(self) -> None:
        for name in ("brightness", "contrast", "saturation"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"ColorJitter.{name}: expected a value in [0, 1), got {value}")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"ColorJitter.hue: expected a value in [0, 0.5], got {self.hue}")

    def sample(self, rng: np.random.Generator) -> JitterParams:
        """Draw one set of factors from ``rng``."""
        return JitterParams(
            brightness=float(rng.uniform(1.0 - self.brightness, 1.0 + self.brightness)),
            contrast=float(rng.uniform(1.0 - self.contrast, 1.0 + self.contrast)),
            saturation=float(rng.uniform(1.0 - self.saturation, 1.0 + self.saturation)),
            hue=float(rng.uniform(-self.hue, self.hue)),
        )


def apply_jitter(image: FloatImage, params: JitterParams) -> FloatImage:
    """Jittered copy of ``image`` (HxWx3 float32 RGB in [0, 1]), clipped to [0, 1]."""
    out = image * np.float32(params.brightness)
    mean_gray = np.float32((out @ _GRAY).mean())
    out = (out - mean_gray) * np.float32(params.contrast) + mean_gray
    gray = (out @ _GRAY)[..., None]
    out = (out - gray) * np.float32(params.saturation) + gray
    if params.hue != 0.0:
        angle = 2.0 * np.pi * params.hue
        rotation = np.array(
            [
                [1.0, 0.0, 0.0],
                [0.0, np.cos(angle), -np.sin(angle)],
                [0.0, np.sin(angle), np.cos(angle)],
            ]
        )
        mix = (_YIQ_TO_RGB @ rotation @ _RGB_TO_YIQ).astype(np.float32)
        out = out @ mix.T
    return np.clip(out, 0.0, 1.0).astype(np.float32, copy=False)


MIRROR_AXES = ("x", "y")


def mirror_pose(T: NDArray[np.float64], axes: str) -> NDArray[np.float64]:
    """Relative pose [4, 4] seen in frames mirrored along ``axes`` ("", "x", "y" or "xy"):
    ``S @ T @ S`` with S negating the named camera axes."""
    diagonal = np.ones(4)
    for axis in axes:
        diagonal[MIRROR_AXES.index(axis)] = -1.0
    S = np.diag(diagonal)
    return S @ T @ S


def jitter_pair(
    prev: FloatImage, cur: FloatImage, jitter: ColorJitter, rng: np.random.Generator
) -> tuple[FloatImage, FloatImage]:
    """Apply one draw of ``jitter`` to both frames of a pair."""
    params = jitter.sample(rng)
    return apply_jitter(prev, params), apply_jitter(cur, params)
