"""Scoring in the labels' (tool) frame against the camera frame (remote_core.label_frame).

Camera poses are the simulator's exact nasal motion; the "tracker" estimate chains its relative
motions with noise. What must match exactly: ROT per pair (the error rotation is conjugated by
X), and with a pure-rotation X (no lever) ATE and RTE too. What must not: ATE with a 14 cm lever.
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from remote_core.data.tool_frame import (
    camera_to_tool_from_metadata,
    camera_to_tool_to_list,
    label_poses,
    with_camera_to_tool,
)
from remote_core.evaluate import Trajectory
from remote_core.geometry import (
    chain_poses,
    invert_pose,
    make_pose,
    quat_exp,
    quat_to_rot,
    relative_pose,
)
from remote_core.label_frame import IDENTITY_SOURCE, LabelFrame
from remote_core.metrics import compute_errors
from remote_core.sim.config import SimConfig
from remote_core.sim.simulation import Simulation

STRIDE = 4
_AXIS = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
R_X = quat_to_rot(quat_exp(_AXIS * math.radians(140.0) / 2))
X_LEVER = make_pose(R_X, [0.12, -0.05, 0.06])
X_ROTATION = make_pose(R_X, [0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def camera() -> np.ndarray:
    return np.array(Simulation(SimConfig(scene="nasal", frames=200, seed=1, size=(32, 32))).poses)


def _tracked(camera: np.ndarray, scale: float = 1.0) -> Trajectory:
    """A camera-frame trajectory at stride-4 keyframes: noisy relative motions chained from the
    first camera pose, translations multiplied by ``scale`` (the tracker's unit)."""
    rng = np.random.default_rng(0)
    key = np.arange(0, len(camera), STRIDE)
    rel = relative_pose(camera[key[:-1]], camera[key[1:]])
    noise = make_pose(
        quat_to_rot(quat_exp(rng.normal(0, math.radians(0.1), (len(rel), 3)))),
        rng.normal(0, 2e-4, (len(rel), 3)),
    )
    rel = rel @ noise
    rel[:, :3, 3] *= scale
    estimate = chain_poses(camera[key[0]], rel)
    return Trajectory(
        name="sim",
        indices=key,
        stamps_ns=key.astype(np.int64) * 33_333_333,
        estimate=estimate,
        ground_truth=camera[key],
        relative_estimates=[
            (int(a), int(b), r) for a, b, r in zip(key[:-1], key[1:], rel, strict=True)
        ],
    )


def _labels(camera: np.ndarray, X: np.ndarray) -> SimpleNamespace:
    """A sequence whose labels are the tool's: T_world_tool = T_world_cam @ inv(X)."""
    return SimpleNamespace(name="sim", poses=camera @ invert_pose(X), conversion="")


def _errors(trajectory: Trajectory):
    return compute_errors(trajectory.stamps_ns, trajectory.ground_truth, trajectory.estimate)


@pytest.mark.parametrize("X", [X_LEVER, X_ROTATION], ids=["lever", "rotation-only"])
def test_tool_frame_scoring_matches_camera_frame_where_it_must(camera, X) -> None:
    seq = _labels(camera, X)
    frame = LabelFrame(X, "--camera-to-tool")
    np.testing.assert_allclose(frame.camera_sequence(seq).poses, camera, atol=1e-12)
    in_camera = _tracked(camera)
    in_tool = frame.to_labels(in_camera, seq)
    # The files hold the labels as read and the estimate starts exactly at the first label.
    np.testing.assert_array_equal(in_tool.ground_truth, seq.poses[in_camera.indices])
    np.testing.assert_array_equal(in_tool.estimate[0], seq.poses[0])
    cam_err, tool_err = _errors(in_camera), _errors(in_tool)
    np.testing.assert_allclose(tool_err.rot, cam_err.rot, atol=1e-9)
    if X is X_ROTATION:
        np.testing.assert_allclose(tool_err.ate, cam_err.ate, atol=1e-12)
        np.testing.assert_allclose(tool_err.rte, cam_err.rte, atol=1e-12)
    else:
        # The tool's origin sits 14 cm from the camera's: its position error is not the same.
        assert np.abs(tool_err.ate - cam_err.ate).max() > 1e-4
        assert not np.allclose(tool_err.rte, cam_err.rte, rtol=1e-6, atol=0)


def test_translation_scale_undoes_the_trackers_unit(camera) -> None:
    seq = _labels(camera, X_LEVER)
    reference = LabelFrame(X_LEVER, "--camera-to-tool").to_labels(_tracked(camera), seq)
    scaled = LabelFrame(X_LEVER, "calibration:c.yaml", 0.4, "calibration:c.yaml").to_labels(
        _tracked(camera, scale=2.5), seq
    )
    np.testing.assert_allclose(scaled.estimate, reference.estimate, atol=1e-12)
    unscaled = LabelFrame(X_LEVER, "--camera-to-tool").to_labels(_tracked(camera, 2.5), seq)
    assert np.abs(unscaled.estimate[-1, :3, 3] - reference.estimate[-1, :3, 3]).max() > 1e-3
    relative = scaled.relative_estimates[0][2]
    np.testing.assert_allclose(relative, reference.relative_estimates[0][2], atol=1e-12)


def test_the_priors_chains_are_mapped_with_the_estimate(camera) -> None:
    seq = _labels(camera, X_LEVER)
    tracked = _tracked(camera)
    exact = camera[tracked.indices]  # a prior chained in the camera frame that happens to be exact
    tracked = replace(tracked, prior_estimates={"constant_velocity": exact})
    in_tool = LabelFrame(X_LEVER, "--camera-to-tool").to_labels(tracked, seq)
    np.testing.assert_allclose(
        in_tool.prior_estimates["constant_velocity"], seq.poses[tracked.indices], atol=1e-12
    )
    scaled = LabelFrame(X_LEVER, "c.yaml", 0.5, "c.yaml").to_labels(tracked, seq)
    prior = scaled.prior_estimates["constant_velocity"]
    np.testing.assert_array_equal(prior[0], seq.poses[0])
    camera_motion = invert_pose(exact[0]) @ exact[-1]
    camera_motion[:3, 3] *= 0.5  # the tracker's unit, as for the estimate
    seen = invert_pose(X_LEVER) @ invert_pose(prior[0]) @ prior[-1] @ X_LEVER
    np.testing.assert_allclose(seen, camera_motion, atol=1e-12)


def test_identity_frame_leaves_the_trajectory_alone(camera) -> None:
    seq = SimpleNamespace(name="sim", poses=camera, conversion="")
    tracked = _tracked(camera)
    frame = LabelFrame.identity()
    same = frame.to_labels(tracked, seq)
    np.testing.assert_allclose(same.estimate, tracked.estimate, atol=1e-12)
    assert frame.to_json()["source"] == IDENTITY_SOURCE
    assert frame.is_identity


def test_json_says_the_frame_and_the_source(camera) -> None:
    info = LabelFrame(X_LEVER, "calibration:c.yaml", 0.4, "calibration:c.yaml").to_json()
    assert info["frame"].startswith("tool")
    assert info["source"] == "calibration:c.yaml" and info["translation_scale"] == 0.4
    np.testing.assert_allclose(info["camera_to_tool"], X_LEVER)


def test_a_converted_sequence_gives_back_its_labels_and_takes_another_x(camera) -> None:
    tool = camera @ invert_pose(X_LEVER)
    seq = SimpleNamespace(name="s", poses=tool, conversion="read")
    converted = with_camera_to_tool(seq, X_LEVER)
    np.testing.assert_allclose(converted.poses, camera, atol=1e-12)
    np.testing.assert_allclose(label_poses(converted), tool, atol=1e-12)
    assert "camera_to_tool" in converted.conversion and seq.poses is tool
    other = with_camera_to_tool(converted, X_ROTATION)
    np.testing.assert_allclose(other.poses, tool @ X_ROTATION, atol=1e-12)


def test_metadata_form_round_trips_and_bad_values_name_the_source() -> None:
    stored = camera_to_tool_to_list(X_LEVER)
    np.testing.assert_array_equal(camera_to_tool_from_metadata(stored, "ckpt"), X_LEVER)
    with pytest.raises(ValueError, match=r"ckpt\.pt: camera_to_tool is not a rigid"):
        camera_to_tool_from_metadata(np.diag([2.0, 1, 1, 1]).tolist(), "ckpt.pt")
    with pytest.raises(ValueError, match=r"bag: camera_to_tool must be a finite 4x4"):
        camera_to_tool_from_metadata([[1, 0], [0, 1]], "bag")
    with pytest.raises(ValueError, match=r"bag: camera_to_tool is not JSON"):
        camera_to_tool_from_metadata("[[1, 0", "bag")


def test_evaluate_takes_x_from_flags_then_checkpoint_then_bag(tmp_path) -> None:
    from remote_core.handeye import HandEyeCalibration, save_calibration
    from remote_ros.cli import UserError
    from remote_ros.cli.evaluate import _label_frame

    calib = tmp_path / "c.yaml"
    save_calibration(HandEyeCalibration(X_ROTATION, 0.5, 0.1, 1e-4, 1.5, 40, "t"), calib)
    bag = SimpleNamespace(camera_to_tool=X_LEVER)
    ckpt = {"camera_to_tool": X_ROTATION.tolist()}

    def args(**given):
        return SimpleNamespace(
            **({"calibration": None, "camera_to_tool": None, "bag": "b"} | given)
        )

    xyzw = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    assert _label_frame(args(camera_to_tool=xyzw), ckpt, "k.pt", bag).source == "--camera-to-tool"
    from_file = _label_frame(args(calibration=str(calib)), ckpt, "k.pt", bag)
    assert from_file.source == f"calibration:{calib}" and from_file.translation_scale == 0.5
    assert _label_frame(args(), ckpt, "k.pt", bag).source == "checkpoint:k.pt"
    from_bag = _label_frame(args(), {}, "k.pt", bag)
    assert from_bag.source == "bag metadata:b"
    np.testing.assert_array_equal(from_bag.camera_to_tool, X_LEVER)
    assert _label_frame(args(), None, "k.pt", SimpleNamespace()).is_identity
    with pytest.raises(UserError, match="pick one"):
        _label_frame(args(camera_to_tool=xyzw, calibration=str(calib)), None, "k.pt", bag)
    with pytest.raises(UserError, match=r"k\.pt: metadata: camera_to_tool is not a rigid"):
        _label_frame(args(), {"camera_to_tool": np.diag([2.0, 1, 1, 1]).tolist()}, "k.pt", bag)
