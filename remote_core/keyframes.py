"""Which frame is the next keyframe: the paper's fixed stride, or the image motion it needs.

The paper pairs frames ``k`` apart (k = 4). On real endoscope video that is often too little
motion for any estimator to resolve (NOTES §6: a hand-held nasal scope's rotation moves the
image by about 0.2 px per k = 4 pair at 128 x 128), while the shipped network was trained on
pairs that move more. Keyframe-based visual odometry answers with a larger baseline: the next
keyframe comes once the image has moved enough, or at the latest after a bounded span.

`KeyframeRule` is that rule, with the stride as the earliest keyframe: a frame whose span from
the anchor (frame periods) reaches ``stride`` becomes the next keyframe when the measured image
motion between the anchor's and its network inputs (the median length of the sparse tracks of
`remote_core.image_motion`, pixels at the network input) reaches ``motion_px``, or when its span
reaches ``max_span``, whichever comes first. With ``motion_px`` 0 the rule is the fixed stride.
The tracker (`remote_core.tracker`), and through it the node, ``remote evaluate`` and the bench
scripts, all pair frames by this one rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class KeyframeRule:
    """When a frame becomes the next keyframe (module docstring)."""

    stride: int = 4
    """The earliest keyframe, in frame periods after the anchor (the paper's k)."""
    motion_px: float = 0.0
    """Median image motion (pixels at the network input) that makes a frame at or after
    ``stride`` the next keyframe; 0: the fixed stride."""
    max_span: int = 16
    """The latest keyframe, in frame periods after the anchor, when the image barely moves
    (used only with ``motion_px`` > 0)."""

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ValueError(f"frame_stride must be >= 1, got {self.stride}")
        if not (math.isfinite(self.motion_px) and self.motion_px >= 0.0):
            raise ValueError(f"keyframe_motion_px must be >= 0, got {self.motion_px}")
        if self.adaptive and self.max_span < self.stride:
            raise ValueError(
                f"keyframe_max_span must be >= frame_stride {self.stride}, got {self.max_span}"
            )

    @property
    def adaptive(self) -> bool:
        """True when the image motion decides (``motion_px`` > 0)."""
        return self.motion_px > 0.0

    @property
    def latest_span(self) -> int:
        """The span (frame periods) at which a frame is the next keyframe whatever it shows."""
        return self.max_span if self.adaptive else self.stride

    def training_spans(self) -> tuple[int, ...]:
        """The pair spacings (frame periods) training samples to match the rule: the stride
        and its multiples up to ``max_span`` (the stride alone for the fixed stride)."""
        if not self.adaptive:
            return (self.stride,)
        return tuple(range(self.stride, self.max_span + 1, self.stride))

    def ready(self, span: float, motion_px: float) -> bool:
        """Whether a frame at ``span`` frame periods after the anchor (at or past the earliest
        keyframe) with ``motion_px`` measured image motion (NaN: not measurable, e.g. too few
        points tracked) is the next keyframe."""
        if not self.adaptive or math.floor(span + 0.5) >= self.max_span:
            return True
        return bool(motion_px >= self.motion_px)


def describe_rule(rule: KeyframeRule) -> str:
    """One phrase for logs and diagnostics, e.g. ``stride 4`` or ``keyframes at 1.5 px of image
    motion, frames 4 to 16 after the last``."""
    if not rule.adaptive:
        return f"stride {rule.stride}"
    return (
        f"keyframes at {rule.motion_px:g} px of image motion, frames {rule.stride} to "
        f"{rule.max_span} after the last"
    )
