"""Hand-eye AX = XB (remote_core.handeye) on the simulator's nasal motion with a marker-like X.

Tolerances were measured with this file's set-up (noise like an optical tracker's on the tool
poses, camera motions = exact simulator motions plus noise, scaled by 2.5) over simulator seeds
0-7: rotation error 0.66-2.5 deg, scale within 6.3 % of the truth, lever error up to 16 mm.
The fast tests use seed 3 and assert 3 deg, 8 % and 20 mm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import remote_core.handeye.solve as solve_module
from remote_core.geometry import (
    chain_poses,
    invert_pose,
    make_pose,
    quat_exp,
    quat_to_rot,
    relative_pose,
    rotation_angle,
)
from remote_core.handeye import (
    HandEyeCalibration,
    HandEyeError,
    calibration_from_dict,
    calibration_to_dict,
    load_calibration,
    save_calibration,
    solve_hand_eye,
    span_pairs,
)
from remote_core.sim.config import SimConfig
from remote_core.sim.simulation import Simulation

STRIDE = 4
CAMERA_SCALE = 2.5  # the tracker over-predicts translation 2.5x (issue 21): s = 0.4
_AXIS = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
X_TRUE = make_pose(quat_to_rot(quat_exp(_AXIS * math.radians(140.0) / 2)), [0.12, -0.05, 0.06])
LEVER_M = float(np.linalg.norm(X_TRUE[:3, 3]))  # 0.143 m


def _perturb(rng: np.random.Generator, T: np.ndarray, pos_sd: float, rot_sd: float) -> np.ndarray:
    """Poses with Gaussian position noise (m per axis) and rotation noise (rad per axis)."""
    out = T.copy()
    out[:, :3, :3] = T[:, :3, :3] @ quat_to_rot(quat_exp(rng.normal(0, rot_sd / 2, (len(T), 3))))
    out[:, :3, 3] += rng.normal(0.0, pos_sd, (len(T), 3))
    return out


@pytest.fixture(scope="module")
def nasal_camera_poses() -> np.ndarray:
    """Exact camera poses of 500 simulated nasal frames (no rendering)."""
    poses = np.array(Simulation(SimConfig(scene="nasal", frames=500, seed=3, size=(32, 32))).poses)
    steps = relative_pose(poses[:-1], poses[1:])
    # NOTES §6: about 0.17 mm and 0.05 deg per frame (median) for a hand-held nasal scope.
    assert 0.1e-3 < np.median(np.linalg.norm(steps[:, :3, 3], axis=1)) < 0.3e-3
    assert 0.02 < math.degrees(np.median(rotation_angle(steps[:, :3, :3]))) < 0.1
    return poses


def _pairs(camera: np.ndarray, seed: int, label_noise: bool = True, camera_noise: bool = True):
    """(A, B, independent) at spans 1, 4, 16 of stride-4 keyframes."""
    rng = np.random.default_rng(seed)
    tool = camera @ invert_pose(X_TRUE)
    if label_noise:  # marker RMS 0.1 mm, and its orientation error on the lever
        tool = _perturb(rng, tool, 1e-4 / math.sqrt(3), 1e-4 / LEVER_M / math.sqrt(3))
    key = np.arange(0, len(camera), STRIDE)
    steps = relative_pose(camera[key[:-1]], camera[key[1:]])
    if camera_noise:
        steps = _perturb(rng, steps, 1e-4, math.radians(0.05))
    steps[:, :3, 3] *= CAMERA_SCALE
    return span_pairs(tool[key], chain_poses(np.eye(4), steps))


def _errors(cal: HandEyeCalibration) -> tuple[float, float, float]:
    X = cal.camera_to_tool
    rot = math.degrees(float(rotation_angle(X[:3, :3].T @ X_TRUE[:3, :3])))
    scale = abs(cal.translation_scale * CAMERA_SCALE - 1.0)
    lever = float(np.linalg.norm(X[:3, 3] - X_TRUE[:3, 3]))
    return rot, scale, lever


def test_exact_motions_recover_x_and_scale_exactly(nasal_camera_poses: np.ndarray) -> None:
    A, B, independent = _pairs(nasal_camera_poses, 0, label_noise=False, camera_noise=False)
    cal = solve_hand_eye(A, B, independent=independent)
    rot, scale, lever = _errors(cal)
    assert rot < 1e-5 and scale < 1e-8 and lever < 1e-7
    assert cal.lever_axes_estimated == 3
    assert cal.rotation_residual_deg < 1e-5 and cal.translation_residual_m < 1e-8


def test_noisy_labels_and_camera_recover_x_within_tolerance(
    nasal_camera_poses: np.ndarray,
) -> None:
    A, B, independent = _pairs(nasal_camera_poses, 3)
    cal = solve_hand_eye(A, B, independent=independent, source="sim")
    rot, scale, lever = _errors(cal)
    assert rot < 3.0, rot
    assert scale < 0.08, cal.translation_scale
    assert lever < 0.020, lever
    assert cal.pairs == len(A) and cal.source == "sim"
    assert not cal.lever_held_back
    assert math.isfinite(cal.condition) and cal.condition >= 1.0
    assert "condition" in cal.describe() and "translation_scale" in cal.describe()


def test_gross_outliers_are_down_weighted(nasal_camera_poses: np.ndarray) -> None:
    A, B, independent = _pairs(nasal_camera_poses, 3)
    rng = np.random.default_rng(5)
    bad = rng.choice(len(B), size=len(B) // 10, replace=False)
    B = B.copy()
    B[bad] = _perturb(rng, B[bad], 5e-3, math.radians(5.0))
    rot, scale, lever = _errors(solve_hand_eye(A, B, independent=independent))
    # Measured 1.3 deg, 8.0 %, 16 mm with 10 % of the pairs wild (5 mm, 5 deg).
    assert rot < 3.0 and scale < 0.10 and lever < 0.020, (rot, scale, lever)


def _straight_line_pairs(rotation_deg_per_pair: float, seed: int = 0):
    """Camera advancing along +z only, rotating about random axes by a fixed small angle."""
    rng = np.random.default_rng(seed)
    n = 120
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rot = quat_to_rot(quat_exp(axes * math.radians(rotation_deg_per_pair) / 2))
    B = make_pose(rot, np.array([0.0, 0.0, 0.8e-3]) * rng.uniform(0.5, 1.5, (n, 1)))
    A = X_TRUE @ B @ invert_pose(X_TRUE)
    A = _perturb(rng, A, 1.4e-4 / math.sqrt(3), math.radians(0.05) / math.sqrt(3))
    return A, B


def test_refuses_one_translation_direction_with_a_few_degrees_of_rotation() -> None:
    A, B = _straight_line_pairs(rotation_deg_per_pair=0.03)  # 3.6 deg in all
    with pytest.raises(HandEyeError, match=r"1-sigma .* condition [\d.]+; the labels rotate"):
        solve_hand_eye(A, B)


def test_an_infinite_limit_returns_the_ill_conditioned_fit_with_its_figures() -> None:
    A, B = _straight_line_pairs(rotation_deg_per_pair=0.03)
    cal = solve_hand_eye(A, B, max_rotation_std_deg=math.inf)
    assert cal.rotation_std_deg > 3.0 and cal.condition > 3.0


def test_same_straight_line_with_enough_rotation_is_solved() -> None:
    A, B = _straight_line_pairs(rotation_deg_per_pair=1.0)
    cal = solve_hand_eye(A, B)
    assert math.degrees(float(rotation_angle(cal.camera_to_tool[:3, :3].T @ X_TRUE[:3, :3]))) < 1


def test_lever_without_rotation_keeps_the_prior_and_says_so() -> None:
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(60, 3))
    B = make_pose(np.eye(3), 1e-3 * directions)
    A = X_TRUE @ B @ invert_pose(X_TRUE)
    prior = np.array([0.1, 0.0, 0.0])
    cal = solve_hand_eye(A, B, lever_prior=prior)
    np.testing.assert_allclose(cal.camera_to_tool[:3, 3], prior)
    assert cal.lever_axes_estimated == 0
    assert "kept at the prior" in cal.describe()
    assert math.degrees(float(rotation_angle(cal.camera_to_tool[:3, :3].T @ X_TRUE[:3, :3]))) < 1e-6


def _steady_turn_pairs(seed: int):
    """(A, B, independent) for a scope turning steadily about its y axis (0.4 deg per pair,
    0.15 deg wobble) while advancing 0.5 mm, seen by a tracker whose rotations are good and
    whose translations are the advance plus noise twice its size (true scale 1)."""
    rng = np.random.default_rng(seed)
    n, step = 80, 0.5e-3
    turn = np.array([0.0, math.radians(0.4), 0.0]) + rng.normal(0, math.radians(0.15), (n, 3))
    rot = quat_to_rot(quat_exp(turn / 2))
    advance = np.array([0.0, 0.0, step])
    camera = chain_poses(np.eye(4), make_pose(rot, advance + rng.normal(0, step / 10, (n, 3))))
    tool = _perturb(rng, camera @ invert_pose(X_TRUE), 1e-4 / math.sqrt(3), 0.0)
    seen = make_pose(
        rot @ quat_to_rot(quat_exp(rng.normal(0, math.radians(0.05) / 2, (n, 3)))),
        advance + rng.normal(0, 2 * step, (n, 3)),
    )
    return span_pairs(tool, chain_poses(np.eye(4), seen))


def _scale_share(A: np.ndarray, B: np.ndarray, cal: HandEyeCalibration) -> float:
    """The fitted scale as a share of the travel ratio (tool travel over camera travel)."""
    ratio = np.linalg.norm(A[:, :3, 3], axis=1).sum() / np.linalg.norm(B[:, :3, 3], axis=1).sum()
    return cal.translation_scale / float(ratio)


def test_a_lever_that_takes_over_the_translation_is_held_at_the_prior(monkeypatch) -> None:
    A, B, independent = _steady_turn_pairs(seed=3)
    with monkeypatch.context() as patch:
        patch.setattr(solve_module, "MIN_SCALE_SHARE", -math.inf)
        free = solve_hand_eye(A, B, independent=independent)
    # The premise: left free, the lever explains the tool's travel and the scale collapses.
    assert free.lever_axes_estimated == 3 and not free.lever_held_back
    assert _scale_share(A, B, free) < solve_module.MIN_SCALE_SHARE
    cal = solve_hand_eye(A, B, independent=independent)
    assert cal.lever_held_back and cal.lever_axes_estimated == 0
    np.testing.assert_array_equal(cal.camera_to_tool[:3, 3], np.zeros(3))
    assert 0.5 < _scale_share(A, B, cal) < 2.0  # the camera carries the translation again
    assert "kept at the prior: fitted freely it explained" in cal.describe()
    assert calibration_from_dict(calibration_to_dict(cal)).lever_held_back


def test_too_few_pairs_and_bad_shapes() -> None:
    with pytest.raises(HandEyeError, match="at least 3 pairs"):
        solve_hand_eye(np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match=r"camera_motions: expected .*\(N, 4, 4\)"):
        solve_hand_eye(np.tile(np.eye(4), (3, 1, 1)), np.zeros((3, 3, 3)))


def test_yaml_round_trip(tmp_path, nasal_camera_poses: np.ndarray) -> None:
    A, B, independent = _pairs(nasal_camera_poses, 3)
    cal = solve_hand_eye(A, B, independent=independent, source="tracker:x.pt")
    path = tmp_path / "calib.yaml"
    save_calibration(cal, path)
    back = load_calibration(path)
    np.testing.assert_allclose(back.camera_to_tool, cal.camera_to_tool, atol=1e-12)
    for key in ("translation_scale", "rotation_residual_deg", "condition", "rotation_std_deg"):
        assert getattr(back, key) == pytest.approx(getattr(cal, key), rel=1e-12)
    assert (back.pairs, back.source, back.lever_axes_estimated, back.lever_held_back) == (
        cal.pairs,
        "tracker:x.pt",
        cal.lever_axes_estimated,
        False,
    )
    assert [p.name for p in tmp_path.iterdir()] == ["calib.yaml"]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("camera_to_tool: [1, 2\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("translation_scale: 1.0\n", "camera_to_tool: expected"),
        (
            "camera_to_tool: {translation: [0, 0, 0], quaternion_wxyz: [2, 0, 0, 0]}\n",
            "norm 2",
        ),
        (
            "camera_to_tool: {translation: [0, 0], quaternion_wxyz: [1, 0, 0, 0]}\n",
            "got 2 and 4 numbers",
        ),
        (
            "camera_to_tool: {translation: [0, 0, 0], quaternion_wxyz: [1, 0, 0, 0]}\n"
            "translation_scale: -1\n",
            "translation_scale: expected a finite positive",
        ),
    ],
)
def test_bad_yaml_names_the_file(tmp_path, text: str, problem: str) -> None:
    path = tmp_path / "bad_calib.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"bad_calib\.yaml") as info:
        load_calibration(path)
    assert problem in str(info.value)


def test_missing_file_names_the_file(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"nope\.yaml: cannot read"):
        load_calibration(tmp_path / "nope.yaml")
