"""Generic images + TUM reader, and open_sequence's format and option checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from data_fixtures import random_frames, random_poses, write_tum_folder

from remote_core.data import (
    FORMATS,
    DatasetError,
    DatasetLayoutError,
    FrameCountError,
    PoseFileError,
    TumFolderSequence,
    format_options,
    open_sequence,
)

STAMPS = np.array(
    [1_000_000_000, 1_040_000_000, 1_080_000_123]
    + [1_120_000_000 + 40_000_000 * i for i in range(9)]
)


@pytest.fixture
def folder(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    poses, frames = random_poses(12, seed=6), random_frames(12, 10, 6, seed=6)
    return write_tum_folder(tmp_path / "my_video", poses, frames, STAMPS), poses, frames


def test_images_sort_naturally_and_match_lines_by_order(folder) -> None:
    root, poses, frames = folder
    seq = open_sequence(root, "tum")
    assert (seq.name, len(seq), seq.native_unit, seq.K) == ("my_video", 12, "m", None)
    np.testing.assert_array_equal(seq.stamps_ns, STAMPS)
    np.testing.assert_allclose(seq.poses, poses, atol=1e-12)
    np.testing.assert_array_equal(seq.frame(2), frames[2])
    np.testing.assert_array_equal(seq.frame(10), frames[10])  # frame10 sorts after frame9


def test_images_directly_in_the_folder_and_cam_txt(folder) -> None:
    root, _, frames = folder
    for image in (root / "images").iterdir():
        image.rename(root / image.name)
    (root / "images").rmdir()
    (root / "cam.txt").write_text("50 0 5\n0 50 3\n0 0 1\n")
    seq = TumFolderSequence(root, native_unit="mm")
    np.testing.assert_array_equal(seq.frame(11), frames[11])
    np.testing.assert_array_equal(seq.K, [[50, 0, 5], [0, 50, 3], [0, 0, 1]])
    assert seq.native_unit == "mm"


def test_count_mismatch_and_missing_or_malformed_trajectory(folder) -> None:
    root, _, _ = folder
    (root / "images" / "frame11.png").unlink()
    with pytest.raises(FrameCountError, match=r"12 poses but 11 images"):
        TumFolderSequence(root)
    with pytest.raises(PoseFileError, match=r"other.txt: TUM trajectory file not found"):
        TumFolderSequence(root, trajectory=root / "other.txt")
    (root / "bad.txt").write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 nan 0 0 0 1\n")
    with pytest.raises(PoseFileError, match=r"bad.txt:2"):
        TumFolderSequence(root, trajectory=root / "bad.txt")


def test_folder_without_images_is_rejected(tmp_path: Path) -> None:
    (tmp_path / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetLayoutError, match=r"no image files"):
        TumFolderSequence(tmp_path)


def test_open_sequence_checks_format_options_and_path(folder, tmp_path: Path) -> None:
    root, _, _ = folder
    assert set(FORMATS) == {"simcol", "endoslam", "nepose", "tum"}
    assert format_options("nepose") == ("fps", "crop", "trajectory", "K", "camera_to_tool")
    with pytest.raises(DatasetError, match=r"unknown dataset format 'kitti'"):
        open_sequence(root, "kitti")
    with pytest.raises(DatasetError, match=r"format 'tum' takes no option\(s\) fps"):
        open_sequence(root, "tum", fps=30.0)
    with pytest.raises(DatasetLayoutError, match=r"nowhere: image folder does not exist"):
        open_sequence(tmp_path / "nowhere", "tum")
