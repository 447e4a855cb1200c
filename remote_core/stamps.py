"""A stream's time line: which frame stamps to take, so one hostile stamp cannot hijack it.

Camera stamps normally increase by about one frame period. `StampTimeline` takes each stamp in
arrival order and says what it is:

- ``NEXT``: after the previous stamp and no further than the jump limit: the time line moves on.
- ``STALE``: not after the previous stamp but no further back than the limit (a duplicate, a late
  or reordered frame): ignored, the time line stays.
- ``HELD``: further than the limit ahead of or behind the previous stamp. It is ignored and held:
  one frame far in the future (a bad clock, a hostile message) must not make every later frame
  look out of order, and one stray old frame must not rewind the time line.
- ``JUMPED``: the stamp confirms the held jump, so the time line really jumped (the camera's clock
  was set, a bag was restarted or looped): the time line continues from this stamp. A jump ahead
  is confirmed by the next stamp being after the held one; a jump back by the next stamp being
  after the held one and within the limit of it (so the stream resumed from there). Any other
  next stamp drops the held one and is judged against the time line as usual.

The jump limit is the caller's (it depends on the frame period); `jump_limit_ns` gives the one the
tracker and its period estimate use. Stamps are integer nanoseconds. Not thread-safe.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

NS_PER_S = 1_000_000_000
MIN_JUMP_LIMIT_NS = NS_PER_S
"""The jump limit while the frame period is unknown, and its least value: 1 s."""


class StampVerdict(enum.StrEnum):
    """What a stamp is to the time line (see the module docstring)."""

    NEXT = "next"
    STALE = "stale"
    HELD = "held"
    JUMPED = "jumped"


@dataclass(frozen=True)
class StampStep:
    """The verdict on one stamp and, for HELD and JUMPED, the jump: held stamp - previous, ns."""

    verdict: StampVerdict
    jump_ns: int = 0


def jump_limit_ns(period_ns: int | None, periods: float) -> int:
    """``periods`` frame periods, at least 1 s; 1 s while the period is unknown (None)."""
    if period_ns is None:
        return MIN_JUMP_LIMIT_NS
    return max(MIN_JUMP_LIMIT_NS, round(periods * period_ns))


class StampTimeline:
    """The time line of one stream of stamps; `step` judges each stamp in arrival order."""

    def __init__(self) -> None:
        self.last_ns: int | None = None
        """The newest stamp on the time line (None before the first)."""
        self._held_ns: int | None = None
        self._held_jump_ns = 0

    def restart(self) -> None:
        """Forget the time line: the next stamp starts a new one (after a reset)."""
        self.last_ns = None
        self._held_ns = None

    def step(self, stamp_ns: int, limit_ns: int) -> StampStep:
        """Judge ``stamp_ns`` against the time line; a jump is more than ``limit_ns`` either way."""
        last = self.last_ns
        if last is None:
            self.last_ns = stamp_ns
            return StampStep(StampVerdict.NEXT)
        held, self._held_ns = self._held_ns, None
        if held is not None and self._confirms(held, stamp_ns, last, limit_ns):
            self.last_ns = stamp_ns
            return StampStep(StampVerdict.JUMPED, self._held_jump_ns)
        delta = stamp_ns - last
        if abs(delta) > limit_ns:
            self._held_ns, self._held_jump_ns = stamp_ns, delta
            return StampStep(StampVerdict.HELD, delta)
        if delta <= 0:
            return StampStep(StampVerdict.STALE)
        self.last_ns = stamp_ns
        return StampStep(StampVerdict.NEXT)

    @staticmethod
    def _confirms(held: int, stamp_ns: int, last: int, limit_ns: int) -> bool:
        if held > last:
            return stamp_ns > held
        return held < stamp_ns <= held + limit_ns
