"""Labels in a tool's frame: the camera-to-tool transform X = T_tool_cam (``camera_to_tool``).

An optical tracker's marker (NEPose), a robot's flange (bag-tf) or any other tool gives the pose
T_world_tool of a body rigidly attached to the camera, not of the camera's optical frame. With
X = T_tool_cam, the camera's pose is T_world_cam = T_world_tool @ X (one name, one direction,
everywhere in the project). A reader given ``camera_to_tool`` converts at the boundary: its
``poses`` are the camera's and its ``camera_to_tool`` attribute keeps X, so the labels as they
were read are ``label_poses(seq) = seq.poses @ inv(X)``. A sequence without the attribute (or
with None) holds its labels as they stand, and they are used as camera poses.

Checkpoints and bags store X under the key ``camera_to_tool`` as a 4x4 nested list (metres).
"""

from __future__ import annotations

import copy
import json
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import invert_pose

Array = NDArray[np.float64]

CAMERA_TO_TOOL_KEY = "camera_to_tool"
"""Checkpoint metadata / bag custom-data key of X (a 4x4 list; JSON text in a bag)."""

RIGID_TOLERANCE = 1e-6
"""Largest deviation of X's rotation block from orthonormal (|R^T R - I|) accepted."""


def check_camera_to_tool(X: ArrayLike, where: str) -> Array:
    """X as a 4x4 float64 rigid transform; ValueError naming ``where`` when it is not one."""
    T = np.asarray(X, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{where}: camera_to_tool must be a finite 4x4 matrix, got {T.shape}")
    R = T[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOLERANCE
        or np.linalg.det(R) <= 0
        or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0])
    ):
        raise ValueError(
            f"{where}: camera_to_tool is not a rigid transform (rotation block not orthonormal "
            "with determinant +1, or last row not [0, 0, 0, 1])"
        )
    return T.copy()


def camera_from_tool(poses: ArrayLike, X: Array) -> Array:
    """T_world_cam [N, 4, 4] = T_world_tool @ X (NaN rows stay NaN)."""
    return np.asarray(poses, dtype=np.float64) @ X


def tool_from_camera(poses: ArrayLike, X: Array) -> Array:
    """T_world_tool [N, 4, 4] = T_world_cam @ inv(X) (NaN rows stay NaN)."""
    return np.asarray(poses, dtype=np.float64) @ invert_pose(X)


def sequence_camera_to_tool(seq: Any) -> Array | None:
    """The X a sequence's poses were converted with, or None (its labels are its poses)."""
    X = getattr(seq, CAMERA_TO_TOOL_KEY, None)
    return None if X is None else np.asarray(X, dtype=np.float64)


def label_poses(seq: Any) -> Array:
    """The labels as read [N, 4, 4]: ``seq.poses @ inv(X)`` for a sequence converted with X,
    else ``seq.poses`` (metres; NaN where not valid)."""
    X = sequence_camera_to_tool(seq)
    poses = np.asarray(seq.poses, dtype=np.float64)
    return poses.copy() if X is None else tool_from_camera(poses, X)


def with_camera_to_tool(seq: Any, X: ArrayLike) -> Any:
    """A shallow copy of ``seq`` whose poses are its labels (``label_poses``) composed with
    ``X``: T_world_cam = T_world_label @ X; its ``camera_to_tool`` is X and its ``conversion``
    says so. Frames are shared with ``seq``."""
    T = check_camera_to_tool(X, str(getattr(seq, "name", "sequence")))
    labels = label_poses(seq)
    out = copy.copy(seq)
    out.poses = camera_from_tool(labels, T)
    setattr(out, CAMERA_TO_TOOL_KEY, T)
    conversion = getattr(seq, "conversion", "")
    if isinstance(conversion, str):
        out.conversion = f"{conversion}; {describe_camera_to_tool(T)}".lstrip("; ")
    return out


def apply_camera_to_tool(seq: Any, X: ArrayLike | None, where: str) -> None:
    """A reader's boundary conversion, in place: with X, ``seq.poses`` (read as the tool's)
    become the camera's (``@ X``), ``seq.camera_to_tool`` is X and the conversion text says
    so; without, ``seq.camera_to_tool`` is None. DatasetError naming ``where`` for a bad X."""
    from remote_core.data.errors import DatasetError

    if X is None:
        seq.camera_to_tool = None
        return
    try:
        T = check_camera_to_tool(X, where)
    except ValueError as exc:
        raise DatasetError(str(exc)) from exc
    seq.poses = camera_from_tool(seq.poses, T)
    seq.camera_to_tool = T
    seq.conversion = f"{seq.conversion}; {describe_camera_to_tool(T)}"


def describe_camera_to_tool(X: Array) -> str:
    """One clause for a ``conversion`` text."""
    from remote_core.geometry import rotation_angle

    angle = float(np.degrees(rotation_angle(X[:3, :3])))
    return (
        f"camera poses = label poses @ camera_to_tool X (T_tool_cam: translation "
        f"{np.round(X[:3, 3], 6).tolist()} m, rotation {angle:.2f} deg)"
    )


def camera_to_tool_to_list(X: ArrayLike) -> list[list[float]]:
    """X as the metadata form: a 4x4 nested list of floats."""
    return [[float(v) for v in row] for row in np.asarray(X, dtype=np.float64)]


def camera_to_tool_from_metadata(value: Any, where: str) -> Array:
    """X from a metadata value (a 4x4 nested list, or its JSON text as a bag stores it);
    ValueError naming ``where`` otherwise."""
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{where}: camera_to_tool is not JSON ({exc})") from exc
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: camera_to_tool is not a 4x4 list of numbers") from exc
    return check_camera_to_tool(matrix, where)
