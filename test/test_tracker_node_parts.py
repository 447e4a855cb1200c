"""The tracker node's parts without DDS traffic: hand-off slot, QoS choice, counters, parameters."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import pytest
import rclpy
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo

from msg_bridge.frames import WORLD_FRAME
from remote_core.tracked_pose import TrackedPose, TrackState
from remote_ros.node_diagnostics import NodeStats
from remote_ros.node_params import (
    PARAMETERS,
    TEST_HOOKS,
    SettingsError,
    check_change,
    declare_parameters,
    describe_parameters,
    read_settings,
    resolve_device,
)
from remote_ros.node_qos import choose_reliability
from remote_ros.node_worker import LatestSlot, SlotWorker

RELIABLE, BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT


def test_slot_keeps_only_the_newest_item_and_counts_every_drop() -> None:
    slot: LatestSlot[int] = LatestSlot()
    handled: list[int] = []
    gate = threading.Event()

    def slow(item: int) -> None:
        gate.wait()
        handled.append(item)

    worker = SlotWorker(slot, slow, name="test_worker")
    worker.start()
    drops = 0
    assert slot.put(0) is False
    time.sleep(0.05)  # the worker took 0 and waits at the gate
    for item in range(1, 100):
        drops += slot.put(item)
    gate.set()
    deadline = time.monotonic() + 5
    while 99 not in handled and time.monotonic() < deadline:
        time.sleep(0.01)
    worker.stop()
    assert handled == [0, 99]
    assert drops == 98
    assert len(handled) + drops == 100
    assert slot.take() is None  # closed


def test_the_worker_outlives_an_exception_and_reports_it() -> None:
    """Review item 2: ``handle`` raising used to end the node's only worker thread."""
    slot: LatestSlot[int] = LatestSlot()
    handled: list[int] = []
    reported: list[Exception] = []

    def handle(item: int | None) -> None:
        if item == 1:
            raise RuntimeError("handle failed on purpose")
        handled.append(item)

    worker = SlotWorker(slot, handle, name="test_worker", on_error=reported.append)
    worker.start()
    for item in (1, 2):
        slot.put(item)
        deadline = time.monotonic() + 5
        while not (handled or reported) or (item == 2 and not handled):
            assert time.monotonic() < deadline, "the worker stopped taking items"
            time.sleep(0.01)
    assert worker.alive
    worker.stop()
    assert handled == [2] and worker.errors == 1
    assert [str(exc) for exc in reported] == ["handle failed on purpose"]


def endpoint(reliability: ReliabilityPolicy) -> TopicEndpointInfo:
    return TopicEndpointInfo(qos_profile=QoSProfile(depth=5, reliability=reliability))


@pytest.mark.parametrize(
    ("mode", "publishers", "expected"),
    [
        ("auto", [], BEST_EFFORT),
        ("auto", [RELIABLE], RELIABLE),
        ("auto", [RELIABLE, RELIABLE], RELIABLE),
        ("auto", [RELIABLE, BEST_EFFORT], BEST_EFFORT),
        ("auto", [BEST_EFFORT], BEST_EFFORT),
        ("reliable", [BEST_EFFORT], RELIABLE),
        ("best_effort", [RELIABLE], BEST_EFFORT),
    ],
)
def test_subscription_reliability_follows_the_publishers(mode, publishers, expected) -> None:
    assert choose_reliability(mode, [endpoint(p) for p in publishers]) == expected


def answer(state: TrackState, detail: str = "") -> TrackedPose:
    return TrackedPose(0, None, state, 0, 0.001, detail=detail)


def test_stats_judge_lost_transport_losses_and_drops() -> None:
    stats = NodeStats(rate_warning_ratio=0.5)
    report = stats.report({})
    assert (report.level, report.kind) == (DiagnosticStatus.WARN, "waiting")

    for _ in range(4):
        stats.on_received(dropped_previous=False)
        stats.on_answer(answer(TrackState.TRACKING), 0.01, 0.005)
    report = stats.report({"extra": "x"})
    assert (report.level, report.kind) == (DiagnosticStatus.OK, "ok")
    assert report.values["published"] == "4" and report.values["extra"] == "x"

    stats.on_received(dropped_previous=False)
    stats.on_transport_lost(9)
    report = stats.report({})
    assert report.kind == "transport" and "1 of 10" in report.message
    assert report.values["lost_in_transport"] == "9"

    stats.on_subscription_replaced()
    stats.on_transport_lost(2)  # a new subscription counts from zero
    stats.on_received(dropped_previous=True)
    stats.on_received(dropped_previous=True)
    assert stats.report({}).values["lost_in_transport"] == "11"
    stats.on_received(dropped_previous=True)
    report = stats.report({})
    assert report.kind == "dropping" and report.values["dropped"] == "3"

    stats.on_received(dropped_previous=False)
    stats.on_answer(answer(TrackState.LOST, "frame too dark"), 0.01, 0.005)
    report = stats.report({})
    assert report.level == DiagnosticStatus.ERROR and "frame too dark" in report.message
    assert report.values["lost"] == "1" and report.values["state"] == "lost"


@pytest.fixture
def context():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def settings_of(context, **overrides):
    node = Node(
        "params_test",
        context=context,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
    )
    try:
        declare_parameters(node)
        return read_settings(node), node.describe_parameters([p.name for p in PARAMETERS])
    finally:
        node.destroy_node()


def test_parameters_are_described_ranged_and_read(context) -> None:
    settings, descriptors = settings_of(
        context,
        crop=[420, 0, 1080, 1080],
        frame_period=0.05,
        input_height=112,
        input_width=128,
        pairing_tolerance=2,  # an integer for a real parameter
        initial_pose=[1, 2, 3, 0, 0, 0, 1],
    )
    assert settings.pairing_tolerance == 2.0 and isinstance(settings.pairing_tolerance, float)
    assert settings.initial_pose == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    assert settings.crop == (420, 0, 1080, 1080)
    assert settings.frame_period_ns == 50_000_000
    assert settings.input_size == (112, 128)
    # Not read_only (rclpy would refuse without a reason): the node refuses with one.
    assert all(d.description and not d.read_only for d in descriptors)
    when = {d.name: d.additional_constraints for d in descriptors}
    assert "run time" in when["world_frame"] and "configure" in when["checkpoint"]
    stride = next(d for d in descriptors if d.name == "frame_stride")
    assert (stride.integer_range[0].from_value, stride.integer_range[0].to_value) == (0, 100)
    defaults, _ = settings_of(context)
    assert defaults.crop is None and defaults.frame_period_ns is None  # None: the checkpoint's
    assert defaults.frame_stride is None
    assert defaults.input_size is None and defaults.world_frame == WORLD_FRAME == "world"
    assert (defaults.world_axes, defaults.publish_tf, defaults.autostart) == ("optical", True, True)
    assert defaults.publish_when_lost == "held_pose"
    assert defaults.position_variance_floor > 0 and defaults.orientation_variance_floor > 0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"qos": "sometimes"}, "qos"),
        ({"crop": [1, 2, 3]}, "crop"),
        ({"initial_pose": [0.0, 0.0, 0.0]}, "initial_pose"),
        ({"input_height": 64}, "input_height"),
        ({"dark_level": 0.9, "bright_level": 0.5}, "dark_level"),
        ({"crop": [10, 10, 0, 0]}, "crop: width and height"),
        ({"frame_stride": -1}, "frame_stride.*range"),
        ({"frame_stride": "four"}, "frame_stride.*type"),
        ({"frame_period": -1.0}, "frame_period.*range"),
        ({"frame_period": 20}, "frame_period.*outside"),
        ({"world_frame": 3}, "world_frame"),
        ({"world_frame": ""}, "world_frame: the frame id is empty"),
        ({"world_frame": "/world"}, "world_frame.*starts with '/'"),
        ({"base_frame": "tool 0"}, "base_frame.*whitespace"),
        ({"base_frame": "world"}, "world_frame/base_frame: both are 'world'"),
        ({"camera_to_base": [0.0, 0.0, math.nan, 0.0, 0.0, 0.0, 1.0]}, "camera_to_base.*finite"),
        ({"camera_to_base": [0.0] * 7}, "camera_to_base: the quaternion"),
        ({"camera_to_base": [0.0] * 3}, "camera_to_base: expected"),
        ({"world_axes": "sideways"}, "world_axes"),
        ({"publish_when_lost": "sometimes"}, "publish_when_lost"),
        ({"position_variance_floor": 0.0}, "position_variance_floor.*range"),
    ],
)
def test_bad_parameters_name_themselves(context, overrides, message) -> None:
    with pytest.raises(SettingsError, match=message):
        settings_of(context, **overrides)


def test_the_shipped_parameter_file_lists_every_parameter_at_its_default(context) -> None:
    path = Path(__file__).resolve().parents[1] / "config" / "tracker.yaml"
    listed = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    assert listed == {spec.name: spec.default for spec in PARAMETERS}
    assert not {spec.name for spec in TEST_HOOKS} & set(listed)  # test hooks stay out
    node = Node(
        "remote_tracker", context=context, cli_args=["--ros-args", "--params-file", str(path)]
    )
    try:
        declare_parameters(node)
        assert read_settings(node).frame_stride is None  # 0 in the file: the checkpoint's
    finally:
        node.destroy_node()


def test_run_time_changes_are_checked_and_configure_parameters_refused(context) -> None:
    node = Node("change_test", context=context)
    try:
        declare_parameters(node)
        settings, reason = check_change(
            node, [Parameter("world_frame", value="map"), Parameter("path_max_size", value=7)], True
        )
        assert reason == "" and (settings.world_frame, settings.path_max_size) == ("map", 7)
        settings, reason = check_change(node, [Parameter("checkpoint", value="x.pt")], True)
        assert settings is None
        assert reason.startswith("checkpoint: read when the node is configured")
        assert "lifecycle" in reason and "restart" in reason
        # Unconfigured, a configure-time parameter is taken (read at the next configure).
        settings, reason = check_change(node, [Parameter("checkpoint", value="x.pt")], False)
        assert (settings.checkpoint, reason) == ("x.pt", "")
        bad = [0.0, 0.0, 0.0, float("nan"), 0.0, 0.0, 1.0]
        settings, reason = check_change(node, [Parameter("camera_to_base", value=bad)], True)
        assert settings is None and "camera_to_base" in reason and "finite" in reason
        # The whole set is checked: a change that breaks a cross-parameter rule is refused.
        settings, reason = check_change(node, [Parameter("dark_level", value=0.99)], True)
        assert settings is None and "dark_level" in reason
        # Parameters that are not the node's own (use_sim_time) pass.
        settings, reason = check_change(node, [Parameter("use_sim_time", value=True)], True)
        assert reason == ""
    finally:
        node.destroy_node()


def test_device_parameter_resolution() -> None:
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(SettingsError, match="'gpu0' is not a torch device"):
        resolve_device("gpu0")
    if torch.cuda.is_available():
        assert resolve_device("cuda:0") == "cuda:0"
        with pytest.raises(SettingsError, match="CUDA device"):
            resolve_device(f"cuda:{torch.cuda.device_count()}")
    else:
        with pytest.raises(SettingsError, match="CUDA is not available"):
            resolve_device("cuda:0")


def test_help_lists_test_hooks_apart_from_the_parameters() -> None:
    text = describe_parameters()
    production, hooks = text.split("Test hooks (for tests only, not for production):")
    assert "processing_delay" in hooks and "processing_delay" not in production
    assert all(f"  {spec.name} (default" in production for spec in PARAMETERS)
    assert all(spec.description.startswith("TEST HOOK") for spec in TEST_HOOKS)
