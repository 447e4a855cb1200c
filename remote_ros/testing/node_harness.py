"""The test's side of a tracker_node process over real DDS, for the reliability tests and bench/.

`NodeLink` publishes images to the node from an in-test rclpy node and keeps every pose,
odometry, path and diagnostics message the node publishes; `output_problems` checks each of them
(finite position, unit quaternion). `tiny_checkpoint` makes the small random REMOTE net the tests
run, `start_tracker_node` starts the executable as ``ros2 run`` resolves it, `rss_mib` reads a
process's resident memory. The ROS environment (domain, localhost) is the caller's.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from msg_bridge.stamp import stamp_to_ns
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_ros.testing.ros_util import Collector, diagnostic_values, spin_until, start

TOPIC = "/camera/image_raw"
NODE = "/remote_tracker"
START_TIMEOUT_S = 90.0
QUATERNION_NORM_TOLERANCE = 1e-6
DEPTH = 200


def tiny_checkpoint(path: Path) -> Path:
    """A randomly initialised REMOTE net at 64x64 (seed 0, fp16 weights) saved at ``path``."""
    torch.manual_seed(0)
    return save_checkpoint(
        path, build_model(get_config("remote", input_size=(64, 64))), {}, half=True
    )


HARNESS_PARAMETERS = {
    "backend": "torch",
    "torch_threads": "1",
    "pair_workers": "2",
    "qos": "reliable",
    "qos_depth": str(DEPTH // 2),
}
"""What `start_tracker_node` sets unless its ``params`` name the parameter: torch (no ONNX
Runtime int8 build, which the node's ``backend`` default ``auto`` makes, in every test), one
torch thread, two pairs in flight whatever the machine's load, reliable images, deep history."""


def start_tracker_node(checkpoint: Path, *params: str) -> subprocess.Popen[str]:
    """tracker_node on ``image:=TOPIC`` with `tracker_node_args`."""
    return start("tracker_node", *tracker_node_args(checkpoint, *params))


def tracker_node_args(checkpoint: Path, *params: str) -> list[str]:
    """The node's ROS arguments: ``image:=TOPIC``, ``checkpoint``, ``params`` (``name:=value``),
    and `HARNESS_PARAMETERS` for every parameter they do not name."""
    args = ["--ros-args", "-r", f"image:={TOPIC}", "-p", f"checkpoint:={checkpoint}"]
    given = {param.split(":=", 1)[0] for param in params}
    defaults = [
        f"{name}:={value}" for name, value in HARNESS_PARAMETERS.items() if name not in given
    ]
    for param in (*defaults, *params):
        args += ["-p", param]
    return args


class NodeLink:
    """An image publisher to the node and collectors of everything the node publishes."""

    def __init__(self, node: Node, executor: SingleThreadedExecutor) -> None:
        self.executor = executor
        self.images = node.create_publisher(
            Image, TOPIC, QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        )
        self.poses = Collector(node, PoseStamped, f"{NODE}/pose", DEPTH)
        self.odoms = Collector(node, Odometry, f"{NODE}/odom", DEPTH)
        self.paths = Collector(node, PathMsg, f"{NODE}/path", DEPTH)
        self.diagnostics = Collector(node, DiagnosticArray, "/diagnostics", DEPTH)
        self.sent = 0
        self.pose_arrivals: list[tuple[int, float]] = []
        """(stamp ns, time.monotonic() at receipt) of every pose."""
        self.sent_at: dict[int, float] = {}
        """stamp ns -> time.monotonic() when the image with that stamp was published."""
        self._arrivals = node.create_subscription(
            PoseStamped, f"{NODE}/pose", self._on_pose_arrival, DEPTH
        )

    def _on_pose_arrival(self, msg: PoseStamped) -> None:
        self.pose_arrivals.append((stamp_to_ns(msg.header.stamp), time.monotonic()))

    def ready(self) -> bool:
        """True once the node's image subscription and every output matched."""
        outputs = (self.poses, self.odoms, self.paths, self.diagnostics)
        return self.images.get_subscription_count() > 0 and all(c.matched() for c in outputs)

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> bool:
        return spin_until(self.executor, self.ready, timeout_s)

    def spin(self, seconds: float) -> None:
        """Spin the test node for ``seconds`` (collecting what arrives)."""
        spin_until(self.executor, lambda: False, seconds)

    def wait_quiet(self, quiet_s: float = 1.5, timeout_s: float = 20.0) -> bool:
        """Spin until no pose has arrived for ``quiet_s`` seconds (what a stopped or killed
        node sent is then all in, even on a loaded machine); False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            counts = (len(self.pose_arrivals), len(self.poses.messages))
            self.spin(quiet_s)
            if (len(self.pose_arrivals), len(self.poses.messages)) == counts:
                return True
        return False

    def publish(self, msg: Image) -> None:
        self.images.publish(msg)
        self.sent += 1
        self.sent_at.setdefault(stamp_to_ns(msg.header.stamp), time.monotonic())

    def values(self) -> dict[str, str]:
        """The key/values of the newest /diagnostics message ({} before the first)."""
        return diagnostic_values(self.diagnostics.messages[-1]) if self.diagnostics.messages else {}

    def count(self, key: str) -> int:
        """One counter of the newest diagnostics (0 when absent)."""
        return int(self.values().get(key) or 0)

    def wait_for(self, done: Callable[[], bool], timeout_s: float) -> bool:
        return spin_until(self.executor, done, timeout_s)

    def wait_settled(self, timeout_s: float = 30.0) -> bool:
        """Wait until the diagnostics account for every message sent: received == sent and
        received == bad + dropped + processed + errors."""

        def settled() -> bool:
            values = self.values()
            if not values or int(values["received"]) != self.sent:
                return False
            parts = ("bad", "dropped", "processed", "errors")
            return int(values["received"]) == sum(int(values[k]) for k in parts)

        return spin_until(self.executor, settled, timeout_s)


def _pose_problem(pose: Any, where: str) -> str | None:
    p, q = pose.position, pose.orientation
    position = np.array([p.x, p.y, p.z])
    quaternion = np.array([q.x, q.y, q.z, q.w])
    if not np.all(np.isfinite(position)):
        return f"{where}: non-finite position {position.tolist()}"
    if not np.all(np.isfinite(quaternion)):
        return f"{where}: non-finite quaternion {quaternion.tolist()}"
    if abs(np.linalg.norm(quaternion) - 1.0) > QUATERNION_NORM_TOLERANCE:
        return f"{where}: quaternion norm {np.linalg.norm(quaternion):.9f}"
    return None


def output_problems(link: NodeLink) -> tuple[int, list[str]]:
    """(poses checked, problems) over every PoseStamped, Odometry and Path pose received."""
    checked, problems = 0, []
    poses = [(m.pose, "pose") for m in link.poses.messages]
    poses += [(m.pose.pose, "odom") for m in link.odoms.messages]
    poses += [(p.pose, "path") for m in link.paths.messages for p in m.poses]
    for pose, where in poses:
        checked += 1
        problem = _pose_problem(pose, where)
        if problem is not None:
            problems.append(problem)
    covariances = [np.asarray(m.pose.covariance) for m in link.odoms.messages]
    problems += [
        f"odom: non-finite covariance {c.tolist()}"
        for c in covariances
        if not np.all(np.isfinite(c))
    ]
    return checked, problems


def rss_mib(pid: int) -> float:
    """Resident set size of process ``pid`` in MiB (VmRSS of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"process {pid}: no VmRSS in /proc/{pid}/status")
