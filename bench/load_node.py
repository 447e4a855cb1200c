"""Overload tracker_node: frames at FACTOR x the rate it processes them, for SECONDS.

    source install/setup.bash && python bench/load_node.py [--seconds 60] [--factor 2]
        [--delay 0.1] [--checkpoint CKPT]

The node runs in its own process (one torch thread, one pair at a time, stride 1,
``processing_delay`` DELAY s per frame on top of the net); this process publishes 96x72 rgb8
frames over real DDS (reliable, every 10th message malformed), after measuring the node's
processing rate. It prints the rates,
the node's final counters and whether they add up exactly (received = bad + dropped + processed
+ errors), the latency from publishing an image to receiving its pose, and the node's resident
memory over the run. The harness is remote_ros/testing/node_load.py, the same as
test_reliability_load.py's.
"""

from __future__ import annotations

import argparse
import os

from _node_bench import checkpoint_file, isolate_ros_domain, running_node


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--factor", type=float, default=2.0)
    parser.add_argument("--delay", type=float, default=0.1, help="node processing_delay, s")
    parser.add_argument("--checkpoint", help="default: a tiny random REMOTE net at 64x64")
    options = parser.parse_args()
    isolate_ros_domain()
    from remote_ros.testing.node_load import run_load

    params = [
        "frame_stride:=1",
        "pairing_tolerance:=10.0",
        f"processing_delay:={options.delay}",
        "diagnostics_period:=0.5",
        "pair_workers:=1",  # the calibration reads the one worker's processing time per frame
    ]
    with checkpoint_file(options.checkpoint) as checkpoint, running_node(checkpoint, params) as run:
        result = run_load(run.link, run.proc.pid, options.seconds, options.factor)
    code, log = run.exit_code, run.log
    c = result.counters
    accounted = c["bad"] + c["dropped"] + c["processed"] + c["errors"]
    rss = [rss for _, rss in result.rss_mib]
    print(
        f"load average {os.getloadavg()[0]:.2f}; node exit code {code}, "
        f"tracebacks in its log: {log.count('Traceback')}"
    )
    print(
        f"node capacity {result.capacity_hz:.2f} frames/s; published at "
        f"{result.publish_hz:.2f} /s ({options.factor:g}x) for {result.seconds:.1f} s: "
        f"{result.sent_frames} frames + {result.sent_bad} malformed"
    )
    print(
        f"node counted: received {c['received']}, processed {c['processed']}, dropped "
        f"{c['dropped']}, bad {c['bad']}, errors {c['errors']}, poses {c['published']}; "
        f"received == bad + dropped + processed + errors: {c['received'] == accounted}; "
        f"received == sent: {c['received'] == result.sent_frames + result.sent_bad}"
    )
    print(
        f"processed {c['processed'] / result.seconds:.2f} frames/s under load: frames offered / "
        f"processed = {result.sent_frames / max(c['processed'], 1):.2f}"
    )
    print(
        f"latency image -> pose (ms): median {result.latency_ms(0.5):.0f}, p99 "
        f"{result.latency_ms(0.99):.0f}, max {1e3 * max(result.latencies_s):.0f} "
        f"(node's own max {result.node_latency_ms_max:.0f}); processing per frame "
        f"{1e3 / result.capacity_hz:.0f} ms"
    )
    print(
        f"last pose is of the last frame sent: "
        f"{result.last_pose_stamp_ns == result.last_sent_stamp_ns}"
    )
    print(
        f"node RSS (MiB): first {rss[0]:.1f}, last {rss[-1]:.1f}, min {min(rss):.1f}, max "
        f"{max(rss):.1f}, growth (median last third - first third) {result.rss_growth_mib:+.1f}"
    )
    step = max(1, len(result.rss_mib) // 12)
    print("  " + ", ".join(f"{t:.0f}s {r:.1f}" for t, r in result.rss_mib[::step]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
