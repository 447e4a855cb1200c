"""tracker_node inside a robot arm's stack (issue 13), as a user runs it.

Each check runs twice: over real DDS with the node as its own process (started as `ros2 run`
resolves it; slow set), and with `TrackerNode` in the test process, started as the executable's
main starts it, its log read from the process's stderr (the default set's sibling: the same
node logic and the same messages through rclpy, without a second process). One node is checked
in sequence: the output QoS and
the real TFMessage type hash on /tf, world -> base on /tf and base -> camera on /tf_static (late
joiner), REP-103 world axes, the first odometry covariance (> 0), the twist, the camera_info
field-of-view warning, ``initialpose`` (PoseWithCovarianceStamped) and its refusals, run-time
parameters through ``~/set_parameters`` (accepted, refused with a reason), the lost state on
~/odom and /diagnostics, and lifecycle deactivate/activate through ``~/change_state``. A second,
short node checks ``autostart:=false``: configure fails with the reason, a parameter set while
unconfigured is used by the next configure.
"""

from __future__ import annotations

import math
import signal
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

from msg_bridge.camera_info import K_to_camera_info
from msg_bridge.image import rgb_to_image
from msg_bridge.pose import (
    matrix_to_pose_with_covariance,
    pose_to_matrix,
    transform_to_matrix,
    xyz_quaternion_to_matrix,
)
from msg_bridge.stamp import make_header, stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.geometry import make_pose, quat_log, rot_to_quat
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.ros_util import (
    Collector,
    diagnostic_values,
    ros_node,
    spin_until,
    start,
    stop,
)
from remote_ros.tracker_node import TrackerNode, _start

TOPIC = "/camera/image_raw"
NODE = "/remote_tracker"
PERIOD = 50_000_000
START = 2_000_000_000
FRAME_H, FRAME_W = 72, 96
START_TIMEOUT_S = 90.0
JAZZY_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
TYPES = rclpy_types()
# Hand-eye extrinsic: the camera 10 cm along the tool's z, turned 90 degrees about it.
CAMERA_TO_BASE = [0.01, -0.02, 0.1, 0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)]
FLOOR_POSITION, FLOOR_ORIENTATION, PER_PAIR = 1e-8, 1e-6, 1e-3
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
# The training camera the checkpoint records: 96x72 with f = 48 px (90 x 73.7 deg).
TRAINING_K = [[48.0, 0.0, 48.0], [0.0, 48.0, 36.0], [0.0, 0.0, 1.0]]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny random REMOTE net (64x64) with training intrinsics in its metadata."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny_arm.pt"
    model = build_model(get_config("remote", input_size=(64, 64)))
    metadata = {"intrinsics": {"K": TRAINING_K, "width": FRAME_W, "height": FRAME_H}}
    save_checkpoint(path, model, metadata, half=True)
    return path


def node_args(checkpoint: Path, *params: str) -> list[str]:
    """The node's ROS arguments: images on TOPIC, one torch thread, reliable, ``params``."""
    args = ["--ros-args", "-r", f"image:={TOPIC}", "-p", f"checkpoint:={checkpoint}"]
    for param in ("torch_threads:=1", "backend:=torch", "qos:=reliable", *params):
        args += ["-p", param]
    return args


@pytest.fixture
def start_node() -> Iterator:
    """Starts tracker_node processes; any still running when the test ends is killed."""
    processes = []

    def start_one(checkpoint: Path, *params: str):
        processes.append(start("tracker_node", *node_args(checkpoint, *params)))
        return processes[-1]

    yield start_one
    for proc in processes:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@contextmanager
def node_in_process(
    checkpoint: Path, *params: str
) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """TrackerNode in this process on its own rclpy context, started as the executable's main
    starts it (configured and activated unless ``autostart:=false``), and a test node; the
    executor spins both. Its log goes to this process's stderr."""
    context = rclpy.Context()
    rclpy.init(context=context, args=["tracker_node", *node_args(checkpoint, *params)])
    executor = SingleThreadedExecutor(context=context)
    tracker = TrackerNode(context=context)
    test_node = Node("arm_test", context=context)
    try:
        _start(tracker)
        executor.add_node(tracker)
        executor.add_node(test_node)
        yield test_node, executor
    finally:
        executor.shutdown()
        tracker.close()
        tracker.destroy_node()
        test_node.destroy_node()
        context.try_shutdown()


_ANSWERED: weakref.WeakSet = weakref.WeakSet()
"""The clients that have had an answer."""


def call(executor, client, request, timeout_s: float = 10.0):
    """Call a service from the test node and wait for the answer.

    ``wait_for_service`` returns once the server's request topic is discovered; the server's
    reply writer may match this client's reply reader only a little later, and a reply sent
    before that is lost. So before a client's first call the test node spins half a second, and
    a query (``get_state``, ``get_parameters``: asking twice changes nothing) is asked again
    once if its first answer does not come."""
    assert client.wait_for_service(timeout_sec=timeout_s), client.srv_name
    if client not in _ANSWERED:
        spin_until(executor, lambda: False, 0.5)
    attempts = 2 if client.srv_name.rsplit("/", 1)[-1].startswith("get_") else 1
    for _ in range(attempts):
        future = client.call_async(request)
        if spin_until(executor, future.done, timeout_s):
            _ANSWERED.add(client)
            return future.result()
    raise AssertionError(f"{client.srv_name}: no answer")


def set_parameters(executor, client, **values):
    """~/set_parameters with ``name=value`` pairs; the SetParametersResult of each."""
    messages = [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]
    request = SetParameters.Request(parameters=messages)
    return call(executor, client, request).results


def frame(index: int, stamp_ns: int, dark: bool = False) -> Image:
    rgb = synthetic_frame(index, FRAME_H, FRAME_W)
    if dark:
        rgb = np.zeros_like(rgb)
    return rgb_to_image(rgb, stamp_ns, "camera_optical", TYPES)


def publish_keyframes(executor, publisher, poses: Collector, frames: list[tuple[Image, bool]]):
    """Publish images; after each one marked as a keyframe wait until its pose arrived."""
    for msg, keyframe in frames:
        publisher.publish(msg)
        if keyframe:
            stamp = stamp_to_ns(msg.header.stamp)
            arrived = lambda stamp=stamp: any(  # noqa: E731
                stamp_to_ns(m.header.stamp) == stamp for m in poses.messages
            )
            assert spin_until(executor, arrived, 30.0), f"no pose for stamp {stamp}"
        else:
            spin_until(executor, lambda: False, 0.02)


def rotation_vector(R: np.ndarray) -> np.ndarray:
    return 2.0 * quat_log(rot_to_quat(R))


ARM_PARAMS = (
    "frame_stride:=2",
    "world_axes:=rep103",
    "base_frame:=tool0_remote",
    f"camera_to_base:={CAMERA_TO_BASE}",
    "fusion:=false",  # the parameters' random-walk covariance (the fused one: test_fusion*)
    f"position_variance_per_pair:={PER_PAIR}",
    "diagnostics_period:=0.3",
)


@pytest.mark.slow  # a node process over DDS; in the default set: test_..._in_process below
@pytest.mark.e2e
def test_tracker_node_in_an_arm_stack(checkpoint: Path, start_node) -> None:
    proc = start_node(checkpoint, *ARM_PARAMS)
    with ros_node("arm_test") as (node, executor):
        check_arm_stack(checkpoint, node, executor, lambda: stop(proc)[1])
    code, output = stop(proc, signal.SIGINT)
    assert code == 0, output
    check_arm_stack_log(output)


def test_tracker_node_in_an_arm_stack_in_process(
    checkpoint: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    with node_in_process(checkpoint, *ARM_PARAMS) as (node, executor):
        check_arm_stack(checkpoint, node, executor, lambda: capfd.readouterr().err)
    check_arm_stack_log(capfd.readouterr().err)


def check_arm_stack(
    checkpoint: Path, node: Node, executor: SingleThreadedExecutor, node_log: Callable[[], str]
) -> None:
    """The arm-stack checks, from the test ``node`` that ``executor`` spins, against a
    tracker_node started with ARM_PARAMS; ``node_log()`` is its log, for a failure message."""
    X = xyz_quaternion_to_matrix(CAMERA_TO_BASE)
    images = node.create_publisher(Image, TOPIC, RELIABLE)
    infos = node.create_publisher(CameraInfo, "/camera/camera_info", 5)
    initialpose = node.create_publisher(PoseWithCovarianceStamped, "/initialpose", 10)
    poses = Collector(node, PoseStamped, f"{NODE}/pose", 50)
    odoms = Collector(node, Odometry, f"{NODE}/odom", 50)
    paths = Collector(node, PathMsg, f"{NODE}/path", 50)
    tf = Collector(node, TFMessage, "/tf", 100)
    diagnostics = Collector(node, DiagnosticArray, "/diagnostics", 50)
    params = node.create_client(SetParameters, f"{NODE}/set_parameters")
    change_state = node.create_client(ChangeState, f"{NODE}/change_state")
    get_state = node.create_client(GetState, f"{NODE}/get_state")
    ready = spin_until(
        executor,
        lambda: (
            images.get_subscription_count() > 0
            and all(c.matched() for c in (poses, odoms, paths, tf, diagnostics))
        ),
        START_TIMEOUT_S,
    )
    assert ready, f"node did not come up: {node_log()}"

    def values() -> dict[str, str]:
        return diagnostic_values(diagnostics.messages[-1]) if diagnostics.messages else {}

    # Output QoS as announced on the graph, and the real TFMessage type hash on /tf.
    for topic in ("pose", "odom", "path"):
        (info,) = node.get_publishers_info_by_topic(f"{NODE}/{topic}")
        assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, topic
        assert info.qos_profile.durability == DurabilityPolicy.VOLATILE, topic
    (tf_info,) = node.get_publishers_info_by_topic("/tf")
    assert str(tf_info.topic_type_hash) == JAZZY_TFMESSAGE_HASH
    assert tf_info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    (static_info,) = node.get_publishers_info_by_topic("/tf_static")
    assert static_info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert str(static_info.topic_type_hash) == JAZZY_TFMESSAGE_HASH
    (diagnostics_info,) = node.get_publishers_info_by_topic("/diagnostics")
    assert diagnostics_info.qos_profile.reliability == ReliabilityPolicy.RELIABLE

    # camera_info of another camera (f = 100 px: 51 x 40 deg): one warning, in diagnostics.
    narrow = K_to_camera_info(
        [[100.0, 0.0, 48.0], [0.0, 100.0, 36.0], [0.0, 0.0, 1.0]],
        FRAME_W, FRAME_H, START, "camera_optical", TYPES,
    )  # fmt: skip
    assert spin_until(executor, lambda: infos.get_subscription_count() > 0, 10.0)
    for _ in range(3):
        infos.publish(narrow)
        spin_until(executor, lambda: False, 0.05)
    assert spin_until(executor, lambda: values().get("fov_mismatch") == "true", 5.0), values()
    assert values()["training_fov_deg"] == "90.00 x 73.74"

    # Frames 0..4 at stride 2: poses of frames 0, 2, 4, of the tool in world (REP-103).
    sent = [(frame(i, START + i * PERIOD), i % 2 == 0) for i in range(5)]
    publish_keyframes(executor, images, poses, sent)
    # The tool starts at the world origin (identity initial_pose), turned so that the
    # camera's optical axes are REP-103's: optical z = world x, optical y = -world z.
    start_tool = np.eye(4)
    R_rep103_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    start_tool[:3, :3] = R_rep103_optical @ X[:3, :3].T
    start_camera = start_tool @ X
    tracker = load_tracker(
        checkpoint, frame_stride=2, initial_pose=start_camera, fusion=False
    ).tracker
    rgbs = [(synthetic_frame(i, FRAME_H, FRAME_W), START + i * PERIOD) for i in range(5)]
    expected = [a for a in tracker.run(rgbs) if a.is_estimate]
    assert [stamp_to_ns(m.header.stamp) for m in poses.messages] == [a.stamp_ns for a in expected]
    for msg, answer in zip(poses.messages, expected, strict=True):
        assert msg.header.frame_id == "world"
        np.testing.assert_allclose(pose_to_matrix(msg), answer.pose @ np.linalg.inv(X), atol=1e-6)
    assert spin_until(executor, lambda: len(odoms.messages) >= 3 and len(tf.messages) >= 3, 5)
    first, second = odoms.messages[0], odoms.messages[1]
    assert (first.header.frame_id, first.child_frame_id) == ("world", "tool0_remote")
    np.testing.assert_allclose(
        np.diag(np.asarray(first.pose.covariance).reshape(6, 6)),
        [FLOOR_POSITION] * 3 + [FLOOR_ORIENTATION] * 3,
    )
    assert np.all(np.diag(np.asarray(first.twist.covariance).reshape(6, 6)) >= 1e6)
    np.testing.assert_allclose(
        np.diag(np.asarray(second.pose.covariance).reshape(6, 6)),
        [FLOOR_POSITION + PER_PAIR] * 3 + [FLOOR_ORIENTATION + 1e-4] * 3,
    )
    dt = 2 * PERIOD * 1e-9
    motion = X @ expected[1].relative @ np.linalg.inv(X)
    twist = second.twist.twist
    np.testing.assert_allclose(
        [twist.linear.x, twist.linear.y, twist.linear.z], motion[:3, 3] / dt, atol=1e-5
    )
    np.testing.assert_allclose(
        [twist.angular.x, twist.angular.y, twist.angular.z],
        rotation_vector(motion[:3, :3]) / dt,
        atol=1e-5,
    )
    np.testing.assert_allclose(
        np.diag(np.asarray(second.twist.covariance).reshape(6, 6))[0],
        (FLOOR_POSITION + PER_PAIR) / dt**2,
    )
    dynamic = [t for m in tf.messages for t in m.transforms]
    assert {(t.header.frame_id, t.child_frame_id) for t in dynamic} == {("world", "tool0_remote")}
    assert [stamp_to_ns(t.header.stamp) for t in dynamic] == [a.stamp_ns for a in expected]
    # A late /tf_static subscriber still gets the extrinsic (latched).
    static = Collector(node, TFMessage, "/tf_static", LATCHED)
    assert spin_until(executor, lambda: len(static.messages) >= 1, 10.0)
    (extrinsic,) = static.messages[-1].transforms
    assert (extrinsic.header.frame_id, extrinsic.child_frame_id) == (
        "tool0_remote",
        "camera_optical",
    )
    np.testing.assert_allclose(transform_to_matrix(extrinsic), X, atol=1e-9)
    # world -> tool0 -> camera: the first view direction (optical z) is world x, image up
    # (-optical y) is world z.
    T_world_cam0 = transform_to_matrix(dynamic[0]) @ transform_to_matrix(extrinsic)
    np.testing.assert_allclose(T_world_cam0[:3, 2], [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(-T_world_cam0[:3, 1], [0.0, 0.0, 1.0], atol=1e-9)

    # initialpose: refused in another frame or with NaN; taken in world_frame.
    moved = make_pose(np.eye(3), [0.5, -0.25, 0.1])
    wrong_frame = PoseWithCovarianceStamped(
        header=make_header(0, "map", TYPES),
        pose=matrix_to_pose_with_covariance(moved, TYPES),
    )
    nan_pose = PoseWithCovarianceStamped(
        header=make_header(0, "world", TYPES),
        pose=matrix_to_pose_with_covariance(moved, TYPES),
    )
    nan_pose.pose.pose.position.x = math.nan
    good = PoseWithCovarianceStamped(
        header=make_header(0, "world", TYPES),
        pose=matrix_to_pose_with_covariance(moved, TYPES),
    )
    for msg in (wrong_frame, nan_pose):
        initialpose.publish(msg)
    spin_until(executor, lambda: False, 0.5)
    publish_keyframes(executor, images, poses, [(frame(6, START + 6 * PERIOD), True)])
    assert not np.allclose(pose_to_matrix(poses.messages[-1]), moved, atol=1e-3)
    initialpose.publish(good)
    spin_until(executor, lambda: False, 0.5)
    poses.messages.clear()
    publish_keyframes(executor, images, poses, [(frame(0, START + 8 * PERIOD), True)])
    np.testing.assert_allclose(pose_to_matrix(poses.messages[0]), moved, atol=1e-9)

    # Run-time parameters: taken and used by the next pose; bad ones refused with reasons.
    (result,) = set_parameters(executor, params, world_frame="map")
    assert result.successful, result.reason
    results = set_parameters(
        executor,
        params,
        checkpoint="other.pt",
        camera_to_base=[0.0, 0.0, math.nan, 0.0, 0.0, 0.0, 1.0],
    )
    assert not results[0].successful and "configured" in results[0].reason
    (result,) = set_parameters(
        executor, params, camera_to_base=[0.0, 0.0, math.nan, 0.0, 0.0, 0.0, 1.0]
    )
    assert not result.successful and "camera_to_base" in result.reason, result.reason
    (result,) = set_parameters(executor, params, publish_when_lost="sometimes")
    assert not result.successful and "publish_when_lost" in result.reason
    (result,) = set_parameters(executor, params, path_max_size=0)
    assert not result.successful
    (result,) = set_parameters(executor, params, path_max_size=2)
    assert result.successful, result.reason
    tf.messages.clear()
    publish_keyframes(
        executor,
        images,
        poses,
        [(frame(i - 8, START + i * PERIOD), i % 2 == 0) for i in range(9, 13)],
    )
    assert poses.messages[-1].header.frame_id == "map"
    assert spin_until(executor, lambda: len(tf.messages) >= 2, 5.0)
    assert tf.messages[-1].transforms[0].header.frame_id == "map"
    # The world_frame change cleared the path: it never mixes poses of two worlds.
    assert spin_until(
        executor,
        lambda: (
            paths.messages
            and paths.messages[-1].header.frame_id == "map"
            and len(paths.messages[-1].poses) == 2
        ),
        5,
    )
    assert {p.header.frame_id for p in paths.messages[-1].poses} == {"map"}

    # Lost: dark frames beyond the pairing window. ~/odom carries the held pose with
    # covariance 9999; ~/pose stays silent; /diagnostics says lost.
    held = pose_to_matrix(poses.messages[-1])
    pose_count = len(poses.messages)
    odoms.messages.clear()
    for i in range(13, 19):
        images.publish(frame(0, START + i * PERIOD, dark=True))
        spin_until(executor, lambda: False, 0.05)
    assert spin_until(executor, lambda: values().get("state") == "lost", 10.0), values()
    assert values()["lost_since_ns"] and values()["publish_when_lost"] == "held_pose"
    assert diagnostics.messages[-1].status[0].level == DiagnosticStatus.ERROR
    assert spin_until(executor, lambda: len(odoms.messages) >= 1, 5.0)
    lost = odoms.messages[-1]
    np.testing.assert_allclose(np.diag(np.asarray(lost.pose.covariance).reshape(6, 6)), 9999)
    np.testing.assert_allclose(pose_to_matrix(lost), held, atol=1e-9)
    assert len(poses.messages) == pose_count

    # Lifecycle: deactivate stops the poses (and unsubscribes), activate resumes them.
    assert call(executor, get_state, GetState.Request()).current_state.id == (
        State.PRIMARY_STATE_ACTIVE
    )
    request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
    assert call(executor, change_state, request).success
    assert call(executor, get_state, GetState.Request()).current_state.label == "inactive"
    assert spin_until(executor, lambda: images.get_subscription_count() == 0, 10.0)
    pose_count = len(poses.messages)
    for i in range(19, 23):
        images.publish(frame(i, START + i * PERIOD))
        spin_until(executor, lambda: False, 0.1)
    assert len(poses.messages) == pose_count
    assert spin_until(executor, lambda: values().get("state") == "inactive", 5.0)
    request = ChangeState.Request(transition=Transition(label="activate"))
    assert call(executor, change_state, request).success
    assert spin_until(executor, lambda: images.get_subscription_count() > 0, 10.0)
    spin_until(executor, lambda: False, 0.3)
    for i in range(30, 40):
        images.publish(frame(i, START + i * PERIOD))
        spin_until(executor, lambda: False, 0.05)
    assert spin_until(executor, lambda: len(poses.messages) > pose_count, 15.0), values()


def check_arm_stack_log(output: str) -> None:
    """What the node of check_arm_stack logged: each refusal with its reason, no traceback."""
    assert "Traceback" not in output
    assert "ignored initialpose: its frame_id 'map' is not world_frame 'world'" in output
    assert "ignored initialpose: pose has non-finite values" in output
    assert "parameter change refused: checkpoint: read when the node is configured" in output
    assert "parameter change refused: parameter camera_to_base" in output
    assert "differs by more than 10% from the training intrinsics' (90.00 x 73.74 deg)" in output


@pytest.mark.slow  # a node process over DDS; in the default set: test_..._in_process below
@pytest.mark.e2e
def test_without_autostart_configure_waits_and_says_why_it_failed(
    checkpoint: Path, tmp_path: Path, start_node
) -> None:
    proc = start_node(tmp_path / "missing.pt", "autostart:=false")
    with ros_node("lifecycle_test") as (node, executor):
        check_configure_waits(checkpoint, node, executor, lambda: stop(proc)[1])
    code, output = stop(proc, signal.SIGINT)
    assert code == 0, output
    check_configure_waits_log(output)


def test_without_autostart_configure_waits_and_says_why_it_failed_in_process(
    checkpoint: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    with node_in_process(tmp_path / "missing.pt", "autostart:=false") as (node, executor):
        check_configure_waits(checkpoint, node, executor, lambda: capfd.readouterr().err)
    check_configure_waits_log(capfd.readouterr().err)


def check_configure_waits(
    checkpoint: Path, node: Node, executor: SingleThreadedExecutor, node_log: Callable[[], str]
) -> None:
    """From the test ``node``: a tracker_node started with ``autostart:=false`` and a missing
    checkpoint stays unconfigured, refuses configure, and configures and activates once its
    checkpoint parameter names ``checkpoint``."""
    images = node.create_publisher(Image, TOPIC, RELIABLE)
    params = node.create_client(SetParameters, f"{NODE}/set_parameters")
    change_state = node.create_client(ChangeState, f"{NODE}/change_state")
    get_state = node.create_client(GetState, f"{NODE}/get_state")
    assert get_state.wait_for_service(timeout_sec=START_TIMEOUT_S), node_log()
    state = call(executor, get_state, GetState.Request()).current_state
    assert (state.id, state.label) == (State.PRIMARY_STATE_UNCONFIGURED, "unconfigured")

    configure = ChangeState.Request(transition=Transition(label="configure"))
    assert not call(executor, change_state, configure).success
    assert call(executor, get_state, GetState.Request()).current_state.label == "unconfigured"
    # Unconfigured, the checkpoint may change; the next configure loads it.
    (result,) = set_parameters(executor, params, checkpoint=str(checkpoint))
    assert result.successful, result.reason
    assert call(executor, change_state, configure, timeout_s=60.0).success
    assert call(executor, get_state, GetState.Request()).current_state.label == "inactive"
    spin_until(executor, lambda: False, 0.5)
    assert images.get_subscription_count() == 0  # inactive: not subscribed
    (result,) = set_parameters(executor, params, device="cpu")
    assert not result.successful and "device: read when the node is configured" in (result.reason)
    activate = ChangeState.Request(transition=Transition(label="activate"))
    assert call(executor, change_state, activate).success
    assert spin_until(executor, lambda: images.get_subscription_count() > 0, 10.0)


def check_configure_waits_log(output: str) -> None:
    """What the node of check_configure_waits logged."""
    assert "Traceback" not in output, output
    assert "autostart is off" in output
    assert "configure failed: " in output and "missing.pt" in output
