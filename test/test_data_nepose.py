"""NEPose reader: raw NDI traj.xlsx (status, w x y z, mm), crop of the circular view."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_fixtures import random_frames, random_poses, write_nepose
from openpyxl import load_workbook

from remote_core.data import (
    DatasetError,
    FrameCountError,
    FrameReadError,
    NePoseSequence,
    PoseFileError,
    open_sequence,
)

WIDTH, HEIGHT = 48, 27  # 16:9 like the 1920x1080 originals; centred square x in [10, 37)


@pytest.fixture
def nepose(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    poses = random_poses(5, seed=3)
    valid = np.array([True, True, False, True, False])
    poses[~valid] = np.nan
    write_nepose(tmp_path / "seq07", poses, valid, random_frames(5, WIDTH, HEIGHT, seed=3))
    return tmp_path / "seq07", poses, valid


def _full(seq_dir: Path, index: int) -> np.ndarray:
    return cv2.imread(str(seq_dir / "Frames" / f"{index:04d}.jpg"), cv2.IMREAD_COLOR_RGB)


def test_valid_rows_give_metre_poses_and_others_are_invalid(nepose) -> None:
    seq_dir, poses, valid = nepose
    seq = open_sequence(seq_dir, "nepose")
    assert (seq.name, len(seq), seq.native_unit) == ("seq07", 5, "mm")
    np.testing.assert_array_equal(seq.valid, valid)
    np.testing.assert_allclose(seq.poses[valid], poses[valid], atol=1e-12)
    assert np.isnan(seq.poses[~valid]).all()
    np.testing.assert_array_equal(seq.stamps_ns[:3], [0, 33333333, 66666667])


def test_default_crop_is_the_centred_square(nepose) -> None:
    seq_dir, _, _ = nepose
    seq = NePoseSequence(seq_dir)
    frame = seq.frame(1)
    assert frame.shape == (27, 27, 3) and frame.flags.c_contiguous
    np.testing.assert_array_equal(frame, _full(seq_dir, 1)[:, 10:37])


def test_the_default_crop_of_a_1920x1080_frame_is_x_420_to_1500(tmp_path: Path) -> None:
    poses = random_poses(1)
    frame = np.zeros((1, 1080, 1920, 3), np.uint8)
    frame[0, :, 420:1500] = 200
    seq = NePoseSequence(write_nepose(tmp_path / "s", poses, np.array([True]), frame))
    cropped = seq.frame(0)
    assert cropped.shape == (1080, 1080, 3)
    assert cropped[:, [0, -1]].min() > 150


def test_explicit_crop_no_crop_and_intrinsics_shift(nepose) -> None:
    seq_dir, _, _ = nepose
    K = np.array([[30.0, 0, 24], [0, 30.0, 13.5], [0, 0, 1]])
    seq = NePoseSequence(seq_dir, crop=(5, 2, 20), K=K, fps=60.0)
    np.testing.assert_array_equal(seq.frame(0), _full(seq_dir, 0)[2:22, 5:25])
    np.testing.assert_array_equal(seq.K, [[30.0, 0, 19], [0, 30.0, 11.5], [0, 0, 1]])
    assert seq.stamps_ns[1] == 16666667
    full = NePoseSequence(seq_dir, crop=None, K=K)
    np.testing.assert_array_equal(full.frame(0), _full(seq_dir, 0))
    np.testing.assert_array_equal(full.K, K)


@pytest.mark.parametrize("crop", [(40, 0, 20), (0, 0, 0), "left", (1, 2)])
def test_crops_that_do_not_fit_are_rejected(nepose, crop) -> None:
    seq_dir, _, _ = nepose
    with pytest.raises(DatasetError, match=r"crop"):
        NePoseSequence(seq_dir, crop=crop)


def test_rows_without_a_frame_are_ignored_with_one_warning(nepose, caplog) -> None:
    seq_dir, _, valid = nepose
    (seq_dir / "Frames" / "0004.jpg").unlink()
    with caplog.at_level(logging.WARNING, logger="remote_core.data.nepose"):
        seq = NePoseSequence(seq_dir)
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and "5 rows but 4 frames" in warnings[0]
    assert len(seq) == 4
    np.testing.assert_array_equal(seq.valid, valid[:4])


def test_the_authors_layout_pairs_rows_with_frames_by_number(tmp_path: Path) -> None:
    """As published: more rows than frames, frames 0000-0004 plus a stray 0011."""
    poses = random_poses(14, seed=5)
    valid = np.ones(14, dtype=bool)
    valid[2] = False
    poses[2] = np.nan
    numbers = [0, 1, 2, 3, 4, 11]
    frames = random_frames(len(numbers), WIDTH, HEIGHT, seed=5)
    seq = NePoseSequence(write_nepose(tmp_path / "s", poses, valid, frames, numbers), fps=10.0)
    assert len(seq) == 6
    np.testing.assert_array_equal(seq.valid, valid[numbers])
    np.testing.assert_allclose(seq.poses[5], poses[11], atol=1e-12)
    np.testing.assert_allclose(seq.poses[3], poses[3], atol=1e-12)
    np.testing.assert_array_equal(seq.stamps_ns, [n * 100_000_000 for n in numbers])
    np.testing.assert_array_equal(seq.frame(5), _full(tmp_path / "s", 11)[:, 10:37])


def test_a_frame_without_a_row_is_an_error_naming_the_file(nepose) -> None:
    seq_dir, _, _ = nepose
    cv2.imwrite(str(seq_dir / "Frames" / "0009.jpg"), np.zeros((HEIGHT, WIDTH, 3), np.uint8))
    with pytest.raises(FrameCountError, match=r"0009.jpg: frame 9 has no row in .*traj.xlsx"):
        NePoseSequence(seq_dir)


def test_an_unused_row_may_hold_garbage(nepose) -> None:
    seq_dir, _, valid = nepose
    (seq_dir / "Frames" / "0004.jpg").unlink()
    path = seq_dir / "traj.xlsx"
    workbook = load_workbook(path)
    workbook.active.cell(row=5, column=5, value="OK")
    workbook.active.cell(row=5, column=6, value="garbage")
    workbook.save(path)
    np.testing.assert_array_equal(NePoseSequence(seq_dir).valid, valid[:4])


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        (10, "garbage", "row 2, column J \\(index 9\\): expected a number"),
        (6, "inf", "row 2, column F \\(index 5\\): non-finite"),
        (6, 0.0, "row 2: quaternion norm"),
    ],
)
def test_bad_numbers_in_ok_rows_are_errors(nepose, column, value, message) -> None:
    seq_dir, _, _ = nepose
    path = seq_dir / "traj.xlsx"
    workbook = load_workbook(path)
    sheet = workbook.active
    if column == 6 and value == 0.0:
        for c in range(6, 10):
            sheet.cell(row=2, column=c, value=0.0)
    else:
        sheet.cell(row=2, column=column, value=value)
    workbook.save(path)
    with pytest.raises(PoseFileError, match=message):
        NePoseSequence(seq_dir)


def test_garbage_in_rows_that_are_not_ok_is_ignored(nepose) -> None:
    seq_dir, _, valid = nepose
    path = seq_dir / "traj.xlsx"
    workbook = load_workbook(path)
    workbook.active.cell(row=3, column=6, value="###")
    workbook.active.cell(row=3, column=5, value="Missing")
    workbook.save(path)
    np.testing.assert_array_equal(NePoseSequence(seq_dir).valid, valid)


def test_missing_trajectory_and_frames_are_named(nepose, tmp_path: Path) -> None:
    seq_dir, _, _ = nepose
    (seq_dir / "traj.xlsx").rename(seq_dir / "moved.xlsx")
    with pytest.raises(PoseFileError, match=r"traj.xlsx: pose sheet not found"):
        NePoseSequence(seq_dir)
    assert len(NePoseSequence(seq_dir, trajectory=seq_dir / "moved.xlsx")) == 5
    cv2.imwrite(str(seq_dir / "Frames" / "0003.jpg"), np.zeros((10, 10, 3), np.uint8))
    seq = NePoseSequence(seq_dir, trajectory=seq_dir / "moved.xlsx")
    with pytest.raises(FrameReadError, match=r"0003.jpg: frame is 10x10"):
        seq.frame(3)


def test_camera_to_tool_makes_the_marker_poses_the_cameras(nepose) -> None:
    """NEPose rows are the marker's pose: with X = T_marker_cam the poses become the camera's
    (T_world_cam = T_world_marker @ X, after mm -> m) and the labels stay recoverable."""
    from remote_core.data.tool_frame import label_poses

    seq_dir, poses, valid = nepose
    X = np.eye(4)
    X[:3, :3] = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    X[:3, 3] = [0.15, -0.02, 0.01]
    seq = open_sequence(seq_dir, "nepose", camera_to_tool=X)
    np.testing.assert_allclose(seq.poses[valid], poses[valid] @ X, atol=1e-12)
    assert np.isnan(seq.poses[~valid]).all()
    np.testing.assert_allclose(label_poses(seq)[valid], poses[valid], atol=1e-12)
    np.testing.assert_array_equal(seq.camera_to_tool, X)
    assert "camera_to_tool" in seq.conversion
    assert open_sequence(seq_dir, "nepose").camera_to_tool is None
    with pytest.raises(DatasetError, match=r"seq07: camera_to_tool is not a rigid"):
        open_sequence(seq_dir, "nepose", camera_to_tool=np.diag([1.0, 1.0, 2.0, 1.0]))
