"""The tracker node's counters and their /diagnostics message.

Counters are updated from the executor thread (receipt, decoding, drops, transport losses) and
the worker thread (tracking) under one lock. Every image message the node receives ends up in
exactly one of: ``bad`` (did not decode, or is no usable frame), ``dropped`` (replaced in the
hand-off slot by a newer frame before the worker took it), ``processed`` (handed to the tracker)
or ``errors`` (an internal error while tracking it). So at rest
``received == bad + dropped + processed + errors``, and ``processed == skipped + published +
rejected + lost + reanchored + out_of_order`` (skipped: between keyframes; rejected: failed the
tracker's frame check, the anchor kept). Bad messages and errors are also counted by kind
(``bad_<ErrorClass>``), and rejected, lost, re-anchored and out-of-order frames by the tracker's
reason (``rejected_dark``, ``lost_dark``, ``reanchored_gap``, ``out_of_order_time_jump``, ...).
Each message also carries the label-free checks of the recent pairs (``label_free_*``: the
image-check ratio, the self-consistency disagreement, the fusion's network weight; see
`NodeStats.label_free_values`) and the last pose's fused standard deviations.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from remote_core.consistency import CheckHistory
from remote_core.tracked_pose import TrackedPose, TrackState

if TYPE_CHECKING:
    from std_msgs.msg import Header

INTERVAL_KEYS = (
    "input_fps",
    "pose_fps",
    "latency_ms_mean",
    "latency_ms_max",
    "processing_ms_mean",
)
"""The values that describe only the interval since the previous message (all others are
totals or the latest state)."""

_OUTCOME_COUNTERS = {
    TrackState.INITIALIZED: "published",
    TrackState.TRACKING: "published",
    TrackState.REJECTED: "rejected",
    TrackState.LOST: "lost",
    TrackState.REANCHORED: "reanchored",
    TrackState.OUT_OF_ORDER: "out_of_order",
}


@dataclass
class _Interval:
    """Sums since the last diagnostics message."""

    received: int = 0
    dropped: int = 0
    published: int = 0
    bad: int = 0
    rejected: int = 0
    reanchored: int = 0
    transport_lost: int = 0
    latency_s: list[float] = field(default_factory=list)
    processing_s: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class Report:
    """What one diagnostics message says."""

    level: bytes
    kind: str
    """What the level is about: ok, waiting, lost, transport, dropping, bad, rejected or
    reanchored."""
    message: str
    values: dict[str, str]


class NodeStats:
    """Thread-safe frame counters, timings and the tracking state of the tracker node."""

    def __init__(self, rate_warning_ratio: float) -> None:
        self._lock = threading.Lock()
        self._rate_warning_ratio = rate_warning_ratio
        self.totals: Counter[str] = Counter()
        self.bad_by_kind: Counter[str] = Counter()
        self.by_reason: Counter[str] = Counter()
        self._interval = _Interval()
        self._started = self._interval_start = time.monotonic()
        self.trajectory_start_ns: int | None = None
        """Stamp of the frame that got the initial pose, since the last start or reset."""
        self._transport_lost_base = 0
        self._transport_lost_current = 0
        self.state = "waiting"
        self.detail = "no image received yet"
        self.rejected_detail = ""
        """Why the tracker skipped the last frame it rejected."""
        self.last_stamp_ns: int | None = None
        self.lost_since_ns: int | None = None
        """Stamp of the first frame of the current lost spell (None while not lost)."""
        self.last_latency_s: float | None = None
        self.last_processing_s: float | None = None
        self.checks = CheckHistory()
        """The label-free checks and fusion weights of the recent pairs (`label_free_values`)."""
        self.last_covariance: np.ndarray | None = None
        """The last estimate's fused pose covariance (6x6, camera frame), None without one."""

    def on_received(self, dropped_previous: bool) -> None:
        """An image message arrived (executor thread); ``dropped_previous``: it replaced one."""
        with self._lock:
            self.totals["received"] += 1
            self._interval.received += 1
            if dropped_previous:
                self.totals["dropped"] += 1
                self._interval.dropped += 1

    def on_transport_lost(self, total_count: int) -> None:
        """DDS reported ``total_count`` messages lost by the current subscription."""
        with self._lock:
            grown = total_count - self._transport_lost_current
            self._transport_lost_current = total_count
            self._interval.transport_lost += max(grown, 0)

    def on_subscription_replaced(self) -> None:
        """A new subscription starts counting its transport losses from zero."""
        with self._lock:
            self._transport_lost_base += self._transport_lost_current
            self._transport_lost_current = 0

    def on_bad(self, kind: str) -> None:
        """A message that is no usable frame (``kind``: the error's class name)."""
        with self._lock:
            self.totals["bad"] += 1
            self.bad_by_kind[kind] += 1
            self._interval.bad += 1

    def on_error(self, kind: str) -> None:
        """An internal error while tracking a frame (``kind``: the exception's class name)."""
        with self._lock:
            self.totals["errors"] += 1
            self.bad_by_kind[kind] += 1
            self._interval.bad += 1

    def on_answer(self, answer: TrackedPose | None, latency_s: float, processing_s: float) -> None:
        """The tracker's answer for one frame (None: between keyframes)."""
        with self._lock:
            self.totals["processed"] += 1
            self.last_processing_s = processing_s
            self._interval.processing_s.append(processing_s)
            if answer is None:
                self.totals["skipped"] += 1
                return
            counter = _OUTCOME_COUNTERS[answer.state]
            self.totals[counter] += 1
            if answer.reason:
                self.by_reason[f"{counter}_{answer.reason}"] += 1
            self.last_stamp_ns = answer.stamp_ns
            if answer.state is TrackState.REJECTED:  # skipped: the tracking state stays
                self._interval.rejected += 1
                self.rejected_detail = answer.detail
            elif answer.state is not TrackState.OUT_OF_ORDER:
                self.state = answer.state.value
                self.detail = answer.detail
                if answer.state is not TrackState.LOST:
                    self.lost_since_ns = None
                elif self.lost_since_ns is None:
                    self.lost_since_ns = answer.stamp_ns
            if answer.state is TrackState.TRACKING:
                self.checks.add(
                    answer.image_ratio, answer.consistency, answer.fusion, answer.image_motion_px
                )
            if answer.is_estimate:
                self.last_covariance = answer.covariance
                self.last_latency_s = latency_s
                self._interval.published += 1
                self._interval.latency_s.append(latency_s)
            if answer.state is TrackState.REANCHORED:
                self._interval.reanchored += 1
            if answer.state is TrackState.INITIALIZED:
                self.trajectory_start_ns = answer.stamp_ns

    def on_reset(self) -> None:
        with self._lock:
            self.totals["resets"] += 1
            self.state = "reset"
            self.detail = "reset: the next frame starts from the initial pose"
            self.trajectory_start_ns = None
            self.lost_since_ns = None
            self.checks.clear()
            self.last_covariance = None

    def label_free_values(self) -> dict[str, str]:
        """The /diagnostics values of the label-free checks over the recent pairs
        (`remote_core.consistency.CheckHistory.summary`; empty text where no pair gave one)
        and the last pose's fused standard deviations (``pose_std_position_m``: the root of the
        position covariance's trace, ``pose_std_rotation_deg`` likewise)."""
        with self._lock:
            summary = self.checks.summary()
            covariance = self.last_covariance
        values = {
            f"label_free_{name}": "" if not math.isfinite(value) else f"{value:.4g}"
            for name, value in summary.items()
        }
        if covariance is not None:
            diagonal = np.diag(covariance)
            values["pose_std_position_m"] = f"{math.sqrt(max(diagonal[:3].sum(), 0.0)):.4g}"
            rotation = math.degrees(math.sqrt(max(diagonal[3:].sum(), 0.0)))
            values["pose_std_rotation_deg"] = f"{rotation:.4g}"
        return values

    def on_lifecycle(self, state: str, detail: str) -> None:
        """The node's lifecycle went to ``state`` (``inactive``, ``active``)."""
        with self._lock:
            self.state = state
            self.detail = detail

    def report(self, extra: dict[str, str]) -> Report:
        """Summarise and start a new interval; ``extra`` values are added to the message."""
        now = time.monotonic()
        with self._lock:
            interval, self._interval = self._interval, _Interval()
            seconds = max(now - self._interval_start, 1e-9)
            self._interval_start = now
            values = {name: str(self.totals[name]) for name in _TOTAL_NAMES}
            values["lost_in_transport"] = str(
                self._transport_lost_base + self._transport_lost_current
            )
            values.update({f"bad_{kind}": str(n) for kind, n in sorted(self.bad_by_kind.items())})
            values.update({name: str(n) for name, n in sorted(self.by_reason.items())})
            values.update(
                state=self.state,
                detail=self.detail,
                input_fps=f"{interval.received / seconds:.2f}",
                pose_fps=f"{interval.published / seconds:.2f}",
                latency_ms_last=_ms(self.last_latency_s),
                latency_ms_mean=_ms(_mean(interval.latency_s)),
                latency_ms_max=_ms(max(interval.latency_s, default=None)),
                processing_ms_last=_ms(self.last_processing_s),
                processing_ms_mean=_ms(_mean(interval.processing_s)),
                uptime_s=f"{now - self._started:.1f}",
                trajectory_start_ns=(
                    "" if self.trajectory_start_ns is None else str(self.trajectory_start_ns)
                ),
                lost_since_ns="" if self.lost_since_ns is None else str(self.lost_since_ns),
            )
            values.update(extra)
            level, kind, message = self._judge(interval)
        values.update(self.label_free_values())
        return Report(level, kind, message, values)

    def _judge(self, interval: _Interval) -> tuple[bytes, str, str]:
        """Level, kind and one-line message of an interval (caller holds the lock)."""
        arrived = interval.received + interval.transport_lost
        if self.state == "inactive":
            return DiagnosticStatus.OK, "inactive", f"inactive: {self.detail}"
        if self.state == TrackState.LOST.value:
            return DiagnosticStatus.ERROR, "lost", f"lost: {self.detail}"
        if arrived and interval.received < self._rate_warning_ratio * arrived:
            return (
                DiagnosticStatus.WARN,
                "transport",
                (
                    f"only {interval.received} of {arrived} frames arrived "
                    f"({interval.transport_lost} lost in transport): large images need the "
                    "shared-memory profile or a reliable publisher (docs/node.md)"
                ),
            )
        if interval.dropped:
            return (
                DiagnosticStatus.WARN,
                "dropping",
                (
                    f"dropping frames: {interval.dropped} of {interval.received} replaced by newer "
                    "ones (processing slower than the camera)"
                ),
            )
        if interval.bad:
            return DiagnosticStatus.WARN, "bad", f"{interval.bad} unusable image messages"
        if interval.rejected:
            message = f"{interval.rejected} frames skipped, last: {self.rejected_detail}"
            return DiagnosticStatus.WARN, "rejected", message
        if interval.reanchored:
            return DiagnosticStatus.WARN, "reanchored", f"re-anchored: {self.detail}"
        if self.totals["received"] == 0:
            return DiagnosticStatus.WARN, "waiting", "no image received yet"
        return DiagnosticStatus.OK, "ok", self.state


_TOTAL_NAMES = (
    "received",
    "dropped",
    "processed",
    "skipped",
    "published",
    "rejected",
    "lost",
    "reanchored",
    "out_of_order",
    "bad",
    "errors",
    "resets",
)


def diagnostic_array(
    report: Report, name: str, hardware_id: str, header: Header
) -> DiagnosticArray:
    """The /diagnostics message of ``report`` with ``header`` (stamp: the last image's)."""
    status = DiagnosticStatus(
        level=report.level,
        name=name,
        message=report.message,
        hardware_id=hardware_id,
        values=[KeyValue(key=key, value=value) for key, value in report.values.items()],
    )
    return DiagnosticArray(header=header, status=[status])


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _ms(seconds: float | None) -> str:
    return "" if seconds is None else f"{seconds * 1e3:.2f}"
