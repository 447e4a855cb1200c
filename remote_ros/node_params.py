"""The tracker node's ROS parameters: one table declares them, documents them and reads them.

Every parameter is read-only (read once at start-up; restart the node to change one) and carries
a description and, for numbers, a range, so `ros2 param describe` shows the same text as
``tracker_node --help`` and docs/node.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node

QOS_CHOICES = ("auto", "reliable", "best_effort")
TRANSPORT_CHOICES = ("raw", "compressed")
IDENTITY_POSE_XYZ_QXYZW = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]


class SettingsError(ValueError):
    """A parameter value is not acceptable: names the parameter and what is wrong."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type is the parameter's type), text, limits."""

    name: str
    default: Any
    description: str
    int_range: tuple[int, int] | None = None
    float_range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None

    @property
    def is_real(self) -> bool:
        """A floating-point number or list of them: integers are accepted too (``x:=0``)."""
        value = self.default[0] if isinstance(self.default, list) else self.default
        return isinstance(value, float)

    def descriptor(self) -> ParameterDescriptor:
        """The rcl_interfaces descriptor: description, constraints, range, read-only."""
        descriptor = ParameterDescriptor(
            name=self.name,
            description=self.description,
            read_only=True,
            dynamic_typing=self.is_real,
        )
        if self.int_range is not None:
            low, high = self.int_range
            descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
        if self.float_range is not None:
            low, high = self.float_range
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=low, to_value=high, step=0.0)
            ]
        if self.choices is not None:
            descriptor.additional_constraints = "one of: " + ", ".join(self.choices)
        return descriptor


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("checkpoint", "", "REMOTE checkpoint file; empty: the shipped remote_sim.pt"),
    ParamSpec("device", "cpu", "torch device: cpu, cuda, cuda:N, or auto (cuda when available)"),
    ParamSpec(
        "torch_threads",
        0,
        "CPU threads for inference; 0: torch's default (all cores)",
        int_range=(0, 256),
    ),
    ParamSpec(
        "precision",
        "auto",
        "network arithmetic: auto (bf16 where the device has native bf16, else fp32), fp32 "
        "(reference), bf16",
        choices=("auto", "fp32", "bf16"),
    ),
    ParamSpec("frame_stride", 4, "k: a pose for every k-th frame by stamp", int_range=(1, 100)),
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
        "width or height 0: no crop",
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
        "path_max_size", 1024, "poses kept in ~/path (oldest dropped)", int_range=(1, 100000)
    ),
    ParamSpec(
        "initial_pose",
        IDENTITY_POSE_XYZ_QXYZW,
        "[x, y, z, qx, qy, qz, qw] of the first frame's camera in world_frame (metres; "
        "ROS quaternion order)",
    ),
    ParamSpec(
        "pairing_tolerance",
        1.0,
        "frame periods a keyframe's stamp may be late (early: at most 0.5) before a gap re-anchors",
        float_range=(0.0, 10.0),
    ),
    ParamSpec(
        "frame_period",
        0.0,
        "nominal camera frame period in seconds; 0: estimated from the received stamps",
        float_range=(0.0, 10.0),
    ),
    ParamSpec("world_frame", "odom", "frame id of the poses, path and odometry"),
    ParamSpec("camera_frame", "", "odometry child frame id; empty: the image header's frame id"),
    ParamSpec(
        "position_variance_per_pair",
        1.0e-6,
        "odometry position variance (m^2, per axis) added per chained pair",
        float_range=(0.0, 1.0),
    ),
    ParamSpec(
        "orientation_variance_per_pair",
        1.0e-4,
        "odometry orientation variance (rad^2, per axis) added per chained pair",
        float_range=(0.0, 10.0),
    ),
    ParamSpec(
        "dark_level",
        0.02,
        "mean intensity (0..1) below which a frame is degenerate (lost)",
        float_range=(0.0, 1.0),
    ),
    ParamSpec(
        "bright_level",
        0.98,
        "mean intensity (0..1) above which a frame is degenerate (lost)",
        float_range=(0.0, 1.0),
    ),
    ParamSpec(
        "min_contrast",
        0.004,
        "intensity std (0..1) below which a frame is degenerate (lost)",
        float_range=(0.0, 1.0),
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
        "processing_delay",
        0.0,
        "extra seconds of work per processed frame (to test behaviour under load)",
        float_range=(0.0, 10.0),
    ),
)


@dataclass(frozen=True)
class NodeSettings:
    """The node's parameter values, checked."""

    checkpoint: str
    device: str
    torch_threads: int
    precision: str
    frame_stride: int
    input_size: tuple[int, int] | None
    crop: tuple[int, int, int, int] | None
    image_transport: str
    qos: str
    qos_depth: int
    qos_check_period: float
    path_max_size: int
    initial_pose: tuple[float, ...]
    pairing_tolerance: float
    frame_period_ns: int | None
    world_frame: str
    camera_frame: str
    position_variance_per_pair: float
    orientation_variance_per_pair: float
    dark_level: float
    bright_level: float
    min_contrast: float
    diagnostics_period: float
    rate_warning_ratio: float
    processing_delay: float


def declare_parameters(node: Node) -> None:
    """Declare every parameter of ``PARAMETERS`` on ``node`` (values from overrides or defaults).

    Raises SettingsError for an override of the wrong type or out of its range.
    """
    for spec in PARAMETERS:
        try:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except ParameterException as exc:
            raise SettingsError(f"parameter {spec.name}: {exc}") from None


def _real(spec: ParamSpec, value: Any) -> float | list[float]:
    """A real-valued parameter as float(s), checked against its range."""
    items = value if isinstance(value, list) else [value]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
        raise SettingsError(f"parameter {spec.name}: expected numbers, got {value!r}")
    numbers = [float(v) for v in items]
    if spec.float_range is not None:
        low, high = spec.float_range
        if not all(low <= v <= high for v in numbers):
            raise SettingsError(f"parameter {spec.name}: {value!r} is outside [{low}, {high}]")
    return numbers if isinstance(value, list) else numbers[0]


def read_settings(node: Node) -> NodeSettings:
    """Read the declared parameters into NodeSettings; SettingsError names a bad one."""
    values = {spec.name: node.get_parameter(spec.name).value for spec in PARAMETERS}
    for spec in PARAMETERS:
        if spec.is_real:
            values[spec.name] = _real(spec, values[spec.name])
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
    pose = [float(v) for v in values["initial_pose"]]
    if len(pose) != 7:
        raise SettingsError(
            f"parameter initial_pose: expected [x, y, z, qx, qy, qz, qw], got {len(pose)} values"
        )
    if values["bright_level"] <= values["dark_level"]:
        raise SettingsError(
            f"parameters dark_level/bright_level: dark_level {values['dark_level']} must be "
            f"below bright_level {values['bright_level']}"
        )
    period = float(values.pop("frame_period"))
    values.update(
        input_size=(int(height), int(width)) if height else None,
        crop=tuple(crop) if crop[2] and crop[3] else None,
        initial_pose=tuple(pose),
        frame_period_ns=round(period * 1e9) if period > 0 else None,
    )
    return NodeSettings(**values)


def describe_parameters() -> str:
    """The parameter table as text for ``tracker_node --help``."""
    lines = []
    for spec in PARAMETERS:
        limits = ""
        if spec.int_range or spec.float_range:
            low, high = spec.int_range or spec.float_range
            limits = f" [{low}..{high}]"
        if spec.choices:
            limits = f" {{{'|'.join(spec.choices)}}}"
        lines.append(f"  {spec.name} (default {spec.default!r}){limits}\n      {spec.description}")
    return "\n".join(lines)
