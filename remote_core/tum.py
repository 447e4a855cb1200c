"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

Timestamps are seconds (decimal text, converted exactly to integer nanoseconds), positions
metres, quaternions in the file's x, y, z, w order. Lines that are blank or start with ``#`` are
skipped; fields are separated by whitespace (commas are accepted too). Poses are returned and
taken as 4x4 float64 camera-to-world matrices (DESIGN.md).
"""

from __future__ import annotations

import math
import os
import tempfile
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import quat_to_rot, rot_to_quat

# A quaternion whose norm is further than this from 1 is rejected rather than normalised.
QUAT_NORM_TOLERANCE = 1e-2
_NS_PER_S = 10**9


class TumFormatError(ValueError):
    """A TUM file is malformed; the message names the file and, where known, the line."""


def _parse_stamp_ns(text: str) -> int:
    """Decimal seconds text -> integer nanoseconds, rounded half-even; ValueError if not finite."""
    try:
        seconds = Decimal(text)
    except InvalidOperation as exc:
        raise ValueError(f"timestamp {text!r} is not a number") from exc
    if not seconds.is_finite():
        raise ValueError(f"timestamp {text!r} is not finite")
    return int((seconds * _NS_PER_S).to_integral_value(rounding=ROUND_HALF_EVEN))


def _format_stamp(ns: int) -> str:
    """Integer nanoseconds -> exact decimal seconds text."""
    sign = "-" if ns < 0 else ""
    whole, frac = divmod(abs(ns), _NS_PER_S)
    return f"{sign}{whole}.{frac:09d}"


def read_tum(path: str | os.PathLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Read a TUM trajectory.

    Returns ``(stamps_ns int64 [N], poses float64 [N, 4, 4])``. Quaternions are normalised.
    Raises TumFormatError (naming file and line) for a line without 8 numbers, a non-finite
    value, a quaternion whose norm is not within QUAT_NORM_TOLERANCE of 1, timestamps that do
    not strictly increase, or a file with no pose line; OSError if the file cannot be read.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise TumFormatError(f"{path}: not a text file ({exc.reason})") from exc
    stamps: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.replace(",", " ").split()
        where = f"{path}:{lineno}"
        if len(fields) != 8:
            raise TumFormatError(
                f"{where}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(fields)}"
            )
        try:
            stamp = _parse_stamp_ns(fields[0])
            values = [float(f) for f in fields[1:]]
        except ValueError as exc:
            raise TumFormatError(f"{where}: {exc}") from exc
        if not all(math.isfinite(v) for v in values):
            raise TumFormatError(f"{where}: non-finite value in {stripped!r}")
        norm = math.sqrt(sum(v * v for v in values[3:]))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise TumFormatError(f"{where}: quaternion norm {norm:.6g} is not 1")
        if stamps and stamp <= stamps[-1]:
            raise TumFormatError(
                f"{where}: timestamp {fields[0]} does not increase (previous line has "
                f"{_format_stamp(stamps[-1])})"
            )
        stamps.append(stamp)
        rows.append(values)
    if not rows:
        raise TumFormatError(f"{path}: no pose lines")
    data = np.asarray(rows, dtype=np.float64)
    poses = np.zeros((len(rows), 4, 4))
    poses[:, :3, :3] = quat_to_rot(data[:, [6, 3, 4, 5]])
    poses[:, :3, 3] = data[:, :3]
    poses[:, 3, 3] = 1.0
    return np.asarray(stamps, dtype=np.int64), poses


def write_tum(path: str | os.PathLike, stamps_ns: ArrayLike, poses: ArrayLike) -> None:
    """Write a TUM trajectory atomically (a temporary file beside ``path``, then a rename).

    ``stamps_ns`` int [N] nanoseconds, ``poses`` [N, 4, 4] camera-to-world, metres. Values are
    written with round-trip precision, so ``read_tum`` returns the same stamps and poses (up to
    rotation re-orthonormalisation through the quaternion). Raises ValueError for mismatched
    shapes or non-finite poses.
    """
    path = Path(path)
    stamps = np.asarray(stamps_ns)
    poses = np.asarray(poses, dtype=np.float64)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise ValueError(
            f"{path}: stamps_ns must be a 1-D integer array, got {stamps.dtype} {stamps.shape}"
        )
    if poses.shape != (stamps.shape[0], 4, 4):
        raise ValueError(
            f"{path}: poses must have shape ({stamps.shape[0]}, 4, 4), got {poses.shape}"
        )
    if not np.all(np.isfinite(poses)):
        raise ValueError(f"{path}: poses contain non-finite values")
    if np.any(np.diff(stamps) <= 0):
        raise ValueError(f"{path}: stamps_ns must strictly increase")
    quats = rot_to_quat(poses[:, :3, :3])
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for stamp, T, (qw, qx, qy, qz) in zip(stamps.tolist(), poses, quats, strict=True):
        numbers = (*T[:3, 3], qx, qy, qz, qw)
        lines.append(" ".join([_format_stamp(int(stamp)), *(repr(float(x)) for x in numbers)]))
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write("\n".join(lines) + "\n")
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
