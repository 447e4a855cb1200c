"""Turn the data arguments of `remote train`, `train-flow` and `evaluate` into sequences.

A data argument is one of:

- a rosbag2 bag directory (holds ``metadata.yaml``) or ``.mcap`` file from `remote convert`:
  read with ``msg_bridge.bag.read_sequence``;
- a dataset folder: ``--format`` (default simcol) picks the reader; a SimCol-layout folder
  holding several ``Frames_<id>/`` folders (the simulator's output, or a SimCol3D
  ``SyntheticColon_*`` folder) gives one sequence per ``Frames_<id>``;
- ``sim:SEED:FRAMES[:SCENE[:WxH]]``: a simulator sequence rendered into memory.

With the TF-label flags (``add_tf_label_arguments``: ``--tf-world``, ``--tf-tool``,
``--camera-to-tool``, ``--tf-tolerance-ms``) every bag argument is a user's recorded bag whose
ground truth is the robot's TF (``msg_bridge.bag.TfLabels``) instead of a pose topic; dataset
folders and ``sim:`` specs keep their own poses.

``--camera-to-tool`` alone (no ``--tf-world`` / ``--tf-tool``) says the labels of a dataset folder
or a bag are a tool's (a tracker marker's, a flange's): X = T_tool_cam, and the camera's poses
are T_world_cam = T_world_tool @ X (``remote_core.data.tool_frame``). ``open_sources`` applies it:
the reader converts at the boundary (NEPose, TUM folder, EndoSLAM), a bag's labels are its poses
with the bag's own X (custom data ``remote.camera_to_tool``) taken out. ``sim:`` specs and
SimCol folders hold camera poses and refuse it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from remote_ros.cli import UserError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from msg_bridge.bag import BagSequence, TfLabels
    from msg_bridge.bag.sequence_like import SequenceLike

SIMCOL_FRAMES_PREFIX = "Frames_"


def is_bag(path: Path) -> bool:
    """True for a rosbag2 directory or a single MCAP file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (
        path.is_file() and path.suffix == ".mcap"
    )


_TF_FLAGS = ("--tf-world", "--tf-tool", "--camera-to-tool")


def add_tf_label_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the flags that label bags from the robot's TF (read by ``tf_labels_from_args``)."""
    group = parser.add_argument_group(
        "labels from the robot's TF (a recorded bag with images, /tf and /tf_static)"
    )
    group.add_argument(
        "--tf-world", metavar="FRAME", help="TF frame the poses are in (e.g. world, base_link)"
    )
    group.add_argument(
        "--tf-tool", metavar="FRAME", help="TF frame the endoscope is mounted on (e.g. tool0)"
    )
    group.add_argument(
        "--camera-to-tool",
        nargs=7,
        type=float,
        metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
        help="X = T_tool_cam: the camera optical frame's pose in the tool frame (maps camera "
        "points into tool coordinates; T_world_cam = T_world_tool @ X), metres and a unit "
        "quaternion in ROS order x y z w. With --tf-world/--tf-tool: the robot's tool; alone: "
        "the labels of a dataset folder or bag are the tool's (e.g. NEPose's tracker marker)",
    )
    group.add_argument(
        "--tf-tolerance-ms",
        type=float,
        metavar="MS",
        help="how far an image stamp may lie outside a /tf edge's samples and still take its "
        "end sample (default: half of that edge's median period)",
    )


def camera_to_tool_from_args(args: argparse.Namespace) -> NDArray[np.float64] | None:
    """``--camera-to-tool`` X Y Z QX QY QZ QW as the 4x4 X = T_tool_cam, None when not given;
    UserError for a bad one."""
    from msg_bridge.bag import extrinsic_matrix

    if args.camera_to_tool is None:
        return None
    try:
        return extrinsic_matrix(args.camera_to_tool)
    except ValueError as exc:
        raise UserError(f"--camera-to-tool: {exc}") from exc


def camera_to_tool_for_reader(args: argparse.Namespace) -> NDArray[np.float64]:
    """``--camera-to-tool`` (given) for the dataset reader of ``args.fmt``; UserError when that
    reader's poses are the camera's (it takes no camera_to_tool)."""
    from remote_core.data import DatasetError, format_options
    from remote_core.data.tool_frame import CAMERA_TO_TOOL_KEY

    try:
        takes = CAMERA_TO_TOOL_KEY in format_options(args.fmt)
    except DatasetError as exc:
        raise UserError(str(exc)) from exc
    if not takes:
        raise UserError(
            f"--camera-to-tool does not apply to --format {args.fmt} (its poses are the "
            "camera's); it applies to labels in a tool's frame (nepose, tum, endoslam, bag-tf)"
        )
    X = camera_to_tool_from_args(args)
    assert X is not None
    return X


def tf_labels_from_args(args: argparse.Namespace) -> TfLabels | None:
    """The TfLabels of the flags, None when neither --tf-world nor --tf-tool is given (then
    --camera-to-tool alone is a dataset's or bag's X, see ``camera_to_tool_from_args``);
    UserError for a partial or bad set."""
    from msg_bridge.bag import TfLabels

    values = (args.tf_world, args.tf_tool, args.camera_to_tool)
    if args.tf_world is None and args.tf_tool is None:
        if args.tf_tolerance_ms is not None:
            raise UserError(f"--tf-tolerance-ms needs {', '.join(_TF_FLAGS)}")
        return None
    missing = [flag for flag, value in zip(_TF_FLAGS, values, strict=True) if value is None]
    if missing:
        raise UserError(f"{', '.join(_TF_FLAGS)} go together; missing {', '.join(missing)}")
    tolerance = args.tf_tolerance_ms
    if tolerance is not None and not tolerance >= 0:
        raise UserError(f"--tf-tolerance-ms must be >= 0, got {tolerance}")
    T_tool_cam = camera_to_tool_from_args(args)
    if T_tool_cam is None:
        raise UserError("--tf-world and --tf-tool need --camera-to-tool (X = T_tool_cam)")
    try:
        return TfLabels(
            args.tf_world,
            args.tf_tool,
            T_tool_cam,
            None if tolerance is None else round(tolerance * 1e6),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def read_bag(path: Path, tf_labels: TfLabels | None = None) -> BagSequence:
    """The bag as a sequence, its poses from ``tf_labels`` if given (else the ground-truth pose
    topic); UserError with the BagError's message (it names the bag) for anything unreadable."""
    from msg_bridge.bag import BagError, read_sequence

    try:
        return read_sequence(path, tf_labels=tf_labels)
    except BagError as exc:
        raise UserError(str(exc)) from exc


def open_sources(
    specs: list[str],
    fmt: str = "simcol",
    tf_labels: TfLabels | None = None,
    camera_to_tool: NDArray[np.float64] | None = None,
) -> list[SequenceLike]:
    """All sequences named by ``specs`` (see the module docstring), in order; bags are labelled
    from the robot's TF when ``tf_labels`` is given; ``camera_to_tool`` (X, without
    ``tf_labels``) makes every sequence's labels a tool's, its poses the camera's."""
    from remote_core.data import DatasetError, format_options, open_sequence
    from remote_core.data.tool_frame import CAMERA_TO_TOOL_KEY, with_camera_to_tool
    from remote_core.train.sources import SIM_PREFIX, simulate_sequence

    sequences: list[SequenceLike] = []
    for spec in specs:
        if spec.startswith(SIM_PREFIX):
            if camera_to_tool is not None:
                raise UserError(f"{spec}: --camera-to-tool does not apply to simulator poses")
            try:
                sequences.append(simulate_sequence(spec))
            except ValueError as exc:
                raise UserError(str(exc)) from exc
            continue
        path = Path(spec)
        if not path.exists():
            raise UserError(f"{spec}: no such file or directory")
        if is_bag(path):
            bag = read_bag(path, tf_labels)
            if camera_to_tool is not None and tf_labels is None:
                bag = with_camera_to_tool(bag, camera_to_tool)
            sequences.append(bag)
            continue
        options = {}
        if camera_to_tool is not None:
            if CAMERA_TO_TOOL_KEY not in format_options(fmt):
                raise UserError(
                    f"{spec}: --camera-to-tool does not apply to --format {fmt} (its poses are "
                    "the camera's); it applies to nepose, tum, endoslam and bags"
                )
            options[CAMERA_TO_TOOL_KEY] = camera_to_tool
        inner = sorted(p for p in path.glob(SIMCOL_FRAMES_PREFIX + "*") if p.is_dir())
        try:
            if fmt == "simcol" and len(inner) > 1:
                sequences.extend(open_sequence(p, fmt, **options) for p in inner)
            else:
                sequences.append(open_sequence(path, fmt, **options))
        except DatasetError as exc:
            raise UserError(str(exc)) from exc
    return sequences
