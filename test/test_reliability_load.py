"""tracker_node overloaded: images at twice the rate it can process them (issue 8, load).

The node (its own process, ``processing_delay`` 0.1 s on top of the net, so its rate is known and
low) gets frames at 2x the rate it measured processing them, every 10th message malformed. It
must work on the newest frame (latency bounded, the last frame sent is the last pose out), drop
the rest and count them exactly (received = bad + dropped + processed + errors, from
/diagnostics), and keep its memory flat. Both runs, a minute and 10 s, are `slow` (the default
set checks dropping in test_tracker_node.py). Figures: bench/load_node.py and docs/reliability.md.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from remote_ros.testing.node_harness import NodeLink, start_tracker_node
from remote_ros.testing.node_load import LoadResult, run_load
from remote_ros.testing.ros_util import ros_node, stop

NODE_PARAMS = (
    "frame_stride:=1",
    "pairing_tolerance:=10.0",
    "processing_delay:=0.1",
    "diagnostics_period:=0.5",
    "pair_workers:=1",  # the calibration reads the one worker's processing time per frame
)
RSS_GROWTH_LIMIT_MIB = 25.0


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint_file: Path) -> Path:
    return tiny_checkpoint_file


def overload(checkpoint: Path, duration_s: float) -> LoadResult:
    proc = start_tracker_node(checkpoint, *NODE_PARAMS)
    try:
        with ros_node("load_test") as (node, executor):
            link = NodeLink(node, executor)
            assert link.wait_ready(), f"node did not come up: {stop(proc)[1]}"
            result = run_load(link, proc.pid, duration_s)
            assert proc.poll() is None, "the node died"
    finally:
        code, log = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in log, log
    return result


def check(result: LoadResult) -> None:
    counts = result.counters
    sent = result.sent_frames + result.sent_bad
    assert result.publish_hz >= 1.9 * result.capacity_hz
    # Exact accounting: nothing lost in transport, every message in exactly one counter.
    assert counts["received"] == sent, (counts, sent)
    assert counts["bad"] == result.sent_bad and counts["errors"] == 0, counts
    assert counts["received"] == sum(counts[k] for k in ("bad", "dropped", "processed", "errors"))
    assert counts["processed"] + counts["dropped"] == result.sent_frames
    assert counts["dropped"] >= 0.25 * result.sent_frames, counts
    # Every processed frame gives a pose, but for a re-anchor on a gap: a stall of the node
    # longer than the pairing window (11 frame periods, 0.9 s at this rate) on a loaded machine.
    outcomes = ("published", "skipped", "rejected", "lost", "reanchored", "out_of_order")
    assert counts["processed"] == sum(counts[k] for k in outcomes), counts
    assert counts["reanchored"] == counts["reanchored_gap"], counts
    assert counts["published"] + counts["reanchored"] >= counts["processed"] - 1, counts
    assert counts["published"] >= 0.95 * counts["processed"], counts
    # The newest frame is processed: the last frame sent gives the last pose, latency bounded.
    assert result.last_pose_stamp_ns == result.last_sent_stamp_ns
    processing_s = 1.0 / result.capacity_hz
    assert max(result.latencies_s) < 3.0 * processing_s + 0.5, (
        max(result.latencies_s),
        processing_s,
    )
    # Memory stays flat (nothing queues up).
    assert len(result.rss_mib) >= result.seconds - 1
    assert result.rss_growth_mib < RSS_GROWTH_LIMIT_MIB, result.rss_mib


@pytest.mark.e2e
@pytest.mark.slow
def test_ten_seconds_at_twice_the_rate_the_node_can_process(checkpoint: Path) -> None:
    check(overload(checkpoint, 10.0))


@pytest.mark.slow
@pytest.mark.e2e
def test_a_minute_at_twice_the_rate_the_node_can_process(checkpoint: Path) -> None:
    check(overload(checkpoint, 60.0))
