"""`remote calibrate` and remote_core.calibrate: keyframe runs of the tracker's pairs against the
labels, and the command's refusals.

Fast: the pairing of a tracked trajectory's keyframe pairs with the labels (exact simulator
motions standing in for the tracker's, a re-anchor splitting the runs) recovers a known X;
the CLI's argument errors. Slow: the real tracker on a rendered simulator sequence.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from remote_core.calibrate import hand_eye_pairs, keyframe_runs
from remote_core.evaluate import Trajectory
from remote_core.geometry import (
    invert_pose,
    make_pose,
    quat_exp,
    quat_to_rot,
    relative_pose,
    rotation_angle,
)
from remote_core.handeye import load_calibration, solve_hand_eye
from remote_core.sim.config import SimConfig
from remote_core.sim.simulation import Simulation
from remote_ros.testing.ros_util import run_executable

_AXIS = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
X_TRUE = make_pose(quat_to_rot(quat_exp(_AXIS * math.radians(140.0) / 2)), [0.12, -0.05, 0.06])


def _trajectory(camera: np.ndarray, pairs: list[tuple[int, int]]) -> Trajectory:
    key = np.unique(np.array(pairs).ravel())
    return Trajectory(
        name="sim",
        indices=key,
        stamps_ns=key * 1000,
        estimate=camera[key],
        ground_truth=camera[key],
        relative_estimates=[(a, b, relative_pose(camera[a], camera[b])) for a, b in pairs],
    )


def test_keyframe_runs_split_at_a_re_anchor() -> None:
    camera = np.array(Simulation(SimConfig(scene="nasal", frames=60, seed=2, size=(32, 32))).poses)
    pairs = [(0, 4), (4, 8), (8, 12), (20, 24), (24, 28)]  # frames 12-20 lost: a new run
    runs = keyframe_runs(_trajectory(camera, pairs))
    assert [keys.tolist() for keys, _ in runs] == [[0, 4, 8, 12], [20, 24, 28]]
    keys, chained = runs[1]
    np.testing.assert_allclose(chained, relative_pose(camera[20], camera[keys]), atol=1e-12)


def test_pairs_from_the_tracked_runs_recover_x() -> None:
    camera = np.array(Simulation(SimConfig(scene="nasal", frames=500, seed=3, size=(32, 32))).poses)
    labels = camera @ invert_pose(X_TRUE)
    labels[200] = np.nan  # an invalid label: its pairs are dropped, not the run
    pairs = [(a, a + 4) for a in range(0, 240, 4)] + [(a, a + 4) for a in range(260, 496, 4)]
    A, B, independent = hand_eye_pairs(_trajectory(camera, pairs), labels)
    assert 0 < independent.sum() < len(A) and not np.isfinite(A).all()
    calibration = solve_hand_eye(A, B, independent=independent)
    error = rotation_angle(calibration.camera_to_tool[:3, :3].T @ X_TRUE[:3, :3])
    assert math.degrees(float(error)) < 1e-5
    np.testing.assert_allclose(calibration.camera_to_tool[:3, 3], X_TRUE[:3, 3], atol=1e-7)


def _remote(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_executable("remote", "calibrate", *args, timeout_s=1800.0, threads=None)


def test_calibrate_argument_errors_are_one_line(tmp_path: Path, capsys) -> None:
    from remote_ros.cli import main

    out = str(tmp_path / "c.yaml")
    assert main(["calibrate", "sim:0:8", "--out", out, "--camera-to-tool", *"0000001"]) == 2
    assert "--camera-to-tool is what calibrate estimates" in capsys.readouterr().err
    assert main(["calibrate", "sim:0:8", "--out", str(tmp_path / "missing" / "c.yaml")]) == 2
    assert "missing does not exist" in capsys.readouterr().err
    assert main(["calibrate", "sim:0:8", "--out", out, "--spans", "0"]) == 2
    assert "--spans must be positive" in capsys.readouterr().err
    assert main(["calibrate", "sim:0:8", "--out", out, "--max-rotation-std", "0"]) == 2
    assert "--max-rotation-std must be > 0" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_calibrate_on_the_simulator_writes_a_yaml_or_refuses_with_the_reason(
    tmp_path: Path,
) -> None:
    """The shipped tracker on a rendered nasal sequence whose labels are the camera's (X = I).
    Measured (this test's command): it refuses, the rotation's 1-sigma 5.2 deg; its
    unconstrained fit is 34 deg off, about the viewing axis. A better tracker must give X
    within 5 deg of the identity, or refuse naming the input and the conditioning."""
    out = tmp_path / "calib.yaml"
    done = _remote("sim:0:200:nasal", "--out", out, "--threads", "2")
    if done.returncode == 2:
        assert "sim:0:200:nasal: cannot determine camera_to_tool" in done.stderr
        assert "condition" in done.stderr and not out.exists()
    else:
        assert done.returncode == 0, done.stderr
        calibration = load_calibration(out)
        assert calibration.pairs > 0 and "condition" in done.stdout
        angle = rotation_angle(calibration.camera_to_tool[:3, :3])
        assert math.degrees(float(angle)) < 5.0
