"""Overload a tracker_node process (test_reliability_load.py and bench/load_node.py).

`run_load` first measures how fast the node processes frames (its fastest
``processing_ms_mean`` while frames come slowly), then publishes frames at ``factor`` times that
rate for ``duration_s`` seconds (every ``bad_every``-th message a malformed one), sampling the
node's resident memory once a second, and finally waits until the node's diagnostics account for
every message. The `LoadResult` holds what the test asserts and the benchmark prints.
"""

from __future__ import annotations

import functools
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray

from msg_bridge.image import rgb_to_image
from msg_bridge.stamp import NS_PER_S
from msg_bridge.types import rclpy_types
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.node_harness import NodeLink, rss_mib

TYPES = rclpy_types()
FRAME_H, FRAME_W = 72, 96
PERIOD_NS = 50_000_000
START_NS = 500 * NS_PER_S
CALIBRATION_WARMUP = 2
CALIBRATION_FRAMES = 6
CALIBRATION_INTERVAL_S = 0.6
COUNTERS = (
    "received", "processed", "dropped", "bad", "errors", "published", "skipped", "rejected",
    "lost", "reanchored", "out_of_order", "reanchored_gap",
)  # fmt: skip


@dataclass
class LoadResult:
    """What one overload run measured (times in seconds unless the name says ms)."""

    capacity_hz: float
    """Frames per second the node processes (1 / its mean processing time per frame)."""
    publish_hz: float
    seconds: float
    sent_frames: int
    sent_bad: int
    counters: dict[str, int]
    """The node's final diagnostics counters (received, processed, dropped, bad, ...)."""
    latencies_s: list[float]
    """Publication of each image to the arrival of its pose, for every pose of the load phase."""
    node_latency_ms_max: float
    rss_mib: list[tuple[float, float]] = field(default_factory=list)
    """(seconds since the load phase began, node RSS MiB), about once a second."""
    last_sent_stamp_ns: int = 0
    """Stamp of the last well-formed frame sent (a malformed one never gets a pose)."""
    last_pose_stamp_ns: int = 0

    @property
    def rss_growth_mib(self) -> float:
        """Median RSS of the last third of the samples minus that of the first third."""
        values = [rss for _, rss in self.rss_mib]
        third = max(1, len(values) // 3)
        return statistics.median(values[-third:]) - statistics.median(values[:third])

    def latency_ms(self, quantile: float) -> float:
        return 1e3 * float(np.quantile(self.latencies_s, quantile))


class _Frames:
    def __init__(self) -> None:
        self.index = 0
        self.last_good_stamp = 0

    def next(self, bad: bool = False) -> object:
        stamp = START_NS + self.index * PERIOD_NS
        msg = rgb_to_image(synthetic_frame(self.index, FRAME_H, FRAME_W), stamp, "cam", TYPES)
        self.index += 1
        if bad:
            msg.data = bytes(msg.data)[: len(msg.data) // 2]
        else:
            self.last_good_stamp = stamp
        return msg


def measure_capacity_hz(link: NodeLink, frames: _Frames) -> float:
    """Publish CALIBRATION_FRAMES slowly; 1 / the node's fastest processing time per frame
    after the first CALIBRATION_WARMUP (the first pairs also build the network's caches).

    The fastest, not the median: the load must stay above twice what the node can do even when
    a shared machine runs it faster during the load than during the calibration."""
    means = []
    for index in range(CALIBRATION_WARMUP + CALIBRATION_FRAMES):
        link.publish(frames.next())
        link.spin(CALIBRATION_INTERVAL_S)
        mean = link.values().get("processing_ms_mean")
        if mean and index >= CALIBRATION_WARMUP:
            means.append(float(mean))
    if not means:
        raise RuntimeError(f"no processing time in the node's diagnostics: {link.values()}")
    return 1e3 / min(means)


def run_load(
    link: NodeLink, pid: int, duration_s: float, factor: float = 2.0, bad_every: int = 10
) -> LoadResult:
    """Publish at ``factor`` x the node's capacity for ``duration_s``; see the module docstring."""
    frames = _Frames()
    capacity_hz = measure_capacity_hz(link, frames)
    if not link.wait_settled():
        raise RuntimeError(f"calibration frames not accounted for: {link.values()}")
    before = {key: link.count(key) for key in COUNTERS}
    poses_before = len(link.pose_arrivals)
    publish_hz = factor * capacity_hz
    interval = 1.0 / publish_hz
    began = time.monotonic()
    next_publish, next_sample = began, began
    sent_frames = sent_bad = 0
    samples: list[tuple[float, float]] = []
    while (now := time.monotonic()) < began + duration_s:
        if now >= next_sample:
            samples.append((now - began, rss_mib(pid)))
            next_sample += 1.0
        bad = bad_every > 0 and (sent_frames + sent_bad + 1) % bad_every == 0
        link.publish(frames.next(bad))
        sent_bad += bad
        sent_frames += not bad
        next_publish += interval
        link.wait_for(functools.partial(_reached, next_publish), duration_s)
    seconds = time.monotonic() - began
    if not link.wait_settled():
        raise RuntimeError(f"the node did not account for every message: {link.values()}")
    last_sent = frames.last_good_stamp
    link.wait_for(lambda: bool(link.pose_arrivals) and link.pose_arrivals[-1][0] == last_sent, 10.0)
    samples.append((time.monotonic() - began, rss_mib(pid)))
    counters = {key: link.count(key) - before[key] for key in COUNTERS}
    arrivals = link.pose_arrivals[poses_before:]
    latencies = [arrived - link.sent_at[stamp] for stamp, arrived in arrivals]
    return LoadResult(
        capacity_hz=capacity_hz,
        publish_hz=publish_hz,
        seconds=seconds,
        sent_frames=sent_frames,
        sent_bad=sent_bad,
        counters=counters,
        latencies_s=latencies,
        node_latency_ms_max=max(
            (_value(m, "latency_ms_max") for m in link.diagnostics.messages), default=0.0
        ),
        rss_mib=samples,
        last_sent_stamp_ns=last_sent,
        last_pose_stamp_ns=arrivals[-1][0] if arrivals else 0,
    )


def _reached(deadline: float) -> bool:
    """Whether time.monotonic() has reached ``deadline``."""
    return time.monotonic() >= deadline


def _value(msg: DiagnosticArray, key: str) -> float:
    for kv in msg.status[0].values:
        if kv.key == key:
            return float(kv.value or 0.0)
    return 0.0
