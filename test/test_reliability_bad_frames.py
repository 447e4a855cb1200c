"""Transient bad frames must not break the chain (issue 15), offline and live over real DDS.

A black, saturated or differently sized frame, or a malformed message, between valid frames used
to cost the tracker its anchor, so a stream with recurring bad frames never gave a pose. Now a
bad frame is skipped and counted, the next good frame pairs with the last good anchor, and
malformed messages (also the 2x60000 mono8 image) are refused before the tracker.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticStatus

from msg_bridge import image as msg_image
from msg_bridge.pose import pose_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.evaluate import track_sequence
from remote_core.frames import MAX_FRAME_ASPECT, MIN_FRAME_SIDE
from remote_core.tracked_pose import TrackedPose, TrackState
from remote_core.tracker_options import load_tracker
from remote_core.train.sources import InMemorySequence, simulate_sequence
from remote_ros.node_diagnostics import NodeStats
from remote_ros.testing.hostile_publisher import build_stream
from remote_ros.testing.node_fuzz import outcome_of
from remote_ros.testing.node_harness import (
    NodeLink,
    output_problems,
    start_tracker_node,
)
from remote_ros.testing.ros_util import ros_node, stop
from remote_ros.tracker_node import LOG_INTERVAL_S

PUBLISHER = "remote_ros.testing.hostile_publisher"  # run as python -m
SLOTS, WIDTH, HEIGHT, RATE = 120, 640, 360, 30.0
STRIDE = 4
MAX_ATE_RATIO = 1.25


def test_the_tracker_and_msg_bridge_share_the_geometry_limits() -> None:
    assert MIN_FRAME_SIDE == msg_image.MIN_FRAME_SIDE
    assert MAX_FRAME_ASPECT == msg_image.MAX_FRAME_ASPECT


def test_rejected_frames_are_counted_by_reason_without_changing_the_state() -> None:
    stats = NodeStats(rate_warning_ratio=0.5)
    stats.on_received(dropped_previous=False)
    stats.on_answer(TrackedPose(1, np.eye(4), TrackState.TRACKING, 1, 0.0), 0.01, 0.01)
    report = stats.report({})
    assert (report.level, report.values["state"]) == (DiagnosticStatus.OK, "tracking")
    black = TrackedPose(2, np.eye(4), TrackState.REJECTED, 1, 0.0, detail="frame too dark",
                        reason="dark")  # fmt: skip
    stats.on_received(dropped_previous=False)
    stats.on_answer(black, 0.01, 0.01)
    report = stats.report({})
    assert (report.level, report.kind) == (DiagnosticStatus.WARN, "rejected")
    assert "frame too dark" in report.message and report.values["state"] == "tracking"
    assert report.values["rejected"] == "1" and report.values["rejected_dark"] == "1"
    assert report.values["lost"] == "0"


@pytest.fixture(scope="module")
def shipped() -> Iterator[Path]:
    """The shipped checkpoint, run on one torch thread (the cores are shared; restored after)."""
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        path = default_checkpoint()
    except MissingAssetError as exc:
        pytest.skip(str(exc))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield path
    torch.set_num_threads(threads)


def _blacked_out(seq: InMemorySequence, every: int) -> InMemorySequence:
    """``seq`` with frames every-1, 2*every-1, ... all black."""
    frames = [np.zeros_like(seq.frame(i)) if i % every == every - 1 else seq.frame(i)
              for i in range(len(seq))]  # fmt: skip
    return InMemorySequence(name=f"{seq.name} (every {every}th black)", frames=frames,
                            stamps_ns=seq.stamps_ns, poses=seq.poses, K=seq.K)  # fmt: skip


@pytest.mark.slow
def test_every_7th_frame_black_keeps_the_trajectory_of_the_clean_sequence(shipped) -> None:
    """The shipped checkpoint on a held-out simulated colon sequence (the recipe's 128x128
    frames): every 7th frame black costs at most 1.25x the clean ATE, and nothing is lost."""
    seq = simulate_sequence("sim:3100:160:colon:128x128")
    tracker = load_tracker(shipped, frame_stride=STRIDE, precision="fp32").tracker
    clean = track_sequence(tracker, seq)
    blacked = track_sequence(tracker, _blacked_out(seq, 7))
    assert blacked.states.get("rejected", 0) >= 3, blacked.states
    assert "lost" not in blacked.states and "reanchored" not in blacked.states, blacked.states
    assert len(blacked.indices) >= 0.9 * len(clean.indices)
    ate_clean = clean.metrics()["ATE"]["mean"]
    ate_blacked = blacked.metrics()["ATE"]["mean"]
    assert ate_blacked <= MAX_ATE_RATIO * ate_clean, (ate_blacked, ate_clean)


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint_file: Path) -> Path:
    return tiny_checkpoint_file


SIBLING_SLOTS, SIBLING_WIDTH, SIBLING_HEIGHT = 28, 160, 96


def test_bad_frames_between_valid_ones_cost_no_pose_in_process(checkpoint: Path) -> None:
    """The live stream's logic with the node in this process (`node_in_process.py`), fed one
    frame slot (frame, then malformed message) at a time once the node has accounted for the
    last: nothing is dropped, so the node must publish exactly the poses of an offline Tracker
    fed the decodable frames, and count every malformed message by kind."""
    from node_in_process import tracker_node_in_process

    from remote_core.tracker_options import load_tracker

    stream = build_stream(SIBLING_SLOTS, SIBLING_HEIGHT, SIBLING_WIDTH, 2_000_000_000,
                          33_333_333, rclpy_types())  # fmt: skip
    refused = Counter(outcome_of(msg) for _, msg in stream)
    del refused["track"]
    offline = load_tracker(checkpoint, frame_stride=STRIDE).tracker
    answers = [offline.push(msg_image.image_to_frame(msg), stamp_to_ns(msg.header.stamp))
               for _, msg in stream if outcome_of(msg) == "track"]  # fmt: skip
    expected = [(a.stamp_ns, a.pose) for a in answers if a is not None and a.is_estimate]
    assert len(expected) >= SIBLING_SLOTS // STRIDE
    with tracker_node_in_process(checkpoint, "diagnostics_period:=0.1") as (_node, link):
        assert link.wait_ready(60.0)
        for index in range(0, len(stream), 2):
            for _, msg in stream[index : index + 2]:
                link.publish(msg)
            assert link.wait_settled(60.0), link.values()
        assert link.wait_for(lambda: link.count("published") == len(link.poses.messages), 60.0)
        values = link.values()
    assert values["dropped"] == "0" and values["errors"] == "0", values
    assert int(values["bad"]) == sum(refused.values()), values
    for kind, count in refused.items():
        assert int(values[f"bad_{kind}"]) == count, (kind, values)
    got = [(stamp_to_ns(m.header.stamp), pose_to_matrix(m)) for m in link.poses.messages]
    assert [stamp for stamp, _ in got] == [stamp for stamp, _ in expected]
    for (_, pose), (_, want) in zip(got, expected, strict=True):
        np.testing.assert_allclose(pose, want, atol=1e-6)
    assert values["lost"] == "0", values


@pytest.mark.slow  # in-process sibling: the test above
@pytest.mark.e2e
def test_a_live_stream_with_bad_frames_between_the_valid_ones_keeps_giving_poses(
    checkpoint: Path,
) -> None:
    stream = build_stream(SLOTS, HEIGHT, WIDTH, 2_000_000_000, 33_333_333, rclpy_types())
    refused = Counter(outcome_of(msg) for _, msg in stream)
    del refused["track"]
    valid_stamps = {stamp_to_ns(msg.header.stamp) for kind, msg in stream if kind == "valid"}
    keyframes = 1 + (SLOTS - 1) // STRIDE
    proc = start_tracker_node(checkpoint, "diagnostics_period:=0.2")
    try:
        with ros_node("bad_frames_test") as (node, executor):
            link = NodeLink(node, executor)
            assert link.wait_ready(), f"node did not come up: {stop(proc)[1]}"
            began = time.monotonic()
            publisher = subprocess.Popen(
                [sys.executable, "-m", PUBLISHER, "--count", str(SLOTS), "--rate", str(RATE),
                 "--width", str(WIDTH), "--height", str(HEIGHT)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert link.wait_for(lambda: publisher.poll() is not None, 60.0), "publisher hung"
            out, err = publisher.communicate()
            assert publisher.returncode == 0, err
            sent = json.loads(out.strip().splitlines()[-1])["sent"]

            def settled() -> bool:
                values = link.values()
                parts = ("bad", "dropped", "processed", "errors")
                return bool(values) and int(values["received"]) == sent == sum(
                    int(values[k]) for k in parts
                )

            assert link.wait_for(settled, 30.0), link.values()
            link.spin(0.5)
            elapsed = time.monotonic() - began
            values = link.values()
            assert proc.poll() is None, "the node died"
    finally:
        code, log = stop(proc, signal.SIGINT)
    assert code == 0 and "Traceback" not in log, log

    # Every malformed message is refused and counted by kind; nothing else is an error.
    assert sent == len(stream)
    assert int(values["bad"]) == sum(refused.values()), values
    for kind, count in refused.items():
        assert int(values[f"bad_{kind}"]) == count, (kind, values)
    assert refused["ImageGeometryError"] == SLOTS // 5  # the 2x60000 mono8 images
    assert values["errors"] == "0"
    outcomes = ("skipped", "published", "rejected", "lost", "reanchored", "out_of_order")
    assert int(values["processed"]) == sum(int(values[k]) for k in outcomes), values

    # Poses for most keyframes, only for valid frames, every one finite with a unit quaternion.
    # On a loaded machine the node drops frames it cannot keep up with (counted): then most of
    # the keyframe candidates it did track (processed, less the frames between keyframes).
    stamps = [stamp_to_ns(m.header.stamp) for m in link.poses.messages]
    if values["dropped"] == "0":
        assert len(stamps) >= keyframes / 2, (len(stamps), keyframes, values)
    # With drops: the node still takes a quarter of the valid frames (it took 24 of 103 at load
    # average 16 on the 2 cores, 8x; far more at the 2x of flake_hunt.sh), and gives a pose for
    # at least half of the keyframe candidates it took (no floor: 5 poses once passed here).
    valid = sum(kind == "valid" for kind, _ in stream)
    assert int(values["processed"]) - int(values["rejected"]) >= valid / 4, (valid, values)
    candidates = int(values["processed"]) - int(values["skipped"]) - int(values["rejected"])
    assert len(stamps) >= candidates / 2, (len(stamps), candidates, values)
    assert set(stamps) <= valid_stamps and stamps == sorted(stamps)
    assert int(values["published"]) == len(stamps)
    checked, problems = output_problems(link)
    assert problems == [] and checked >= 3 * len(stamps)

    # Each kind of refusal is logged, at most once per LOG_INTERVAL_S.
    most = math.ceil(elapsed / LOG_INTERVAL_S) + 1
    for kind in refused:
        lines = re.findall(rf"image message rejected \({kind}\)", log)
        assert 1 <= len(lines) <= most, (kind, len(lines), most)
