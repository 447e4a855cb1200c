"""SimCol3D reader: the Unity -> optical conversion, layout handling, depth and bad input."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_fixtures import random_frames, random_poses, write_simcol

from remote_core.data import (
    DatasetLayoutError,
    FrameCountError,
    FrameReadError,
    PoseFileError,
    SimColSequence,
    open_sequence,
)
from remote_core.data.errors import DatasetError
from remote_core.sim import SimConfig, simulate
from remote_core.sim.simcol import MAX_DEPTH_M
from remote_core.sim.simcol import write_simcol as simulate_simcol

K = np.array([[12.0, 0.0, 8.0], [0.0, 12.0, 6.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def simcol(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    poses, frames = random_poses(5, seed=1), random_frames(5, 16, 12, seed=1)
    depth = np.arange(5 * 12 * 16, dtype=np.uint16).reshape(5, 12, 16) * 13
    write_simcol(tmp_path / "SyntheticColon_X", "S1", poses, frames, K=K, depth_png=depth)
    return tmp_path / "SyntheticColon_X", poses, frames


def _write_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n")


def test_unity_pose_converts_to_right_handed_optical_metres(tmp_path: Path) -> None:
    """Position (1, 2, 3) cm and a Unity rotation of +30 deg about z (left-handed) become
    (0.01, -0.02, 0.03) m and a rotation of -30 deg about z in the right-handed frame."""
    root = tmp_path / "root"
    (root / "Frames_A").mkdir(parents=True)
    cv2.imwrite(str(root / "Frames_A" / "FrameBuffer_0000.png"), np.zeros((4, 4, 3), np.uint8))
    half = math.radians(30) / 2
    _write_lines(root / "SavedPosition_A.txt", ["1.0 2.0 3.0"])
    _write_lines(root / "SavedRotationQuaternion_A.txt", [f"0 0 {math.sin(half)} {math.cos(half)}"])
    seq = SimColSequence(root)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    expected = np.array(
        [[c, s, 0, 0.01], [-s, c, 0, -0.02], [0, 0, 1, 0.03], [0, 0, 0, 1]], dtype=np.float64
    )
    np.testing.assert_allclose(seq.poses[0], expected, atol=1e-15)
    assert seq.K is None and seq.depth(0) is None


def test_sequence_reads_back_generated_poses_frames_and_intrinsics(simcol) -> None:
    root, poses, frames = simcol
    seq = open_sequence(root, "simcol")
    assert (seq.name, len(seq), seq.native_unit, seq.source_format) == ("S1", 5, "cm", "simcol")
    np.testing.assert_allclose(seq.poses, poses, atol=1e-12)
    assert seq.valid.all()
    np.testing.assert_array_equal(seq.K, K)
    for i in range(5):
        np.testing.assert_array_equal(seq.frame(i), frames[i])
    np.testing.assert_array_equal(seq.frame(-1), frames[-1])
    np.testing.assert_array_equal(seq.stamps_ns, [0, 33333333, 66666667, 100000000, 133333333])
    assert "cm" in seq.conversion and seq.source_path == root / "Frames_S1"


def test_depth_is_decoded_to_metres(simcol) -> None:
    root, _, _ = simcol
    seq = SimColSequence(root / "Frames_S1")
    depth = seq.depth(2)
    png = cv2.imread(str(root / "Frames_S1" / "Depth_0002.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.float32 and depth.shape == (12, 16)
    np.testing.assert_allclose(depth, png / 256 / 255 * 20 / 100, rtol=1e-6)
    assert math.isclose(float(seq.depth(0)[0, 1]), 13 / 256 / 255 * 0.2, rel_tol=1e-6)


def test_options_fps_sequence_choice_and_K_override(simcol) -> None:
    root, poses, _ = simcol
    write_simcol(root.parent / "two", "S1", poses, random_frames(5, 16, 12))
    write_simcol(root.parent / "two", "B2", poses[:3], random_frames(3, 16, 12))
    with pytest.raises(DatasetLayoutError, match=r"several sequences .*B2, Frames_S1"):
        SimColSequence(root.parent / "two")
    seq = SimColSequence(root.parent / "two", sequence="B2", fps=10.0, K=2 * K)
    assert seq.name == "B2" and len(seq) == 3
    np.testing.assert_array_equal(seq.stamps_ns, [0, 100_000_000, 200_000_000])
    np.testing.assert_array_equal(seq.K, 2 * K)
    assert SimColSequence(root.parent / "two", sequence="Frames_S1").name == "S1"


def test_frames_are_lazy_and_a_corrupt_frame_is_named(simcol) -> None:
    root, _, _ = simcol
    (root / "Frames_S1" / "FrameBuffer_0003.png").write_bytes(b"not a png")
    seq = SimColSequence(root)
    seq.frame(2)
    with pytest.raises(FrameReadError, match=r"FrameBuffer_0003.png: cannot be decoded"):
        seq.frame(3)
    with pytest.raises(IndexError, match=r"out of range for 5 frames"):
        seq.frame(5)


def test_missing_pose_file_is_named(simcol) -> None:
    root, _, _ = simcol
    (root / "SavedRotationQuaternion_S1.txt").unlink()
    with pytest.raises(PoseFileError, match=r"SavedRotationQuaternion_S1.txt: pose file not found"):
        SimColSequence(root)


def test_frame_and_pose_counts_must_agree(simcol) -> None:
    root, _, _ = simcol
    (root / "Frames_S1" / "FrameBuffer_0004.png").unlink()
    with pytest.raises(FrameCountError, match=r"4 frames, but SavedPosition_S1.txt has 5 lines"):
        SimColSequence(root)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1.0 nan 3.0", "SavedPosition_S1.txt:3: non-finite"),
        ("1.0 inf 3.0", "SavedPosition_S1.txt:3: non-finite"),
        ("1.0 x 3.0", "SavedPosition_S1.txt:3: not a number"),
        ("1.0 3.0", "SavedPosition_S1.txt:3: expected 3 numbers, got 2"),
    ],
)
def test_malformed_position_lines_are_named(simcol, line: str, message: str) -> None:
    root, _, _ = simcol
    path = root / "SavedPosition_S1.txt"
    lines = path.read_text().splitlines()
    lines[2] = line
    _write_lines(path, lines)
    with pytest.raises(PoseFileError, match=message):
        SimColSequence(root)


def test_non_unit_quaternion_is_rejected(simcol) -> None:
    root, _, _ = simcol
    path = root / "SavedRotationQuaternion_S1.txt"
    lines = path.read_text().splitlines()
    lines[1] = "0 0 0 0.5"
    _write_lines(path, lines)
    with pytest.raises(PoseFileError, match=r"pose line 2 has norm 0.5"):
        SimColSequence(root)


def test_unknown_layouts_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(DatasetLayoutError, match=r"does not exist"):
        SimColSequence(tmp_path / "missing")
    with pytest.raises(DatasetLayoutError, match=r"not a SimCol3D layout"):
        SimColSequence(tmp_path)
    (tmp_path / "Frames_E").mkdir()
    with pytest.raises(DatasetLayoutError, match=r"no FrameBuffer_XXXX.png"):
        SimColSequence(tmp_path)
    with pytest.raises(DatasetLayoutError, match=r"Frames_Q.*does not exist"):
        SimColSequence(tmp_path, sequence="Q")


def test_malformed_cam_txt_and_bad_fps_are_named(simcol) -> None:
    root, _, _ = simcol
    with pytest.raises(DatasetError, match=r"frame rate 0.0 must be a positive number"):
        SimColSequence(root, fps=0.0)
    (root / "cam.txt").write_text("1 2 3\n")
    with pytest.raises(DatasetError, match=r"cam.txt: expected 9 finite numbers"):
        SimColSequence(root)


def test_simulator_output_reads_back_as_the_simulated_poses(tmp_path: Path) -> None:
    """The simulator writes SimCol files from its right-handed metre poses; the reader must
    return those poses (the two sides of the SimCol convention agree), frames and depth."""
    config = SimConfig(size=(24, 16), frames=3, seed=5)
    simulated = list(simulate(config))
    seq = SimColSequence(simulate_simcol(tmp_path / "sim", config, name="S9", progress=False))
    assert seq.name == "S9" and len(seq) == 3
    np.testing.assert_allclose(seq.poses, [f.pose for f in simulated], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(seq.stamps_ns, [f.stamp_ns for f in simulated])
    np.testing.assert_allclose(seq.K, config.intrinsics(), rtol=1e-9)
    for i, frame in enumerate(simulated):
        np.testing.assert_array_equal(seq.frame(i), frame.rgb)
        near = frame.depth_m < MAX_DEPTH_M
        np.testing.assert_allclose(seq.depth(i)[near], frame.depth_m[near], atol=2e-5)
