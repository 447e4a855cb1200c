"""TUM trajectory reading and writing."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from remote_core.geometry import make_pose
from remote_core.tum import TumFormatError, read_tum, write_tum


def random_trajectory(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamps = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 10**8, size=n))
    poses = make_pose(Rotation.random(n, random_state=seed).as_matrix(), rng.normal(size=(n, 3)))
    return stamps.astype(np.int64), poses


def test_round_trip_is_exact_for_stamps_and_tight_for_poses(tmp_path):
    stamps, poses = random_trajectory(20, seed=0)
    path = tmp_path / "traj.tum"
    write_tum(path, stamps, poses)
    read_stamps, read_poses = read_tum(path)
    assert read_stamps.dtype == np.int64
    np.testing.assert_array_equal(read_stamps, stamps)
    np.testing.assert_allclose(read_poses, poses, atol=1e-14)
    assert not list(tmp_path.glob(".*tmp"))


def test_reads_the_standard_layout_with_comments(tmp_path):
    path = tmp_path / "gt.txt"
    path.write_text(
        "# ground truth\n\n"
        "1305031102.175304 1.0 2.0 3.0 0 0 0 1\n"
        "1305031102.211214 1.5 2.0 3.0 0.7071067811865476 0 0 0.7071067811865476\n"
    )
    stamps, poses = read_tum(path)
    np.testing.assert_array_equal(stamps, [1305031102175304000, 1305031102211214000])
    np.testing.assert_allclose(poses[0], make_pose(np.eye(3), [1, 2, 3]))
    expected = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()
    np.testing.assert_allclose(poses[1, :3, :3], expected, atol=1e-15)


def test_stamp_rounds_to_nearest_nanosecond(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("0.0000000016 0 0 0 0 0 0 1\n1e-8 0 0 0 0 0 0 1\n")
    np.testing.assert_array_equal(read_tum(path)[0], [2, 10])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("1.0 0 0 0 0 0 1\n", r"t\.tum:1: expected 8 numbers .* got 7"),
        ("# c\n1.0 0 0 x 0 0 0 1\n", r"t\.tum:2: could not convert"),
        ("abc 0 0 0 0 0 0 1\n", r"t\.tum:1: timestamp 'abc' is not a number"),
        ("1.0 0 0 nan 0 0 0 1\n", r"t\.tum:1: non-finite"),
        ("1.0 0 0 0 0 0 0 0\n", r"t\.tum:1: quaternion norm 0 is not 1"),
        ("2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n", r"t\.tum:2: timestamp 1\.0 does not increase"),
        ("# only a comment\n", r"t\.tum: no pose lines"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, content, message):
    path = tmp_path / "t.tum"
    path.write_text(content)
    with pytest.raises(TumFormatError, match=message):
        read_tum(path)


def test_binary_file_is_a_format_error(tmp_path):
    path = tmp_path / "t.tum"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TumFormatError, match="not a text file"):
        read_tum(path)


def test_missing_file_is_an_oserror(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_tum(tmp_path / "absent.tum")


def test_write_rejects_bad_input_and_leaves_no_file(tmp_path):
    stamps, poses = random_trajectory(3, seed=1)
    path = tmp_path / "out.tum"
    with pytest.raises(ValueError, match="poses must have shape"):
        write_tum(path, stamps, poses[:2])
    with pytest.raises(ValueError, match="strictly increase"):
        write_tum(path, stamps[::-1], poses)
    bad = poses.copy()
    bad[1, 0, 3] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        write_tum(path, stamps, bad)
    with pytest.raises(ValueError, match="integer"):
        write_tum(path, stamps.astype(float), poses)
    assert list(tmp_path.iterdir()) == []
