"""NEPose reader (nasal endoscopy video with NDI optical-tracker poses).

Layout (NOTES §4)::

    SEQ/Frames/NNNN.jpg    1920x1080 frames with a circular field of view
    SEQ/traj.xlsx          the NDI tracker's raw export: no header, row n = frame NNNN = n

As the authors publish it, a sequence may hold fewer frames than the sheet has rows (the tracker
ran longer than the video was kept) and the frame numbers need not be contiguous (say 0000-0503
and a stray 0998). Row n always belongs to frame n: frames are paired with rows by the number in
their file name, never by their position in a sorted list. Rows without a frame are ignored (a
warning gives the counts, once per sequence); a frame whose number has no row is an error naming
the file.

traj.xlsx columns (0-based): 4 status ("OK", or e.g. "Too Few Markers" whose numbers are garbage),
5-8 quaternion w x y z, 9-11 position in millimetres. A row whose status is not "OK" gives an
invalid pose (flag False, NaN), not an error; an OK row with a bad number is an error.

Frame convention: each row is the pose of the tracker's marker body on the endoscope's handle in
the tracker's frame (NOTES §6), not the camera's. Given ``camera_to_tool`` (X = T_marker_cam,
4x4, metres, e.g. from `remote calibrate`), the poses become the camera's, T_world_cam =
T_world_marker @ X, and X is kept as ``camera_to_tool`` (remote_core.data.tool_frame); without
it the marker's poses are used as they stand. Converted: mm -> m (before X is applied).

Frames are cropped to a square around the circular view: ``crop="center"`` (default) takes the
centred square of side min(H, W), which for 1920x1080 is x in [420, 1500), as the authors' code
does; ``crop=(x, y, size)`` takes that square; ``crop=None`` keeps the full frame. A given K is at
the full frame's resolution and is shifted with the crop. Stamps come from the frame number n:
round(n * 1e9 / fps), so a gap in the numbers is a gap in time (the tracker re-anchors across
it); the dataset's frame rate is not published, 30 fps is assumed by default.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from remote_core.data.errors import (
    DatasetError,
    DatasetLayoutError,
    FrameCountError,
    FrameReadError,
    PoseFileError,
)
from remote_core.data.files import (
    check_K_option,
    first_readable_frame,
    numbered_files,
    read_rgb,
    require_dir,
    stamps_from_frame_numbers,
)
from remote_core.data.options import CROP, FPS, INTRINSICS, ReaderOption
from remote_core.data.sequence import Sequence
from remote_core.data.tool_frame import apply_camera_to_tool
from remote_core.data.xlsx import cell_number, read_rows
from remote_core.geometry import quat_to_rot

DEFAULT_FPS = 30.0
STATUS_COLUMN = 4
QUATERNION_COLUMNS = (5, 6, 7, 8)
POSITION_COLUMNS = (9, 10, 11)
QUAT_NORM_TOLERANCE = 1e-2

Crop = tuple[int, int, int]

_log = logging.getLogger(__name__)


def _parse_traj(path: Path, wanted: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """(valid [M], rows [M, 7] as tx ty tz (metres) qw qx qy qz; NaN where not valid) for the
    M rows of the sheet; only the rows in ``wanted`` (0-based, those with a frame) are parsed."""
    rows = read_rows(path)
    while rows and all(cell is None for cell in rows[-1]):
        rows.pop()
    if not rows:
        raise PoseFileError(f"{path}: the sheet is empty")
    valid = np.zeros(len(rows), dtype=bool)
    values = np.full((len(rows), 7), np.nan)
    for index, row in enumerate(rows):
        if index not in wanted:
            continue
        status = row[STATUS_COLUMN] if len(row) > STATUS_COLUMN else None
        if not (isinstance(status, str) and status.strip() == "OK"):
            continue
        where = f"{path}: row {index + 1}"
        quat = [cell_number(row, c, where) for c in QUATERNION_COLUMNS]
        position_mm = [cell_number(row, c, where) for c in POSITION_COLUMNS]
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise PoseFileError(f"{where}: quaternion norm {norm:.6g} is not 1")
        values[index] = [*(v / 1000.0 for v in position_mm), *quat]
        valid[index] = True
    return valid, values


def _resolve_crop(crop: object, width: int, height: int, where: str) -> Crop | None:
    if crop is None:
        return None
    if crop == "center":
        size = min(width, height)
        return (width - size) // 2, (height - size) // 2, size
    try:
        x, y, size = (int(v) for v in (crop if isinstance(crop, Iterable) else ()))
    except (TypeError, ValueError):
        raise DatasetError(
            f"{where}: crop must be 'center', None or (x, y, size), got {crop!r}"
        ) from None
    if x < 0 or y < 0 or size <= 0 or x + size > width or y + size > height:
        raise DatasetError(
            f"{where}: crop x={x} y={y} size={size} does not fit the {width}x{height} frames"
        )
    return x, y, size


class NePoseSequence(Sequence):
    """One NEPose sequence; see the module docstring for layout, crop and conventions."""

    OPTIONS = (
        FPS,
        CROP,
        ReaderOption(
            name="trajectory",
            flag="--trajectory",
            help="the NDI export, if not SEQ/traj.xlsx",
            metavar="FILE",
        ),
        INTRINSICS,
    )

    def __init__(
        self,
        path: str | Path,
        *,
        fps: float = DEFAULT_FPS,
        crop: str | tuple[int, int, int] | None = "center",
        trajectory: str | Path | None = None,
        K: ArrayLike | None = None,
        camera_to_tool: ArrayLike | None = None,
    ) -> None:
        seq = require_dir(Path(path), "NEPose sequence folder")
        frames_dir = require_dir(seq / "Frames", "NEPose Frames folder")
        frames = numbered_files(frames_dir, r"(\d+)\.(?:jpg|jpeg|png)")
        if not frames:
            raise DatasetLayoutError(f"{frames_dir}: no NNNN.jpg frames")
        traj = Path(trajectory) if trajectory is not None else seq / "traj.xlsx"
        numbers = np.array([number for number, _ in frames], dtype=np.int64)
        row_valid, rows = _parse_traj(traj, set(numbers.tolist()))
        beyond = numbers >= len(rows)
        if beyond.any():
            missing = frames[int(np.argmax(beyond))][1]
            raise FrameCountError(
                f"{missing}: frame {int(numbers[beyond][0])} has no row in {traj} "
                f"({len(rows)} rows, numbered 0-{len(rows) - 1})"
            )
        if len(rows) > len(frames):
            _log.warning(
                "%s: %d rows but %d frames in %s; rows without a frame are ignored",
                traj,
                len(rows),
                len(frames),
                frames_dir,
            )
        valid, rows = row_valid[numbers], rows[numbers]
        self._frame_paths = [p for _, p in frames]
        first = first_readable_frame(self._frame_paths)
        self._full_size = (first.shape[1], first.shape[0])
        self._crop = _resolve_crop(crop, *self._full_size, str(seq))
        intrinsics = check_K_option(K, str(seq))
        if intrinsics is not None and self._crop is not None:
            intrinsics = intrinsics.copy()
            intrinsics[0, 2] -= self._crop[0]
            intrinsics[1, 2] -= self._crop[1]
        poses = np.full((len(frames), 4, 4), np.nan)
        poses[valid, :3, :3] = quat_to_rot(rows[valid, 3:])
        poses[valid, :3, 3] = rows[valid, :3]
        poses[valid, 3] = [0.0, 0.0, 0.0, 1.0]
        crop_text = "none" if self._crop is None else "x={} y={} size={}".format(*self._crop)
        super().__init__(
            name=seq.name,
            stamps_ns=stamps_from_frame_numbers(numbers, fps, str(seq)),
            poses=poses,
            valid=valid,
            K=intrinsics,
            native_unit="mm",
            source_format="nepose",
            conversion=(
                "NEPose NDI export (quaternion w x y z, position mm, status) -> marker-to-world "
                "metres (the tracker marker's pose; without a hand-eye camera_to_tool it stands "
                "for the camera's), non-OK rows invalid; "
                f"frames paired with rows by number; crop {crop_text}; stamps from the frame "
                f"numbers at {fps:g} fps"
            ),
            source_path=seq,
        )
        apply_camera_to_tool(self, camera_to_tool, str(seq))

    def _read_frame(self, index: int) -> np.ndarray:
        path = self._frame_paths[index]
        rgb = read_rgb(path)
        if (rgb.shape[1], rgb.shape[0]) != self._full_size:
            raise FrameReadError(
                f"{path}: frame is {rgb.shape[1]}x{rgb.shape[0]}, the sequence's first frame is "
                f"{self._full_size[0]}x{self._full_size[1]}"
            )
        if self._crop is None:
            return rgb
        x, y, size = self._crop
        return np.ascontiguousarray(rgb[y : y + size, x : x + size])
