"""File helpers shared by the readers: image listing and decoding, stamps, camera matrices."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np

from remote_core.data.errors import DatasetError, DatasetLayoutError, FrameReadError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
NS_PER_S = 1_000_000_000


def require_dir(path: Path, what: str) -> Path:
    """``path`` if it is a directory, else DatasetLayoutError naming it as ``what``."""
    if not path.is_dir():
        state = "is not a directory" if path.exists() else "does not exist"
        raise DatasetLayoutError(f"{path}: {what} {state}")
    return path


def numbered_files(folder: Path, pattern: str) -> list[tuple[int, Path]]:
    """Files in ``folder`` whose whole name matches ``pattern`` (one group: the frame number),
    sorted by that number. Raises DatasetLayoutError for two files with the same number."""
    regex = re.compile(pattern, re.IGNORECASE)
    found: dict[int, Path] = {}
    for entry in folder.iterdir():
        match = regex.fullmatch(entry.name)
        if match is None or not entry.is_file():
            continue
        number = int(match.group(1))
        if number in found:
            raise DatasetLayoutError(
                f"{folder}: {found[number].name} and {entry.name} have the same frame number"
            )
        found[number] = entry
    return sorted(found.items())


def natural_key(name: str) -> tuple:
    """Sort key that orders embedded numbers numerically ("f2" before "f10")."""
    return tuple(int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name))


def read_rgb(path: Path) -> np.ndarray:
    """Decode an image file to a C-contiguous HxWx3 uint8 RGB array (FrameReadError if not)."""
    rgb = cv2.imread(str(path), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        if not path.exists():
            state = "does not exist"
        elif path.stat().st_size == 0:
            state = "is empty (0 bytes)"
        else:
            state = "cannot be decoded as an image"
        raise FrameReadError(f"{path}: {state}")
    return rgb


def first_readable_frame(paths: list[Path]) -> np.ndarray:
    """The first of ``paths`` that decodes (see ``read_rgb``), so that an empty or corrupt frame
    at the start does not stop a reader sizing its sequence; FrameReadError naming the first
    file if none decodes."""
    for path in paths:
        try:
            return read_rgb(path)
        except FrameReadError:
            continue
    raise FrameReadError(f"{paths[0]}: none of the {len(paths)} frames from it on decodes")


def stamps_from_fps(count: int, fps: float, where: str) -> np.ndarray:
    """Stamps of ``count`` frames at ``fps`` frames/s from 0: round(i * 1e9 / fps) ns."""
    return stamps_from_frame_numbers(np.arange(count), fps, where)


def stamps_from_frame_numbers(numbers: np.ndarray, fps: float, where: str) -> np.ndarray:
    """Stamp of frame number n at ``fps`` frames/s: round(n * 1e9 / fps) ns, int64; a gap in
    the numbers is a gap in time."""
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise DatasetError(f"{where}: frame rate {fps!r} must be a positive number (frames/s)")
    period_ns = NS_PER_S / float(fps)
    return np.round(np.asarray(numbers, dtype=np.float64) * period_ns).astype(np.int64)


def read_camera_matrix(path: Path) -> np.ndarray:
    """A cam.txt-style file: 9 numbers (whitespace or comma separated), row-major 3x3 K."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read the camera matrix ({exc})") from exc
    fields = text.replace(",", " ").split()
    try:
        values = [float(field) for field in fields]
    except ValueError as exc:
        raise DatasetError(f"{path}: camera matrix has a non-number ({exc})") from exc
    if len(values) != 9 or not all(math.isfinite(v) for v in values):
        raise DatasetError(f"{path}: expected 9 finite numbers (row-major 3x3 K), got {fields}")
    return np.array(values, dtype=np.float64).reshape(3, 3)


def check_K_option(K: object, where: str) -> np.ndarray | None:
    """Validate a user-supplied K (3x3, finite) or None."""
    if K is None:
        return None
    matrix = np.asarray(K, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise DatasetError(f"{where}: option K must be a finite 3x3 matrix, got {matrix.shape}")
    return matrix
