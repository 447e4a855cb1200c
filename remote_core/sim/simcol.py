"""Write a simulated sequence in the SimCol3D folder layout (NOTES §4), atomically.

    DIR/Frames_<NAME>/FrameBuffer_XXXX.png   RGB, 8 bit
    DIR/Frames_<NAME>/Depth_XXXX.png         uint16, depth_cm = png / 256 / 255 * 20 (z-depth)
    DIR/SavedPosition_<NAME>.txt             "tx ty tz" per frame, centimetres
    DIR/SavedRotationQuaternion_<NAME>.txt   "qx qy qz qw" per frame
    DIR/cam.txt                              K, 3x3 row-major, pixels
    DIR/Flow_<NAME>/Flow_IIII_JJJJ.flo       (with a flow stride k) Middlebury flow, pixels,
                                             from frame IIII to JJJJ = IIII + k
    DIR/Flow_<NAME>/Mask_IIII_JJJJ.png       uint8, 255 where that flow is valid, 0 elsewhere

Poses in the files are SimCol's: Unity left-handed camera-to-world, position in cm,
``P_unity = TM @ T_cm @ TM`` with ``TM = diag(1, -1, 1, 1)`` and ``T_cm`` the right-handed
optical-frame pose with its translation in centimetres; ``remote_core.data.simcol`` reads it
back with the inverse, ``TM @ P_unity @ TM``.
Frame numbers are zero-padded to 4 digits from 0000.

A flow mask is 255 where the pixel is visible in both frames (see ``exact_flow``) and its depth
is below the largest SimCol-encodable depth (20.08 cm), so the mask marks exactly the pixels
whose flow follows from the written depth, poses and K.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections import deque
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from remote_core.geometry import rot_to_quat

from .config import SimConfig
from .simulation import Simulation

Array = NDArray[np.float64]

TM = np.diag([1.0, -1.0, 1.0, 1.0])
DEPTH_RANGE_CM = 20.0
_DEPTH_SCALE = 256.0 * 255.0 / DEPTH_RANGE_CM  # png units per centimetre
MAX_DEPTH_M = 65535.0 / _DEPTH_SCALE / 100.0
MAX_FRAMES = 10000  # four-digit frame numbers
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


class SimcolOutputError(OSError):
    """The output folder cannot be written as asked (exists, not a folder, bad name)."""


def encode_depth(depth_m: NDArray[np.floating]) -> NDArray[np.uint16]:
    """SimCol depth PNG values [H, W] uint16 for z-depth in metres (saturates at 20.08 cm;
    non-finite depth is written as the saturated value)."""
    png = np.asarray(depth_m, dtype=np.float64) * 100.0 * _DEPTH_SCALE
    return np.round(np.clip(np.nan_to_num(png, nan=65535.0), 0.0, 65535.0)).astype(np.uint16)


def pose_to_simcol(T: Array) -> tuple[Array, Array]:
    """SimCol position [..., 3] (cm) and quaternion [..., 4] (qx, qy, qz, qw) of right-handed
    optical-frame camera-to-world poses ``T`` [..., 4, 4] in metres."""
    T_cm = np.array(T, dtype=np.float64)
    T_cm[..., :3, 3] *= 100.0
    unity = TM @ T_cm @ TM
    wxyz = rot_to_quat(unity[..., :3, :3])
    return unity[..., :3, 3], np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def write_simcol(
    out_dir: str | os.PathLike[str],
    config: SimConfig,
    flow_stride: int | None = None,
    name: str = "S1",
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Simulate ``config`` and write it to ``out_dir`` in the SimCol3D layout; returns the path.

    ``flow_stride`` k adds the exact flow (and its mask) for every pair (i, i + k). The folder
    is written to a temporary sibling and renamed into place at the end, so ``out_dir`` is
    never left half-written. An existing non-empty ``out_dir`` is refused unless ``force``.
    ``progress`` shows a tqdm bar on stderr.
    """
    out = Path(out_dir)
    if not _NAME.match(name):
        raise SimcolOutputError(f"sequence name {name!r}: use letters, digits, '_' or '-'")
    if config.frames > MAX_FRAMES:
        raise SimcolOutputError(
            f"{out}: {config.frames} frames do not fit SimCol's 4-digit numbering "
            f"(at most {MAX_FRAMES})"
        )
    if flow_stride is not None and not 1 <= flow_stride < config.frames:
        raise SimcolOutputError(
            f"flow stride {flow_stride}: expected 1 <= k < frames ({config.frames})"
        )
    _check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        _write_sequence(staging, config, flow_stride, name, progress)
        _move_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out


def _check_target(out: Path, force: bool) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise SimcolOutputError(f"{out}: exists and is not a folder")
    if any(out.iterdir()) and not force:
        raise SimcolOutputError(f"{out}: folder exists and is not empty (use force to replace)")


def _move_into_place(staging: Path, out: Path) -> None:
    """Rename ``staging`` to ``out``, replacing an existing ``out`` folder."""
    if not out.exists():
        staging.rename(out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
    old.rmdir()
    out.rename(old)
    staging.rename(out)
    shutil.rmtree(old, ignore_errors=True)


def _write_sequence(
    folder: Path, config: SimConfig, flow_stride: int | None, name: str, progress: bool
) -> None:
    sim = Simulation(config)
    frames_dir = folder / f"Frames_{name}"
    frames_dir.mkdir()
    flow_dir = folder / f"Flow_{name}"
    if flow_stride is not None:
        flow_dir.mkdir()
    np.savetxt(folder / "cam.txt", sim.K, fmt="%.10g")
    position, quat = pose_to_simcol(sim.poses)
    np.savetxt(folder / f"SavedPosition_{name}.txt", position, fmt="%.10f")
    np.savetxt(folder / f"SavedRotationQuaternion_{name}.txt", quat, fmt="%.12f")
    depths: deque[NDArray[np.float32]] = deque(maxlen=(flow_stride or 0) + 1)
    for frame in tqdm(
        sim, total=len(sim), desc=f"simulate {name}", unit="frame", disable=not progress
    ):
        i = frame.index
        _imwrite(frames_dir / f"FrameBuffer_{i:04d}.png", frame.rgb[..., ::-1])
        _imwrite(frames_dir / f"Depth_{i:04d}.png", encode_depth(frame.depth_m))
        depths.append(frame.depth_m)
        if flow_stride is not None and i >= flow_stride:
            source = i - flow_stride
            flow, valid = sim.flow_between(depths[0], depths[-1], source, i)
            valid &= depths[0] < MAX_DEPTH_M
            stem = f"{source:04d}_{i:04d}"
            if not cv2.writeOpticalFlow(str(flow_dir / f"Flow_{stem}.flo"), flow):
                raise OSError(f"{flow_dir / f'Flow_{stem}.flo'}: could not write the flow file")
            _imwrite(flow_dir / f"Mask_{stem}.png", valid.astype(np.uint8) * 255)


def _imwrite(path: Path, image: NDArray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write the image")
