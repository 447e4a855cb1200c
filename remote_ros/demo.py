"""`make demo`: the main job end to end, over real DDS between separate processes.

1. Simulate a held-out endoscopy sequence (a seed the shipped model never saw; domain-randomised
   camera, light and lens as `remote_core.sim.randomised_config` draws them, nasal scene by
   default) and convert it to a rosbag2 MCAP bag, as a user converts a dataset.
2. Start `tracker_node` (shipped checkpoint), `pose_recorder` (recording the node's outputs) and
   `bag_player` (publishing the bag's images) as three processes, resolved through the ament
   index the way `ros2 run remote_ros <exe>` resolves them.
   The bag plays at the camera's own rate (``--rate 1``) and the node runs with its defaults
   (``--backend`` only when given), as a user runs it live, but for one: the paper's fixed
   stride (``keyframe_motion_px:=0``), so that step 4 knows which images are keyframes (the
   shipped file's own rule pairs frames by measured image motion, `remote_core.keyframes`).
3. Score the recorded poses against the bag's ground truth with the paper's metrics, print the
   table, and write the plots, TUM files and metrics JSON.
4. Print what real time looked like (`remote_ros.demo_timing`): keyframes asked for and
   dropped, and the latency from each image to its pose as this process received them (median,
   p90); also in ``timing.json``.

Everything lands in ``--out`` (default ``runs/demo``); the last lines printed say where.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from remote_ros.demo_timing import StreamTiming, StreamWatch, summarise

IMAGE_TOPIC = "/camera/image_raw"
POSE_TOPIC = "/remote_tracker/pose"
RECORDED_TOPICS = [
    f"{POSE_TOPIC}=geometry_msgs/msg/PoseStamped",
    "/remote_tracker/odom=nav_msgs/msg/Odometry",
    "/remote_tracker/path=nav_msgs/msg/Path",
    "/diagnostics=diagnostic_msgs/msg/DiagnosticArray",
]


class DemoError(RuntimeError):
    """A step of the demo failed; the message says which and shows the process output."""


def executable(name: str) -> str:
    """``<prefix>/lib/remote_ros/<name>`` with the prefix from the ament index (as ros2 run)."""
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix("remote_ros")) / "lib" / "remote_ros" / name)


def step(message: str) -> None:
    """Print a progress line with the elapsed time."""
    print(f"[demo {time.perf_counter() - _STARTED:6.1f} s] {message}", flush=True)


def start(name: str, *args: str, log: Path) -> subprocess.Popen:
    """Start a package executable with its output going to ``log``."""
    handle = log.open("w")
    return subprocess.Popen([executable(name), *args], stdout=handle, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen, name: str, log: Path, timeout_s: float = 30.0) -> None:
    """SIGINT a process and wait; a non-zero exit is a DemoError that shows its log."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait()
    if code != 0:
        raise DemoError(f"{name} exited with {code}; its output ({log}):\n{log.read_text()}")


def shipped_checkpoint() -> Path:
    """The shipped checkpoint; a DemoError naming the path when it is missing."""
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        return default_checkpoint()
    except MissingAssetError as exc:
        raise DemoError(str(exc)) from exc


def prepare_bag(out: Path, frames: int, seed: int, size: tuple[int, int], scene: str) -> Path:
    """Simulate the held-out sequence and convert it into ``out/bag``."""
    from msg_bridge.bag import write_sequence
    from remote_core.data import open_sequence
    from remote_core.sim import randomised_config, write_simcol

    sim_dir, bag = out / "sim", out / "bag"
    config = randomised_config(scene, seed, frames, size)
    write_simcol(sim_dir, config, name="S1", force=True, progress=False)
    write_sequence(open_sequence(sim_dir, "simcol"), bag, force=True, progress=False)
    return bag


def read_recorded_poses(bag: Path) -> tuple[np.ndarray, np.ndarray, dict[str, str]]:
    """Stamps [N] and poses [N,4,4] on POSE_TOPIC, and the node's last diagnostics values:
    the totals and state of its last message, the rates and latencies
    (``remote_ros.node_diagnostics.INTERVAL_KEYS``) of the last interval that published poses
    (the intervals after the stream ended have none)."""
    from contextlib import closing

    from msg_bridge.bag import open_bag, read_messages
    from msg_bridge.pose import pose_to_matrix
    from msg_bridge.stamp import stamp_to_ns
    from msg_bridge.types import rosbags_types

    typestore = rosbags_types().typestore
    from remote_ros.node_diagnostics import INTERVAL_KEYS

    stamps, poses, diagnostics, tracking = [], [], {}, {}
    with closing(open_bag(bag)) as reader:
        for conn, _, raw in read_messages(reader, reader.connections):
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == POSE_TOPIC:
                stamps.append(stamp_to_ns(msg.header.stamp))
                poses.append(pose_to_matrix(msg.pose))
            elif conn.topic == "/diagnostics":
                for status in msg.status:
                    if "remote_tracker" in status.name:
                        diagnostics = {kv.key: kv.value for kv in status.values}
                        if float(diagnostics.get("pose_fps") or 0) > 0:
                            tracking = diagnostics
    if not poses:
        raise DemoError(f"{bag}: the recorder got no poses on {POSE_TOPIC}")
    diagnostics |= {key: tracking[key] for key in INTERVAL_KEYS if key in tracking}
    return np.array(stamps, dtype=np.int64), np.stack(poses), diagnostics


def run_pipeline(bag: Path, out: Path, checkpoint: str, rate: float, backend: str = "") -> Path:
    """Node, recorder and player as separate processes; returns the recorded bag. The player
    waits for two image subscribers: the node and this process's `StreamWatch`."""
    from msg_bridge.bag import read_sequence
    from remote_core.geometry import pose_to_vec

    seq = read_sequence(bag)
    first = int(np.flatnonzero(seq.valid)[0])
    x, y, z, qw, qx, qy, qz = pose_to_vec(seq.poses[first])
    recorded = out / "recorded"
    if recorded.exists():
        import shutil

        shutil.rmtree(recorded)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    node_args = ["--ros-args", "-r", "image:=/camera/image_raw",
                 "-p", f"initial_pose:=[{x}, {y}, {z}, {qx}, {qy}, {qz}, {qw}]"]  # fmt: skip
    # The fixed stride: the real-time report counts every k-th image as a keyframe (the
    # shipped file's keyframe rule by image motion would decide which, out of the watch's view).
    node_args += ["-p", f"checkpoint:={checkpoint}", "-p", "keyframe_motion_px:=0.0"]
    if backend:
        node_args += ["-p", f"backend:={backend}"]
    node = start("tracker_node", *node_args, log=logs / "tracker_node.log")
    recorder = start(
        "pose_recorder", "-o", str(recorded), "--topics", *RECORDED_TOPICS,
        log=logs / "pose_recorder.log",
    )  # fmt: skip
    try:
        step(f"tracker_node, pose_recorder started; bag_player plays {bag} at rate {rate}")
        player = start(
            "bag_player", str(bag), "--topics", "/camera/image_raw", "/camera/camera_info",
            "--rate", str(rate), "--wait-for-subscribers", "2", "--wait-topics",
            IMAGE_TOPIC, "--wait-timeout", "300", "--delay", "1.0",
            log=logs / "bag_player.log",
        )  # fmt: skip
        if player.wait(600) != 0:
            raise DemoError(f"bag_player failed:\n{(logs / 'bag_player.log').read_text()}")
        step("bag_player finished; letting the node finish its last frame")
        time.sleep(3.0)
    finally:
        stop(recorder, "pose_recorder", logs / "pose_recorder.log")
        stop(node, "tracker_node", logs / "tracker_node.log")
    return recorded


def score(bag: Path, recorded: Path, out: Path) -> tuple[str, dict[str, str]]:
    """Metrics of the recorded poses against the bag's ground truth; plots; returns the table
    and the node's last diagnostics values."""
    from msg_bridge.bag import read_sequence
    from remote_core.metrics import (
        compute_errors,
        format_table,
        summarize_errors,
        write_metrics_json,
    )
    from remote_core.tum import write_tum
    from remote_ros.cli._evaluate_outputs import plot_errors, plot_trajectories

    seq = read_sequence(bag)
    stamps, est, diagnostics = read_recorded_poses(recorded)
    index = {int(s): i for i, s in enumerate(seq.stamps_ns)}
    unknown = [s for s in stamps.tolist() if s not in index]
    if unknown:
        raise DemoError(f"{len(unknown)} recorded stamps are not image stamps of {bag}")
    rows = np.array([index[int(s)] for s in stamps])
    gt = seq.poses[rows]
    errors = compute_errors(stamps, gt, est)
    result = summarize_errors(errors)
    write_metrics_json(out / "metrics.json", result)
    write_tum(out / "estimate.tum", stamps, est)
    write_tum(out / "ground_truth.tum", stamps, gt)
    unit = seq.native_unit
    title = f"demo: tracker_node over DDS ({len(stamps)} poses)"
    plots = [*plot_trajectories(out, est, gt, unit, title), plot_errors(out, errors, unit, title)]
    table = format_table(result, unit)
    (out / "table.txt").write_text(f"{title}\n{table}\n")
    (out / "diagnostics.json").write_text(json.dumps(diagnostics, indent=2) + "\n")
    step(f"node diagnostics: {', '.join(f'{k}={v}' for k, v in diagnostics.items())}")
    step("plots: " + ", ".join(str(p) for p in plots))
    return table, diagnostics


def report_timing(watch: StreamWatch, frame_stride: int, out: Path) -> StreamTiming:
    """The real-time figures of the run (printed, and kept in ``out/timing.json``)."""
    timing = summarise(watch.image_times, watch.pose_times, frame_stride)
    figures = asdict(timing) | {"dropped": timing.dropped, "frame_stride": frame_stride}
    (out / "timing.json").write_text(json.dumps(figures, indent=2) + "\n")
    return timing


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit code."""
    parser = argparse.ArgumentParser(prog="remote_ros.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    parser.add_argument("--frames", type=int, default=241, help="frames to simulate (30 fps)")
    parser.add_argument("--seed", type=int, default=9001, help="held-out simulator seed")
    parser.add_argument("--size", type=int, nargs=2, default=(256, 256), metavar=("W", "H"))
    parser.add_argument(
        "--scene",
        choices=("nasal", "colon"),
        default="nasal",
        help="simulated scene (default nasal)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=1.0,
        help="bag playback rate factor (default 1: the camera's own rate)",
    )
    parser.add_argument("--checkpoint", default="", help="checkpoint (default: the shipped one)")
    parser.add_argument(
        "--backend",
        choices=("auto", "torch", "onnxruntime"),
        default="",
        help="the node's backend parameter (default: the node's own default)",
    )
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randrange(1, 230)))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    from msg_bridge.bag import BagError

    try:
        checkpoint = args.checkpoint or str(shipped_checkpoint())
        step(
            f"simulating {args.frames} held-out {args.scene} frames (seed {args.seed}) and "
            "converting to a bag"
        )
        bag = prepare_bag(out, args.frames, args.seed, tuple(args.size), args.scene)
        watch = StreamWatch(IMAGE_TOPIC, POSE_TOPIC)
        try:
            watch.start()
        except RuntimeError as exc:
            raise DemoError(str(exc)) from exc
        try:
            recorded = run_pipeline(bag, out, checkpoint, args.rate, args.backend)
        finally:
            watch.stop()
        table, diagnostics = score(bag, recorded, out)
        timing = report_timing(watch, int(diagnostics.get("frame_stride") or 1), out)
    except (DemoError, BagError) as exc:
        print(f"demo failed: {exc}", file=sys.stderr)
        return 1
    print(table)
    print(f"real time at rate {args.rate:g}: {timing.describe()}")
    step(f"done: metrics {out / 'metrics.json'}, table {out / 'table.txt'}, "
         f"recorded bag {recorded}, trajectories {out / 'estimate.tum'}")  # fmt: skip
    return 0


_STARTED = time.perf_counter()

if __name__ == "__main__":
    sys.exit(main())
