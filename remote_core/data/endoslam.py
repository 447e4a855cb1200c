"""EndoSLAM ex-vivo reader (HighCam / LowCam trajectories).

Layout (NOTES §4; this reader reads one trajectory folder)::

    TRAJ/Frames/frame_NNNNNN.jpg     frames (jpg or png)
    TRAJ/Poses/<sheet>.xlsx          one pose sheet (or TRAJ/<sheet>.xlsx, or pose_file=)

The sheet's first non-blank row is a header; columns are found by name (case-insensitive):
trans_x, trans_y, trans_z (metres by default; ``sheet_unit`` says otherwise), quot_x, quot_y,
quot_z, quot_w, and optionally ImageFrame. With ImageFrame, row r holds the pose of frame_<r's
ImageFrame>, and every frame needs exactly one row; without it, rows match frames by order.

Frame convention (an assumption, no calibration ships with the data): the sheet gives the pose of
the tracked endoscope in the tracking system's frame, used as camera-to-world as it stands unless
``camera_to_tool`` (X = T_tool_cam, 4x4, metres, from a hand-eye calibration) is given: then
T_world_cam = T_world_tool @ X (remote_core.data.tool_frame). Only the unit is converted (to
metres) and the quaternion reordered (x y z w -> w x y z). Stamps: frame i at
round(i * 1e9 / fps), 20 fps (the dataset's HighCam/LowCam rate). EndoSLAM's intrinsics ship as
MATLAB files, which this reader does not read: pass ``K`` if you have it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from remote_core.data.errors import DatasetLayoutError, FrameCountError, PoseFileError
from remote_core.data.files import (
    check_K_option,
    numbered_files,
    read_rgb,
    require_dir,
    stamps_from_fps,
)
from remote_core.data.options import FPS, INTRINSICS, ReaderOption
from remote_core.data.sequence import Sequence
from remote_core.data.tool_frame import apply_camera_to_tool
from remote_core.data.xlsx import cell_number, is_blank, read_rows
from remote_core.geometry import quat_to_rot

DEFAULT_FPS = 20.0
QUAT_NORM_TOLERANCE = 1e-2
POSE_COLUMNS = ("trans_x", "trans_y", "trans_z", "quot_x", "quot_y", "quot_z", "quot_w")
FRAME_COLUMN = "imageframe"
UNIT_TO_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def _find_pose_sheet(traj: Path) -> Path:
    candidates = sorted((traj / "Poses").glob("*.xlsx")) if (traj / "Poses").is_dir() else []
    if not candidates:
        candidates = sorted(traj.glob("*.xlsx"))
    candidates = [p for p in candidates if not p.name.startswith("~$")]
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise PoseFileError(f"{traj}: no pose sheet (Poses/*.xlsx or *.xlsx); pass pose_file=")
    names = ", ".join(str(p.relative_to(traj)) for p in candidates)
    raise PoseFileError(f"{traj}: several pose sheets ({names}); choose one with pose_file=")


def _parse_sheet(path: Path, unit_scale: float) -> tuple[np.ndarray | None, np.ndarray]:
    """(ImageFrame numbers or None, rows [M, 7] as tx ty tz (metres) qw qx qy qz)."""
    rows = read_rows(path)
    start = next((i for i, row in enumerate(rows) if not is_blank(row)), None)
    if start is None:
        raise PoseFileError(f"{path}: the sheet is empty")
    header = [str(cell).strip().lower() if cell is not None else "" for cell in rows[start]]
    missing = [name for name in POSE_COLUMNS if name not in header]
    if missing:
        raise PoseFileError(
            f"{path}: header row {start + 1} lacks column(s) {', '.join(missing)} "
            f"(has {', '.join(h for h in header if h)})"
        )
    columns = [header.index(name) for name in POSE_COLUMNS]
    frame_column = header.index(FRAME_COLUMN) if FRAME_COLUMN in header else None
    numbers, values = [], []
    for offset, row in enumerate(rows[start + 1 :], start=start + 2):
        if is_blank(row):
            continue
        where = f"{path}: row {offset}"
        tx, ty, tz, qx, qy, qz, qw = (cell_number(row, c, where) for c in columns)
        norm = float(np.linalg.norm([qw, qx, qy, qz]))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise PoseFileError(f"{where}: quaternion norm {norm:.6g} is not 1")
        values.append([tx * unit_scale, ty * unit_scale, tz * unit_scale, qw, qx, qy, qz])
        if frame_column is not None:
            number = cell_number(row, frame_column, where)
            if number != int(number):
                raise PoseFileError(f"{where}: ImageFrame {number!r} is not an integer")
            numbers.append(int(number))
    if not values:
        raise PoseFileError(f"{path}: no pose rows below the header")
    frame_numbers = np.asarray(numbers, dtype=np.int64) if frame_column is not None else None
    return frame_numbers, np.asarray(values, dtype=np.float64)


def _match_rows(
    sheet: Path, frames: list[tuple[int, Path]], numbers: np.ndarray | None, count: int
) -> np.ndarray:
    """Index of the sheet row for each frame."""
    if numbers is None:
        if count != len(frames):
            raise FrameCountError(
                f"{sheet}: {count} pose rows but {len(frames)} frames (matched by order)"
            )
        return np.arange(count)
    row_of = {}
    for row, number in enumerate(numbers.tolist()):
        if number in row_of:
            raise PoseFileError(f"{sheet}: ImageFrame {number} appears twice")
        row_of[number] = row
    frame_numbers = [number for number, _ in frames]
    without_pose = [n for n in frame_numbers if n not in row_of]
    without_frame = sorted(set(row_of) - set(frame_numbers))
    if without_pose or without_frame:
        raise FrameCountError(
            f"{sheet}: {count} pose rows for {len(frames)} frames; frames without a row: "
            f"{without_pose[:5]}, rows without a frame: {without_frame[:5]}"
        )
    return np.array([row_of[n] for n in frame_numbers])


class EndoSlamSequence(Sequence):
    """One EndoSLAM ex-vivo trajectory; see the module docstring for layout and conventions."""

    OPTIONS = (
        FPS,
        ReaderOption(
            name="pose_file",
            flag="--pose-file",
            help="the pose sheet, if not the one .xlsx in TRAJ/Poses/ or TRAJ/",
            metavar="XLSX",
        ),
        ReaderOption(
            name="sheet_unit",
            flag="--sheet-unit",
            help="unit of the sheet's translations (default m)",
            choices=tuple(UNIT_TO_METRES),
        ),
        INTRINSICS,
    )

    def __init__(
        self,
        path: str | Path,
        *,
        pose_file: str | Path | None = None,
        fps: float = DEFAULT_FPS,
        sheet_unit: str = "m",
        K: ArrayLike | None = None,
        camera_to_tool: ArrayLike | None = None,
    ) -> None:
        traj = require_dir(Path(path), "EndoSLAM trajectory folder")
        frames_dir = require_dir(traj / "Frames", "EndoSLAM Frames folder")
        frames = numbered_files(frames_dir, r"frame_(\d+)\.(?:jpg|jpeg|png)")
        if not frames:
            raise DatasetLayoutError(f"{frames_dir}: no frame_NNNNNN.jpg frames")
        if sheet_unit not in UNIT_TO_METRES:
            raise PoseFileError(f"{traj}: sheet_unit {sheet_unit!r} is not one of m, cm, mm")
        sheet = Path(pose_file) if pose_file is not None else _find_pose_sheet(traj)
        numbers, rows = _parse_sheet(sheet, UNIT_TO_METRES[sheet_unit])
        rows = rows[_match_rows(sheet, frames, numbers, len(rows))]
        poses = np.zeros((len(frames), 4, 4))
        poses[:, :3, :3] = quat_to_rot(rows[:, 3:])
        poses[:, :3, 3] = rows[:, :3]
        poses[:, 3, 3] = 1.0
        self._frame_paths = [p for _, p in frames]
        super().__init__(
            name=traj.name,
            stamps_ns=stamps_from_fps(len(frames), fps, str(traj)),
            poses=poses,
            valid=np.ones(len(frames), dtype=bool),
            K=check_K_option(K, str(traj)),
            native_unit="cm",
            source_format="endoslam",
            conversion=(
                f"EndoSLAM pose sheet {sheet.name} (translation {sheet_unit}, quaternion x y z w) "
                "-> tool-to-world metres; "
                f"stamps from {fps:g} fps"
            ),
            source_path=traj,
        )
        apply_camera_to_tool(self, camera_to_tool, str(traj))

    def _read_frame(self, index: int) -> np.ndarray:
        return read_rgb(self._frame_paths[index])
