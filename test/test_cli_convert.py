"""`remote convert` end to end, through a subprocess like a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from data_fixtures import random_frames, random_poses, write_nepose, write_simcol

from msg_bridge.bag import COMPRESSED_IMAGE_TOPIC, read_sequence
from remote_core.data import FrameReadError, open_sequence
from remote_ros.testing.ros_util import run_executable


def remote(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_executable("remote", "convert", *args, threads=None)


@pytest.fixture
def simcol(tmp_path: Path) -> Path:
    return write_simcol(tmp_path / "sc", "S1", random_poses(6), random_frames(6, 16, 12))


def test_convert_writes_a_bag_and_refuses_to_overwrite(tmp_path: Path, simcol: Path) -> None:
    out = tmp_path / "s1_bag"
    result = remote("--format", "simcol", simcol, out, "--fps", "25")
    assert result.returncode == 0, result.stderr
    assert f"wrote {out}: 6 frames, 6 poses" in result.stdout and "frames/s" in result.stdout
    assert "frame/s" in result.stderr  # the tqdm bar
    bag, seq = read_sequence(out), open_sequence(simcol, "simcol", fps=25.0)
    np.testing.assert_array_equal(bag.stamps_ns, seq.stamps_ns)
    np.testing.assert_allclose(bag.poses, seq.poses, atol=1e-9)
    np.testing.assert_array_equal(bag.frame(5), seq.frame(5))
    before = (out / "s1_bag.mcap").read_bytes()

    again = remote("--format", "simcol", simcol, out, "--quiet")
    assert again.returncode == 2
    assert again.stderr.strip() == (
        f"remote convert: error: {out}: already exists; use --force (force=True) to replace it"
    )
    assert (out / "s1_bag.mcap").read_bytes() == before

    forced = remote(
        "--format", "simcol", simcol, out, "--force", "--compressed", "--zstd", "--quiet"
    )
    assert forced.returncode == 0, forced.stderr
    assert read_sequence(out).image_topic == COMPRESSED_IMAGE_TOPIC
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s1_bag", "sc"]


def test_bad_input_is_one_line_and_leaves_nothing(tmp_path: Path, simcol: Path) -> None:
    (simcol / "Frames_S1" / "FrameBuffer_0005.png").unlink()
    result = remote("--format", "simcol", simcol, tmp_path / "out", "--quiet")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "5 frames, but SavedPosition_S1.txt has 6 lines" in result.stderr
    (simcol / "Frames_S1" / "FrameBuffer_0002.png").write_bytes(b"garbage")
    (simcol / "SavedPosition_S1.txt").write_text(
        "\n".join((simcol / "SavedPosition_S1.txt").read_text().splitlines()[:5]) + "\n"
    )
    (simcol / "SavedRotationQuaternion_S1.txt").write_text(
        "\n".join((simcol / "SavedRotationQuaternion_S1.txt").read_text().splitlines()[:5]) + "\n"
    )
    result = remote("--format", "simcol", simcol, tmp_path / "out", "--quiet", "--strict")
    assert result.returncode == 2 and "FrameBuffer_0002.png: cannot be decoded" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc"]


def test_options_that_do_not_apply_are_refused(tmp_path: Path, simcol: Path) -> None:
    result = remote("--format", "tum", simcol, tmp_path / "out", "--fps", "30")
    assert result.returncode == 2 and "--fps does not apply to --format tum" in result.stderr
    result = remote("--format", "simcol", simcol, tmp_path / "out", "--no-crop")
    assert result.returncode == 2 and "--no-crop does not apply to --format simcol" in result.stderr
    result = remote("--format", "simcol", simcol, tmp_path / "out", "--image-format", "png")
    assert result.returncode == 2 and "only with --compressed" in result.stderr


def test_nepose_crop_and_intrinsics_options(tmp_path: Path) -> None:
    poses = random_poses(3)
    root = write_nepose(tmp_path / "n", poses, np.ones(3, bool), random_frames(3, 32, 18))
    result = remote(
        "--format",
        "nepose",
        root,
        tmp_path / "bag",
        "--crop",
        "2",
        "1",
        "16",
        "--intrinsics",
        "40",
        "41",
        "16",
        "9",
        "--fps",
        "50",
        "--quiet",
    )
    assert result.returncode == 0, result.stderr
    bag = read_sequence(tmp_path / "bag")
    assert bag.frame(0).shape == (16, 16, 3) and bag.native_unit == "mm"
    np.testing.assert_array_equal(bag.K, [[40, 0, 14], [0, 41, 8], [0, 0, 1]])
    np.testing.assert_array_equal(bag.stamps_ns, [0, 20_000_000, 40_000_000])


def test_nepose_in_the_authors_layout_converts(tmp_path: Path) -> None:
    """More rows than frames and a stray frame number, as the authors publish NEPose; a frame
    whose number has no row is one line naming the file, and leaves nothing behind."""
    poses = random_poses(12, seed=2)
    numbers = [0, 1, 2, 3, 9]
    root = write_nepose(
        tmp_path / "n", poses, np.ones(12, bool), random_frames(5, 32, 18, seed=2), numbers
    )
    result = remote("--format", "nepose", root, tmp_path / "bag", "--fps", "10", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "12 rows but 5 frames" in result.stderr
    bag = read_sequence(tmp_path / "bag")
    np.testing.assert_array_equal(bag.stamps_ns, [n * 100_000_000 for n in numbers])
    np.testing.assert_allclose(bag.poses[4], poses[9], atol=1e-9)

    cv2.imwrite(str(root / "Frames" / "0012.jpg"), np.zeros((18, 32, 3), np.uint8))
    result = remote("--format", "nepose", root, tmp_path / "bag2", "--quiet")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "0012.jpg: frame 12 has no row" in result.stderr.splitlines()[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "n"]


def test_nepose_empty_and_corrupt_frames_are_skipped_or_refused(tmp_path: Path) -> None:
    """As in the published exp2 (a stray 0-byte 0998.jpg): an empty and a corrupt frame are
    skipped with one warning each naming the file, recorded in the bag's metadata, and the
    rest converted; with --strict the conversion refuses, naming the file, and leaves nothing."""
    poses = random_poses(12, seed=3)
    numbers = [0, 1, 2, 3, 4, 9]
    root = write_nepose(
        tmp_path / "n", poses, np.ones(12, bool), random_frames(6, 32, 18, seed=3), numbers
    )
    (root / "Frames" / "0009.jpg").write_bytes(b"")
    (root / "Frames" / "0002.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg at all")
    result = remote("--format", "nepose", root, tmp_path / "bag", "--fps", "10", "--quiet")
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "skipped" in line]
    assert len(warnings) == 2, result.stderr
    assert "0002.jpg: cannot be decoded" in warnings[0]
    assert "0009.jpg: is empty (0 bytes)" in warnings[1]
    assert "2 unreadable frames skipped" in result.stdout
    bag = read_sequence(tmp_path / "bag")
    assert len(bag) == 4
    np.testing.assert_array_equal(bag.stamps_ns, [n * 100_000_000 for n in (0, 1, 3, 4)])
    np.testing.assert_allclose(bag.poses[2], poses[3], atol=1e-9)
    assert bag.custom_data["remote.skipped_frames"] == "2"
    assert bag.custom_data["remote.frames"] == "4"
    skips = json.loads(bag.custom_data["remote.skipped_frame_list"])
    assert [(s["index"], s["stamp_ns"]) for s in skips] == [(2, 200_000_000), (5, 900_000_000)]
    assert "0009.jpg" in skips[1]["reason"]

    result = remote("--format", "nepose", root, tmp_path / "strict", "--strict", "--quiet")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "0002.jpg: cannot be decoded" in result.stderr.splitlines()[-1]
    assert "--strict" in result.stderr.splitlines()[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "n"]


def test_an_empty_first_frame_does_not_stop_the_reader(tmp_path: Path) -> None:
    """The reader sizes the sequence from the first frame that decodes; frame(0) still fails."""
    root = write_nepose(tmp_path / "n", random_poses(3), np.ones(3, bool), random_frames(3, 32, 18))
    (root / "Frames" / "0000.jpg").write_bytes(b"")
    seq = open_sequence(root, "nepose")
    assert seq.frame(1).shape == (18, 18, 3)
    with pytest.raises(FrameReadError, match=r"0000\.jpg: is empty"):
        seq.frame(0)


def test_sigterm_mid_conversion_leaves_nothing(tmp_path: Path, simcol: Path) -> None:
    """SIGTERM raises SystemExit inside the writer's with block, which removes the staging."""
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        import remote_core.data.simcol as simcol
        from remote_ros.cli import main
        read = simcol.read_rgb
        def read_then_terminate(path):
            if path.name == "FrameBuffer_0003.png":
                os.kill(os.getpid(), signal.SIGTERM)
            return read(path)
        simcol.read_rgb = read_then_terminate
        sys.exit(main(["convert", "--format", "simcol", {str(simcol)!r},
                       {str(tmp_path / "out")!r}, "--quiet"]))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], env=os.environ, timeout=120)
    assert result.returncode == 143
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc"]


def test_nepose_with_camera_to_tool_stores_x_in_the_bag(tmp_path: Path) -> None:
    """--camera-to-tool X Y Z QX QY QZ QW: the bag holds camera poses (marker @ X) and X in
    its metadata, so `remote evaluate` can score in the marker's frame."""
    poses = random_poses(3, seed=4)
    root = write_nepose(tmp_path / "n", poses, np.ones(3, bool), random_frames(3, 32, 18))
    x = ["0.1", "0.0", "-0.05", "0.0", "0.0", "0.70710678", "0.70710678"]
    result = remote("--format", "nepose", root, tmp_path / "bag", "--camera-to-tool", *x, "--quiet")
    assert result.returncode == 0, result.stderr
    bag = read_sequence(tmp_path / "bag")
    X = np.array([[0.0, -1, 0, 0.1], [1, 0, 0, 0], [0, 0, 1, -0.05], [0, 0, 0, 1]])
    np.testing.assert_allclose(bag.camera_to_tool, X, atol=1e-7)
    np.testing.assert_allclose(bag.poses, poses @ X, atol=1e-6)
    assert read_sequence(tmp_path / "bag").custom_data["remote.camera_to_tool"].startswith("[[")
    refused = remote("--format", "simcol", root, tmp_path / "b2", "--camera-to-tool", *x)
    assert refused.returncode == 2
    assert "--camera-to-tool does not apply to --format simcol" in refused.stderr
