"""tracker_node's message-lost counter over real DDS (issue 15: `_on_message_lost`).

Full-HD best-effort frames over plain UDP (Fast DDS defaults: an empty profiles file instead of
the shared-memory one) lose fragments on loopback, and DDS reports the lost samples to the
node's subscription; the node must count them as `lost_in_transport` and say so in exactly the
/diagnostics intervals where too few frames arrived.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from remote_ros.testing.node_harness import tiny_checkpoint
from remote_ros.testing.ros_util import (
    Collector,
    diagnostic_values,
    finish,
    ros_node,
    spin_until,
    start,
    stop,
)

TOPIC = "/camera/image_raw"
COUNTERS = ("received", "lost_in_transport")
RATIO = 0.99
"""The node's rate_warning_ratio here: one frame lost among the 5 of an interval warns."""
PUBLISHER = "remote_ros.testing.frame_publisher"  # run as python -m


@pytest.mark.e2e
@pytest.mark.slow
def test_frames_lost_in_transport_are_counted(tmp_path: Path, monkeypatch) -> None:
    profiles = tmp_path / "fastdds_defaults.xml"
    profiles.write_text(
        '<?xml version="1.0"?>\n'
        '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"/>\n'
    )
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(profiles))
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt")
    node = start(
        "tracker_node", "--ros-args", "-r", f"image:={TOPIC}", "-p", f"checkpoint:={checkpoint}",
        "-p", "torch_threads:=1", "-p", "backend:=torch", "-p", "qos:=best_effort",
        "-p", "diagnostics_period:=0.5",
        "-p", f"rate_warning_ratio:={RATIO}",
    )  # fmt: skip
    try:
        count = 40  # enough that some frames arrive: a loss is seen as a gap after one
        with ros_node("transport_test") as (test_node, executor):
            diagnostics = Collector(test_node, DiagnosticArray, "/diagnostics", 50)
            assert spin_until(executor, diagnostics.matched, 90.0), "node did not come up"
            publisher = subprocess.Popen(
                [sys.executable, "-m", PUBLISHER, "--topic", TOPIC, "--width", "1920", "--height",
                 "1080", "--count", str(count), "--rate", "10", "--reliability", "best_effort"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            code, output = finish(publisher, 90.0)
            assert code == 0, output

            def values() -> dict[str, str]:
                return diagnostic_values(diagnostics.messages[-1]) if diagnostics.messages else {}

            assert spin_until(
                executor, lambda: int(values().get("lost_in_transport") or 0) > 0, 10.0
            ), values()
            received, lost = int(values()["received"]), int(values()["lost_in_transport"])
            assert received < count and received + lost <= count, values()
            # Each message's interval, from the totals of consecutive messages: the node warns
            # exactly where fewer than RATIO of the frames that arrived or were lost arrived.
            before = {"received": 0, "lost_in_transport": 0}
            expected_warnings = 0
            for msg in diagnostics.messages:
                status, totals = msg.status[0], diagnostic_values(msg)
                got, lost_now = (int(totals[k]) - int(before[k]) for k in COUNTERS)
                before = totals
                expected = totals["state"] not in ("inactive", "lost") and got < RATIO * (
                    got + lost_now
                )
                warned = status.level == DiagnosticStatus.WARN
                assert (warned and "lost in transport" in status.message) == expected, (
                    got, lost_now, totals["state"], status.message
                )  # fmt: skip
                expected_warnings += expected
            assert expected_warnings >= 1  # a loss among the few frames of an interval
    finally:
        node_code, node_output = stop(node)
    assert node_code == 0 and "Traceback" not in node_output, node_output
