"""The tracker node's live rate on a camera stream, with the node's defaults (issue 22's figure).

    source install/setup.bash && python bench/live_node_rate.py [--fps 30] [--seconds 20]
        [--size H W] [--workers N ...] [--backend B] [--precision P] [--json FILE]
        [--profile DIR]

Starts tracker_node with the shipped checkpoint and the node's own defaults: its network size
(the checkpoint's, 128 x 128 for the shipped one), its training stride, ``backend`` auto,
``precision`` auto, ``pair_workers`` 0 (auto: the free cores), ``torch_threads`` 0, ``qos``
auto. Each option given replaces one default: ``--size`` sets ``input_height``/``input_width``;
each ``--workers`` value is a run at that ``pair_workers`` (with more than 1, one engine thread
per pair, as the node does); ``--backend``/``--precision`` set those parameters. The first
start with a checkpoint builds the ONNX Runtime network (int8 where it passes its accuracy
check) and keeps it in the build cache; later starts read it back, so run once to warm the
cache before taking a figure.

It publishes simulated colon frames (256 x 256 rgb8, rendered before the clock starts) over real
DDS at ``--fps`` for ``--seconds`` from this process (the publisher shares the cores with the
node, as a camera driver on the robot's computer would). Prints the CPU and load, and per run:
poses received per second against the keyframe rate the stream asks for (fps / k, k the node's
stride from its diagnostics), the node's dropped frames and keyframes it re-anchored on (taken
more than stride + tolerance periods after their anchor, so no pose), this process's CPU share
(the publisher's, in cores), and the latency from publishing a
keyframe to receiving its pose: median and 90th percentile in ms and in *pair times*, the
stream's keyframe period k / fps (the time real time allows one pair; the acceptance asks a
median of at most 1.5).

``--profile DIR`` runs the node under bench/live_node_profile.py, a sampler inside its process,
for the timed window: per thread CPU seconds and the shares of its busy samples by part
(engine, decoding, preprocessing, publishing, rclpy), one JSON per run in DIR, summarised here.
The harness is the tests' (remote_ros/testing/node_harness.py).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import time
from functools import partial
from pathlib import Path

import numpy as np
from _node_bench import isolate_ros_domain, running_node

FRAMES = 240
"""Distinct rendered frames; the stream runs through them again (stamps go on) if longer."""
START_NS = 1_000_000_000
"""Stamp of the first frame (a zero stamp reads as "not set")."""
START_TIMEOUT_S = 900.0
"""How long the node may take to come up: a first ONNX Runtime int8 build of a checkpoint
(export, calibration, accuracy check) takes minutes on a loaded 2-core machine."""
WARMUP_FRAMES = 13
"""Frames sent one at a time before the clock starts: the first pairs (and a stride estimate)."""


def _passed(deadline: float) -> bool:
    return time.monotonic() >= deadline


def node_params(options: argparse.Namespace, workers: int | None) -> list[str]:
    """The node's parameters for one run: the node's own defaults (the table's, also where
    the test harness would pin another value) with the options given on top."""
    from remote_ros.node_params import PARAMETERS
    from remote_ros.testing.node_harness import HARNESS_PARAMETERS

    defaults = {spec.name: spec.default for spec in PARAMETERS}
    params = {name: defaults[name] for name in HARNESS_PARAMETERS}
    params["diagnostics_period"] = 1.0
    if options.size:
        params["input_height"], params["input_width"] = options.size
    if options.backend:
        params["backend"] = options.backend
    if options.precision:
        params["precision"] = options.precision
    if options.keyframe_motion_px is not None:
        params["keyframe_motion_px"] = options.keyframe_motion_px
    if workers is not None:
        params["pair_workers"] = workers
        params["torch_threads"] = 1 if workers > 1 else 0
    return [f"{name}:={_ros_value(value)}" for name, value in params.items()]


def _ros_value(value: object) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument(
        "--size", type=int, nargs=2, default=None, metavar=("H", "W"),
        help="network input size (default: the checkpoint's)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, nargs="+", default=[None],
        help="pair_workers, one run each (default: the node's, 0 = auto)",
    )  # fmt: skip
    parser.add_argument("--backend", default="", help="default: the node's (auto)")
    parser.add_argument("--precision", default="", help="default: the node's (auto)")
    parser.add_argument(
        "--keyframe-motion-px", type=float,
        help="the node's keyframe_motion_px (default: the checkpoint's rule; 0: fixed stride)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--profile", type=Path, help="profile the node; JSON files in this folder")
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
        "runs": [],
    }
    print(f"CPU: {cpu.model} (flags {' '.join(cpu.flags)}); load {os.getloadavg()}")
    types = rclpy_types()
    for workers in options.workers:
        params = node_params(options, workers)
        profile = _profile_path(options.profile, workers)
        with running_node(default_checkpoint(), params, START_TIMEOUT_S, profile) as run:
            link = run.link
            interval_ns = round(1e9 / options.fps)
            for index in range(WARMUP_FRAMES):  # warm-up: first pairs, then wait
                link.publish(
                    rgb_to_image(rendered[index], START_NS + index * interval_ns, "cam", types)
                )
                link.spin(0.5)
            link.wait_quiet()
            stride = int(link.values().get("frame_stride") or 0)
            if stride < 1:
                raise RuntimeError(f"the node's diagnostics give no frame_stride: {link.values()}")
            poses_before, dropped_before = len(link.pose_arrivals), link.count("dropped")
            reanchored_before = link.count("reanchored")
            first = index = WARMUP_FRAMES
            if profile is not None:
                run.proc.send_signal(signal.SIGUSR1)
            began, publisher_cpu = time.monotonic(), time.process_time()
            while (elapsed := time.monotonic() - began) < options.seconds:
                rgb = rendered[index % FRAMES]
                link.publish(rgb_to_image(rgb, START_NS + index * interval_ns, "cam", types))
                index += 1
                link.wait_for(partial(_passed, began + (index - first) / options.fps), 1.0)
            publisher_cpu = time.process_time() - publisher_cpu
            if profile is not None:
                run.proc.send_signal(signal.SIGUSR2)
            link.wait_quiet()
            arrivals = link.pose_arrivals[poses_before:]
            if not arrivals:
                raise RuntimeError(f"no pose from the node: its diagnostics {link.values()}")
            seconds = arrivals[-1][1] - began if arrivals else elapsed
            latencies = [arrived - link.sent_at[stamp] for stamp, arrived in arrivals]
            pair_time_s = stride / options.fps
            spans = np.diff([stamp for stamp, _ in arrivals]) / interval_ns
            median, p90 = float(np.median(latencies)), float(np.quantile(latencies, 0.9))
            figures = {
                "pair_workers": "default" if workers is None else workers,
                "params": params,
                "frame_stride": stride,
                "keyframe_rule": link.values().get("keyframe_rule", ""),
                "keyframe_span_median": float(np.median(spans)) if len(spans) else None,
                "frames_sent": index - first,
                "poses": len(arrivals),
                "poses_per_s": round(len(arrivals) / seconds, 3),
                "keyframes_per_s_asked": round(options.fps / stride, 3),
                "dropped": link.count("dropped") - dropped_before,
                "reanchored": link.count("reanchored") - reanchored_before,
                "publisher_cpu_share": round(publisher_cpu / elapsed, 3),
                "latency_ms_median": round(1e3 * median, 1),
                "latency_ms_p90": round(1e3 * p90, 1),
                "pair_time_ms": round(1e3 * pair_time_s, 1),
                "latency_pair_times_median": round(median / pair_time_s, 2),
                "latency_pair_times_p90": round(p90 / pair_time_s, 2),
            }
        figures["node_log_configured"] = [
            line for line in run.log.splitlines() if "configured:" in line or "running on" in line
        ]
        running = re.search(r"(\d+) pair\(s\) in flight", " ".join(figures["node_log_configured"]))
        figures["pair_workers_running"] = int(running.group(1)) if running else None
        report["runs"].append(figures)  # type: ignore[attr-defined]
        if profile is not None:
            figures["profile"] = str(profile)
            _print_profile(profile)
        print(f"node: {' | '.join(figures['node_log_configured'])}")
        print(
            f"pair_workers {figures['pair_workers']} ({figures['pair_workers_running']} running): "
            f"{figures['poses_per_s']:.2f} poses/s (the stream asks "
            f"{figures['keyframes_per_s_asked']:.2f} at the stride; {figures['keyframe_rule']}, "
            f"median span {figures['keyframe_span_median']}), {figures['dropped']} of "
            f"{figures['frames_sent']} frames dropped, {figures['reanchored']} keyframes "
            f"re-anchored (too late to pair), publisher "
            f"{100 * figures['publisher_cpu_share']:.0f}% of a core, latency median "
            f"{figures['latency_ms_median']} ms = {figures['latency_pair_times_median']} pair "
            f"times (pair time {figures['pair_time_ms']} ms), p90 {figures['latency_ms_p90']} ms "
            f"= {figures['latency_pair_times_p90']} pair times"
        )
    report["load_after"] = os.getloadavg()
    print(f"load after {os.getloadavg()}")
    if options.json:
        options.json.write_text(json.dumps(report, indent=2))
    return 0


def _profile_path(folder: Path | None, workers: int | None) -> Path | None:
    """Where one run's profile goes (``--profile``), or None."""
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"node_workers_{'default' if workers is None else workers}.json"


def _print_profile(path: Path) -> None:
    """The profile's headline: CPU per thread, and the busy parts over all threads."""
    for _ in range(50):  # the node writes it on SIGUSR2, on its executor thread
        if path.exists():
            break
        time.sleep(0.1)
    report = json.loads(path.read_text())
    window = report["window_s"]
    print(f"profile ({path}): {window} s window, process CPU {report['process_cpu_s']} s")
    for name, thread in sorted(report["threads"].items(), key=lambda kv: -kv[1]["cpu_s"]):
        busy = ", ".join(
            f"{part} {100 * share:.0f}%" for part, share in thread.get("parts", {}).items()
        )
        print(
            f"  {name}: {thread['cpu_s']:.2f} CPU s "
            f"({100 * thread['cpu_s'] / window:.0f}% of a core) {busy}"
        )
    parts = ", ".join(f"{p} {100 * v:.1f}%" for p, v in report["busy_parts"].items())
    print(f"  busy Python samples by part: {parts}")


if __name__ == "__main__":
    raise SystemExit(main())
