"""The tracker node's live rate on a camera stream: one pair at a time against pairs in flight.

    source install/setup.bash && python bench/live_node_rate.py [--fps 30] [--seconds 20]
        [--size 224 224] [--workers 1 2] [--backend torch] [--precision auto] [--json FILE]

For each ``--workers`` value, starts tracker_node (the shipped checkpoint, input ``--size``,
its training stride k = 4, ``pair_workers`` = that value; with 1 the torch threads are the
node's own start-up choice, with more one engine thread per pair) and publishes simulated
colon frames (256 x 256 rgb8, rendered before the clock starts) over real DDS at ``--fps`` for
``--seconds``. Prints the CPU and load, and per run: the poses received per second against the
keyframe rate the stream asks for (fps / k), the node's dropped frames, and the latency from
publishing a keyframe to receiving its pose (median and 90th percentile). The harness is the
tests' (remote_ros/testing/node_harness.py).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from functools import partial
from pathlib import Path

import numpy as np
from _node_bench import isolate_ros_domain, running_node

FRAMES = 240
"""Distinct rendered frames; the stream runs through them again (stamps go on) if longer."""
STRIDE = 4
START_NS = 1_000_000_000
"""Stamp of the first frame (a zero stamp reads as "not set")."""


def _passed(deadline: float) -> bool:
    return time.monotonic() >= deadline


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--size", type=int, nargs=2, default=[224, 224], metavar=("H", "W"))
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backend", default="torch")
    parser.add_argument("--precision", default="auto")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    options = parser.parse_args()
    isolate_ros_domain()
    from msg_bridge.image import rgb_to_image
    from msg_bridge.types import rclpy_types
    from remote_core.perf.cpu import cpu_info
    from remote_core.sim import SimConfig, Simulation
    from remote_ros.assets import default_checkpoint

    simulation = Simulation(SimConfig(scene="colon", size=(256, 256), seed=9400, frames=FRAMES))
    rendered = [simulation.frame(i).rgb for i in range(FRAMES)]
    cpu = cpu_info()
    report: dict[str, object] = {
        "cpu": cpu.to_dict(),
        "load_before": os.getloadavg(),
        "fps": options.fps,
        "size_hw": options.size,
        "frame_stride": STRIDE,
        "runs": [],
    }
    print(f"CPU: {cpu.model} (flags {' '.join(cpu.flags)}); load {os.getloadavg()}")
    types = rclpy_types()
    for workers in options.workers:
        params = [
            f"input_height:={options.size[0]}",
            f"input_width:={options.size[1]}",
            f"frame_stride:={STRIDE}",
            f"backend:={options.backend}",
            f"precision:={options.precision}",
            f"pair_workers:={workers}",
            f"torch_threads:={1 if workers > 1 else 0}",
            "diagnostics_period:=1.0",
        ]
        with running_node(default_checkpoint(), params) as run:
            link = run.link
            interval_ns = round(1e9 / options.fps)
            for index in range(2 * STRIDE + 1):  # warm-up: first pairs, then wait
                link.publish(
                    rgb_to_image(rendered[index], START_NS + index * interval_ns, "cam", types)
                )
                link.spin(0.5)
            link.wait_quiet()
            poses_before, dropped_before = len(link.pose_arrivals), link.count("dropped")
            first = index = 2 * STRIDE + 1
            began = time.monotonic()
            while (elapsed := time.monotonic() - began) < options.seconds:
                rgb = rendered[index % FRAMES]
                link.publish(rgb_to_image(rgb, START_NS + index * interval_ns, "cam", types))
                index += 1
                link.wait_for(partial(_passed, began + (index - first) / options.fps), 1.0)
            link.wait_quiet()
            arrivals = link.pose_arrivals[poses_before:]
            if not arrivals:
                raise RuntimeError(f"no pose from the node: its diagnostics {link.values()}")
            seconds = arrivals[-1][1] - began if arrivals else elapsed
            latencies = [arrived - link.sent_at[stamp] for stamp, arrived in arrivals]
            figures = {
                "pair_workers": workers,
                "frames_sent": index - first,
                "poses": len(arrivals),
                "poses_per_s": round(len(arrivals) / seconds, 3),
                "keyframes_per_s_asked": round(options.fps / STRIDE, 3),
                "dropped": link.count("dropped") - dropped_before,
                "latency_ms_median": round(1e3 * float(np.median(latencies)), 1),
                "latency_ms_p90": round(1e3 * float(np.quantile(latencies, 0.9)), 1),
            }
        report["runs"].append(figures)  # type: ignore[attr-defined]
        print(
            f"pair_workers {workers}: {figures['poses_per_s']:.2f} poses/s (the stream asks "
            f"{figures['keyframes_per_s_asked']:.2f}), {figures['dropped']} of "
            f"{figures['frames_sent']} frames dropped, latency median "
            f"{figures['latency_ms_median']} ms, p90 {figures['latency_ms_p90']} ms"
        )
    report["load_after"] = os.getloadavg()
    print(f"load after {os.getloadavg()}")
    if options.json:
        options.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
