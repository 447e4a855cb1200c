"""The tracker node's ROS parameters: one table declares them, documents them and checks them.

Each `ParamSpec` carries the description and limits that `ros2 param describe`, ``tracker_node
--help``, config/tracker.yaml and docs/node.md show, and whether the parameter can change at run
time (``ros2 param set``). Run-time parameters are re-checked as a whole set before a change is
taken (`check_change`), with the same checks as at start-up (`settings_from_values`). The others
are read when the node is configured: while it is configured (inactive or active) a change is
refused with the reason; in the unconfigured state it is accepted and used at the next
configure. `TEST_HOOKS` are parameters for tests only, declared and listed apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from msg_bridge.frames import WORLD_FRAME, FrameIdError, check_frame_id

QOS_CHOICES = ("auto", "reliable", "best_effort")
TRANSPORT_CHOICES = ("raw", "compressed")
WORLD_AXES_CHOICES = ("optical", "rep103")
WHEN_LOST_CHOICES = ("held_pose", "null_pose", "none")
IDENTITY_POSE_XYZ_QXYZW = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]


class SettingsError(ValueError):
    """A parameter value is not acceptable: names the parameter and what is wrong."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type is the parameter's type), text, limits, and
    whether it can change at run time (``dynamic``)."""

    name: str
    default: Any
    description: str
    int_range: tuple[int, int] | None = None
    float_range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    dynamic: bool = False

    @property
    def is_real(self) -> bool:
        """A floating-point number or list of them: integers are accepted too (``x:=0``)."""
        value = self.default[0] if isinstance(self.default, list) else self.default
        return isinstance(value, float)

    @property
    def when(self) -> str:
        """When a new value takes effect, in words."""
        if self.dynamic:
            return "changes at run time"
        return "read at configure (set it while unconfigured, or restart)"

    def descriptor(self) -> ParameterDescriptor:
        """The rcl_interfaces descriptor: description, constraints, range.

        Not ``read_only``: rclpy would refuse a read-only parameter without saying why, and a
        configure-time parameter may be set while the node is unconfigured. The node's own
        check refuses changes with the reason.
        """
        descriptor = ParameterDescriptor(
            name=self.name,
            description=self.description,
            read_only=False,
            dynamic_typing=self.is_real,
        )
        if self.int_range is not None:
            int_low, int_high = self.int_range
            descriptor.integer_range = [IntegerRange(from_value=int_low, to_value=int_high, step=0)]
        if self.float_range is not None:
            low, high = self.float_range
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=low, to_value=high, step=0.0)
            ]
        constraints = [self.when]
        if self.choices is not None:
            constraints.insert(0, "one of: " + ", ".join(self.choices))
        descriptor.additional_constraints = "; ".join(constraints)
        return descriptor


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("checkpoint", "", "REMOTE checkpoint file; empty: the shipped remote_sim.pt"),
    ParamSpec("device", "cpu", "torch device: cpu, cuda, cuda:N, or auto (cuda when available)"),
    ParamSpec(
        "torch_threads",
        0,
        "CPU threads for inference; 0: auto (the free cores, timed 1 against N at start-up)",
        int_range=(0, 256),
    ),
    ParamSpec(
        "pair_workers",
        0,
        "keyframe pairs run at once on the CPU, one engine thread each, while the next frames "
        "come in (the same poses, published in order); 0: auto (the free cores at configure, "
        "1 on a GPU); 1: one pair at a time on torch_threads threads",
        int_range=(0, 64),
    ),
    ParamSpec(
        "precision",
        "auto",
        "network arithmetic: auto (bf16 where the device has native bf16, else fp32), fp32 "
        "(reference), bf16, int8 (backend onnxruntime)",
        choices=("auto", "fp32", "bf16", "int8"),
    ),
    ParamSpec(
        "backend",
        "auto",
        "inference engine: torch, onnxruntime (CPU; encoder and pair head exported at "
        "start-up), auto (torch on a GPU or an AMX CPU, else ONNX Runtime int8 when it "
        "passes its accuracy check)",
        choices=("torch", "onnxruntime", "auto"),
    ),
    ParamSpec(
        "frame_stride",
        0,
        "k: a pose for every k-th frame by stamp; 0: the checkpoint's training stride (4 "
        "without one)",
        int_range=(0, 100),
    ),
    ParamSpec(
        "keyframe_motion_px",
        -1.0,
        "median image motion (pixels at the network input) from which a frame at or after "
        "frame_stride is the next keyframe; 0: the fixed stride (the paper's); negative: the "
        "checkpoint's (0 without one)",
        float_range=(-1.0, 1000.0),
    ),
    ParamSpec(
        "keyframe_max_span",
        0,
        "with keyframe_motion_px: the latest keyframe, in frame periods after the last one; 0: "
        "the checkpoint's (16 without one)",
        int_range=(0, 1000),
    ),
    ParamSpec(
        "input_height", 0, "network input height in pixels; 0: the model's", int_range=(0, 4096)
    ),
    ParamSpec(
        "input_width", 0, "network input width in pixels; 0: the model's", int_range=(0, 4096)
    ),
    ParamSpec(
        "crop",
        [0, 0, 0, 0],
        "[x, y, width, height] cut from each image (native pixels) before resizing; "
        "[0, 0, 0, 0]: the checkpoint's training crop (none without one; [0, 0, W, H] of the "
        "camera forces whole frames)",
    ),
    ParamSpec(
        "image_transport",
        "raw",
        "raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage on `image`",
        choices=TRANSPORT_CHOICES,
    ),
    ParamSpec(
        "qos",
        "auto",
        "image subscription reliability; auto matches the publishers (best_effort when any "
        "publisher is best effort or none is known yet)",
        choices=QOS_CHOICES,
    ),
    ParamSpec("qos_depth", 5, "image subscription history depth", int_range=(1, 100)),
    ParamSpec(
        "qos_check_period",
        1.0,
        "seconds between checks of the image publishers' QoS",
        float_range=(0.1, 60.0),
    ),
    ParamSpec(
        "path_max_size",
        1024,
        "poses kept in ~/path (oldest dropped)",
        int_range=(1, 100000),
        dynamic=True,
    ),
    ParamSpec(
        "world_axes",
        "optical",
        "axes of world_frame: optical (those of initial_pose's frame: with the identity, the "
        "first camera optical frame, x right, y down, z forward; the bags' world) or rep103 "
        "(rotated: x along the first view direction, y left, z up)",
        choices=WORLD_AXES_CHOICES,
    ),
    ParamSpec(
        "initial_pose",
        IDENTITY_POSE_XYZ_QXYZW,
        "[x, y, z, qx, qy, qz, qw] of the tracked frame (base_frame if set, else the camera) "
        "at the first frame, in world_frame before the world_axes rotation (metres; ROS "
        "quaternion order)",
    ),
    ParamSpec(
        "pairing_tolerance",
        1.0,
        "frame periods a keyframe's stamp may be late (early: at most 0.5) before a gap re-anchors",
        float_range=(0.0, 10.0),
    ),
    ParamSpec(
        "fusion",
        True,
        "fuse each pair's network motion with the motion prior (constant velocity, weighted by "
        "the per-pair uncertainty; the published covariance is the fused one); false: the "
        "network's own motion, the paper's raw numbers",
    ),
    ParamSpec(
        "frame_period",
        0.0,
        "nominal camera frame period in seconds; 0: estimated from the received stamps",
        float_range=(0.0, 10.0),
    ),
    ParamSpec(
        "world_frame",
        WORLD_FRAME,
        "frame id of the poses, path, odometry and TF parent (the bags' ground truth frame too)",
        dynamic=True,
    ),
    ParamSpec(
        "camera_frame",
        "",
        "the camera's (optical) frame id in TF and odometry; empty: the image header's frame "
        "id (camera_optical if that is empty too)",
        dynamic=True,
    ),
    ParamSpec(
        "base_frame",
        "",
        "frame id of the tracked body (e.g. the tool the endoscope is mounted on); empty: none, "
        "the camera is tracked. Set it together with camera_to_base",
        dynamic=True,
    ),
    ParamSpec(
        "camera_to_base",
        IDENTITY_POSE_XYZ_QXYZW,
        "[x, y, z, qx, qy, qz, qw]: pose of camera_frame in base_frame (metres; ROS quaternion "
        "order; a hand-eye calibration's camera-to-tool transform); used when base_frame is set",
        dynamic=True,
    ),
    ParamSpec(
        "publish_tf",
        True,
        "broadcast world_frame -> camera_frame (or -> base_frame, with base_frame -> "
        "camera_frame on /tf_static) on /tf at the pose rate",
        dynamic=True,
    ),
    ParamSpec(
        "position_variance_floor",
        1.0e-8,
        "odometry position variance (m^2, per axis) at the initial pose; the covariance never "
        "goes below it",
        float_range=(1.0e-12, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "orientation_variance_floor",
        1.0e-6,
        "odometry orientation variance (rad^2, per axis) at the initial pose",
        float_range=(1.0e-12, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "position_variance_per_pair",
        1.0e-6,
        "odometry position variance (m^2, per axis) added per chained pair",
        float_range=(0.0, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "orientation_variance_per_pair",
        1.0e-4,
        "odometry orientation variance (rad^2, per axis) added per chained pair",
        float_range=(0.0, 10.0),
        dynamic=True,
    ),
    ParamSpec(
        "publish_when_lost",
        "held_pose",
        "~/odom while tracking is lost: held_pose (the last pose, covariance 9999), null_pose "
        "(identity, covariance 9999, as rtabmap) or none (nothing); ~/pose and /tf stop",
        choices=WHEN_LOST_CHOICES,
        dynamic=True,
    ),
    ParamSpec(
        "dark_level",
        0.02,
        "mean intensity (0..1) below which a frame is skipped (bad)",
        float_range=(0.0, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "bright_level",
        0.98,
        "mean intensity (0..1) above which a frame is skipped (bad)",
        float_range=(0.0, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "min_contrast",
        0.004,
        "intensity std (0..1) below which a frame is skipped (bad)",
        float_range=(0.0, 1.0),
        dynamic=True,
    ),
    ParamSpec(
        "fov_tolerance",
        0.1,
        "warn once when camera_info's field of view differs from the training intrinsics' by "
        "more than this fraction",
        float_range=(0.0, 10.0),
        dynamic=True,
    ),
    ParamSpec(
        "diagnostics_period",
        1.0,
        "seconds between /diagnostics messages",
        float_range=(0.1, 60.0),
    ),
    ParamSpec(
        "rate_warning_ratio",
        0.5,
        "warn when fewer than this fraction of the publisher's frames arrive",
        float_range=(0.0, 1.0),
    ),
    ParamSpec(
        "autostart",
        True,
        "configure and activate at start-up (false: wait for `ros2 lifecycle set`)",
    ),
)

TEST_HOOKS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "processing_delay",
        0.0,
        "TEST HOOK, not for production: extra seconds of work per processed frame (the load "
        "and drop tests' known processing rate)",
        float_range=(0.0, 10.0),
    ),
    ParamSpec(
        "pair_delay",
        0.0,
        "TEST HOOK, not for production: extra seconds each keyframe pair waits on its worker "
        "before its pose head runs (pair_workers > 1: pairs then surely overlap)",
        float_range=(0.0, 10.0),
    ),
)
"""Parameters for tests only: declared like the others, listed apart (--help, docs), not in
config/tracker.yaml."""

ALL_PARAMETERS = PARAMETERS + TEST_HOOKS
_SPECS = {spec.name: spec for spec in ALL_PARAMETERS}


@dataclass(frozen=True)
class NodeSettings:
    """The node's parameter values, checked. Poses are [x, y, z, qx, qy, qz, qw]."""

    checkpoint: str
    device: str
    torch_threads: int
    """0: auto."""
    pair_workers: int
    """0: auto."""
    precision: str
    backend: str
    frame_stride: int | None
    keyframe_motion_px: float | None
    """None: the checkpoint's (parameter negative)."""
    keyframe_max_span: int | None
    """None: the checkpoint's (parameter 0)."""
    """None: the checkpoint's (parameter 0)."""
    input_size: tuple[int, int] | None
    crop: tuple[int, int, int, int] | None
    """None: the checkpoint's (parameter [0, 0, 0, 0])."""
    image_transport: str
    qos: str
    qos_depth: int
    qos_check_period: float
    path_max_size: int
    world_axes: str
    initial_pose: tuple[float, ...]
    pairing_tolerance: float
    fusion: bool
    frame_period_ns: int | None
    world_frame: str
    camera_frame: str
    base_frame: str
    camera_to_base: tuple[float, ...]
    publish_tf: bool
    position_variance_floor: float
    orientation_variance_floor: float
    position_variance_per_pair: float
    orientation_variance_per_pair: float
    publish_when_lost: str
    dark_level: float
    bright_level: float
    min_contrast: float
    fov_tolerance: float
    diagnostics_period: float
    rate_warning_ratio: float
    autostart: bool
    processing_delay: float
    pair_delay: float


def declare_parameters(node: Node) -> None:
    """Declare every parameter (and test hook) on ``node`` (values from overrides or defaults).

    Raises SettingsError for an override of the wrong type or out of its range.
    """
    for spec in ALL_PARAMETERS:
        try:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except ParameterException as exc:
            raise SettingsError(f"parameter {spec.name}: {exc}") from None


def _real(spec: ParamSpec, value: Any) -> float | list[float]:
    """A real-valued parameter as float(s), checked: finite and within its range."""
    items = value if isinstance(value, list) else [value]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
        raise SettingsError(f"parameter {spec.name}: expected numbers, got {value!r}")
    numbers = [float(v) for v in items]
    if not all(math.isfinite(v) for v in numbers):
        raise SettingsError(f"parameter {spec.name}: {value!r} is not finite")
    if spec.float_range is not None:
        low, high = spec.float_range
        if not all(low <= v <= high for v in numbers):
            raise SettingsError(f"parameter {spec.name}: {value!r} is outside [{low}, {high}]")
    return numbers if isinstance(value, list) else numbers[0]


def _pose(name: str, value: list[float]) -> tuple[float, ...]:
    """A [x, y, z, qx, qy, qz, qw] parameter: 7 numbers and a non-zero quaternion."""
    if len(value) != 7:
        raise SettingsError(
            f"parameter {name}: expected [x, y, z, qx, qy, qz, qw], got {len(value)} values"
        )
    if math.hypot(*value[3:]) < 1e-9:
        raise SettingsError(f"parameter {name}: the quaternion {value[3:]} is zero")
    return tuple(value)


def _frame(name: str, value: str, optional: bool) -> str:
    if optional and value == "":
        return value
    try:
        return check_frame_id(value, f"parameter {name}")
    except FrameIdError as exc:
        raise SettingsError(str(exc)) from None


def settings_from_values(values: dict[str, Any]) -> NodeSettings:
    """Check a full set of parameter values (name -> value) into NodeSettings.

    The one check of parameter values, at start-up and for each run-time change: SettingsError
    names the bad parameter and what is wrong.
    """
    values = dict(values)
    for spec in ALL_PARAMETERS:
        if spec.is_real:
            values[spec.name] = _real(spec, values[spec.name])
        elif type(values[spec.name]) is not type(spec.default):
            raise SettingsError(
                f"parameter {spec.name}: expected {type(spec.default).__name__}, got "
                f"{values[spec.name]!r}"
            )
        if spec.choices is not None and values[spec.name] not in spec.choices:
            raise SettingsError(
                f"parameter {spec.name}: {values[spec.name]!r} is not one of {list(spec.choices)}"
            )
    height, width = values.pop("input_height"), values.pop("input_width")
    if (height == 0) != (width == 0):
        raise SettingsError(
            f"parameters input_height/input_width: set both or neither, got {height}x{width}"
        )
    crop = [int(v) for v in values["crop"]]
    if len(crop) != 4 or min(crop) < 0:
        raise SettingsError(f"parameter crop: expected [x, y, width, height] >= 0, got {crop}")
    if crop != [0, 0, 0, 0] and min(crop[2:]) < 1:
        raise SettingsError(
            f"parameter crop: width and height must be >= 1 ([0, 0, 0, 0]: the checkpoint's "
            f"crop), got {crop}"
        )
    if values["bright_level"] <= values["dark_level"]:
        raise SettingsError(
            f"parameters dark_level/bright_level: dark_level {values['dark_level']} must be "
            f"below bright_level {values['bright_level']}"
        )
    frames = {
        name: _frame(name, values[name], optional=name != "world_frame")
        for name in ("world_frame", "camera_frame", "base_frame")
    }
    named = [(name, frame) for name, frame in frames.items() if frame]
    for i, (name, frame) in enumerate(named):
        for other, other_frame in named[i + 1 :]:
            if frame == other_frame:
                raise SettingsError(
                    f"parameters {name}/{other}: both are {frame!r}; a transform needs two frames"
                )
    period = float(values.pop("frame_period"))
    motion_px = float(values["keyframe_motion_px"])
    values.update(
        input_size=(int(height), int(width)) if height else None,
        frame_stride=values["frame_stride"] or None,
        keyframe_motion_px=motion_px if motion_px >= 0 else None,
        keyframe_max_span=values["keyframe_max_span"] or None,
        crop=tuple(crop) if crop != [0, 0, 0, 0] else None,
        initial_pose=_pose("initial_pose", values["initial_pose"]),
        camera_to_base=_pose("camera_to_base", values["camera_to_base"]),
        frame_period_ns=round(period * 1e9) if period > 0 else None,
    )
    return NodeSettings(**values)


def current_values(node: Node) -> dict[str, Any]:
    """The node's values of every declared parameter of the table, by name."""
    return {spec.name: node.get_parameter(spec.name).value for spec in ALL_PARAMETERS}


def read_settings(node: Node) -> NodeSettings:
    """Read the declared parameters into NodeSettings; SettingsError names a bad one."""
    return settings_from_values(current_values(node))


def check_change(
    node: Node, parameters: list[Parameter], configured: bool
) -> tuple[NodeSettings | None, str]:
    """Judge a ``ros2 param set`` (or a set_parameters call) of ``parameters``.

    Returns (the settings with the change, "") when it is accepted, (None, reason) when not:
    a configure-time parameter while the node is ``configured``, or a value that fails the
    checks. Parameters that are not the node's own (use_sim_time, ...) pass unchecked.
    """
    changed = {p.name: p.value for p in parameters if p.name in _SPECS}
    if configured:
        fixed = sorted(name for name in changed if not _SPECS[name].dynamic)
        if fixed:
            return None, (
                f"{', '.join(fixed)}: read when the node is configured and cannot change while "
                "it is configured; deactivate and clean up the node (ros2 lifecycle set "
                "<node> deactivate, then cleanup), set it, and configure again, or restart "
                "the node"
            )
    values = current_values(node)
    values.update(changed)
    try:
        return settings_from_values(values), ""
    except SettingsError as exc:
        return None, str(exc)


def resolve_device(name: str) -> str:
    """The ``device`` parameter as a torch device string (``auto``: cuda when available).

    Raises SettingsError when it is no torch device, or names CUDA on a machine without it.
    """
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError) as exc:
        raise SettingsError(f"parameter device: {name!r} is not a torch device ({exc})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SettingsError(f"parameter device: {name!r} requested but CUDA is not available")
    if device.type == "cuda" and device.index is not None:
        count = torch.cuda.device_count()
        if device.index >= count:
            raise SettingsError(
                f"parameter device: {name!r} requested but there are {count} CUDA device(s)"
            )
    return name


def _describe(specs: tuple[ParamSpec, ...]) -> list[str]:
    lines = []
    for spec in specs:
        limits = ""
        bounds = spec.int_range or spec.float_range
        if bounds:
            limits = f" [{bounds[0]}..{bounds[1]}]"
        if spec.choices:
            limits = f" {{{'|'.join(spec.choices)}}}"
        when = "run time" if spec.dynamic else "configure"
        lines.append(
            f"  {spec.name} (default {spec.default!r}){limits} ({when})\n      {spec.description}"
        )
    return lines


def describe_parameters() -> str:
    """The parameter table as text for ``tracker_node --help`` (test hooks listed apart)."""
    lines = _describe(PARAMETERS)
    lines.append("Test hooks (for tests only, not for production):")
    lines += _describe(TEST_HOOKS)
    return "\n".join(lines)
