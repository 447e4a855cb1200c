"""Generic reader: a folder of images plus a TUM trajectory (your own video + tracker poses).

Layout::

    DIR/images/*.png|jpg|...   frames (or the image files directly in DIR when there is no images/)
    DIR/groundtruth.txt        TUM trajectory "timestamp tx ty tz qx qy qz qw" (or trajectory=)
    DIR/cam.txt                optional, 9 numbers: row-major 3x3 K in pixels (or K=)

Images are sorted by name with numbers compared numerically ("f2" before "f10") and matched to
the trajectory's lines by order: image i gets line i's stamp and pose, and the counts must agree.
(Matching by order keeps one rule for every source; resample the trajectory to the frames first
if your tracker runs at another rate.) Poses are taken as camera-to-world in metres in the
camera optical frame, as DESIGN.md uses; nothing is converted, unless ``camera_to_tool`` (X =
T_tool_cam, 4x4, metres) says the trajectory is a tool's (a tracker marker, a robot flange): then
T_world_cam = T_world_tool @ X (remote_core.data.tool_frame). The file is read with
``remote_core.tum.read_tum``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from remote_core.data.errors import DatasetLayoutError, FrameCountError, PoseFileError
from remote_core.data.files import (
    IMAGE_SUFFIXES,
    check_K_option,
    natural_key,
    read_camera_matrix,
    read_rgb,
    require_dir,
)
from remote_core.data.options import INTRINSICS, ReaderOption
from remote_core.data.sequence import NATIVE_UNITS, Sequence
from remote_core.data.tool_frame import apply_camera_to_tool
from remote_core.tum import TumFormatError, read_tum

DEFAULT_TRAJECTORY = "groundtruth.txt"


class TumFolderSequence(Sequence):
    """Images in a folder matched by order to a TUM trajectory; see the module docstring.

    ``native_unit`` only sets the unit reports use (the file is metres either way); it is a
    library option, not offered on the command line.
    """

    OPTIONS = (
        ReaderOption(
            name="trajectory",
            flag="--trajectory",
            help="the TUM trajectory file, if not DIR/groundtruth.txt",
            metavar="FILE",
        ),
        INTRINSICS,
    )

    def __init__(
        self,
        path: str | Path,
        *,
        trajectory: str | Path | None = None,
        K: ArrayLike | None = None,
        native_unit: str = "m",
        camera_to_tool: ArrayLike | None = None,
    ) -> None:
        root = require_dir(Path(path), "image folder")
        image_dir = root / "images" if (root / "images").is_dir() else root
        images = sorted(
            (p for p in image_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
            key=lambda p: natural_key(p.name),
        )
        if not images:
            raise DatasetLayoutError(f"{image_dir}: no image files ({', '.join(IMAGE_SUFFIXES)})")
        traj = Path(trajectory) if trajectory is not None else root / DEFAULT_TRAJECTORY
        if not traj.is_file():
            raise PoseFileError(f"{traj}: TUM trajectory file not found")
        try:
            stamps, poses = read_tum(traj)
        except TumFormatError as exc:
            raise PoseFileError(str(exc)) from exc
        except OSError as exc:
            raise PoseFileError(f"{traj}: cannot read the trajectory ({exc})") from exc
        if len(stamps) != len(images):
            raise FrameCountError(
                f"{traj}: {len(stamps)} poses but {len(images)} images in {image_dir} "
                "(matched by order)"
            )
        if native_unit not in NATIVE_UNITS:
            raise DatasetLayoutError(f"{root}: native_unit must be one of {NATIVE_UNITS}")
        intrinsics = check_K_option(K, str(root))
        if intrinsics is None and (root / "cam.txt").is_file():
            intrinsics = read_camera_matrix(root / "cam.txt")
        self._frame_paths = images
        super().__init__(
            name=root.name,
            stamps_ns=stamps,
            poses=poses,
            valid=np.ones(len(images), dtype=bool),
            K=intrinsics,
            native_unit=native_unit,
            source_format="tum",
            conversion=(
                f"TUM trajectory {traj.name} (seconds, metres, quaternion x y z w) matched to "
                "sorted images by order; poses used as camera-to-world optical frame as they stand"
            ),
            source_path=root,
        )
        apply_camera_to_tool(self, camera_to_tool, str(root))

    def _read_frame(self, index: int) -> np.ndarray:
        return read_rgb(self._frame_paths[index])
