"""remote_core.geometry against scipy's Rotation (scipy quaternions are x, y, z, w)."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from remote_core import geometry as g

# Tests never write into the repository: no example database, and the constants cache that
# hypothesis's pytest plugin writes during collection goes to the temp dir (set at import, which
# precedes that collection hook).
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "remote_ros-hypothesis")
SETTINGS = settings(max_examples=60, deadline=None, database=None)

# Raw 4-vectors away from zero; normalised they cover the rotation group.
raw_quats = arrays(
    np.float64, (4,), elements=st.floats(-1, 1, allow_nan=False, allow_subnormal=False)
).filter(lambda q: np.linalg.norm(q) > 1e-3)
translations = arrays(np.float64, (3,), elements=st.floats(-10, 10, allow_nan=False))


def scipy_wxyz(rot: Rotation) -> np.ndarray:
    """scipy rotation -> canonical [w, x, y, z]."""
    return g.normalize_quat(np.roll(rot.as_quat(), 1, axis=-1))


def assert_same_quat(actual: np.ndarray, expected: np.ndarray, atol: float) -> None:
    """Equal as rotations: q and -q are the same rotation, and at w ~ 0 (180 degrees) round-off
    decides which of the two the canonical sign picks."""
    sign = 1.0 if np.dot(actual, expected) >= 0 else -1.0
    np.testing.assert_allclose(actual, sign * expected, atol=atol)
    if abs(expected[0]) > atol:
        np.testing.assert_allclose(actual, expected, atol=atol)


def random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return g.make_pose(Rotation.random(n, random_state=seed).as_matrix(), rng.normal(size=(n, 3)))


@SETTINGS
@given(raw_quats)
def test_quat_to_rot_matches_scipy(q):
    expected = Rotation.from_quat(np.roll(q, -1)).as_matrix()
    np.testing.assert_allclose(g.quat_to_rot(q), expected, atol=1e-12)


@SETTINGS
@given(raw_quats)
def test_rot_to_quat_matches_scipy_and_is_canonical(q):
    R = Rotation.from_quat(np.roll(q, -1)).as_matrix()
    out = g.rot_to_quat(R)
    assert_same_quat(out, scipy_wxyz(Rotation.from_matrix(R)), atol=1e-9)
    assert out[0] >= 0
    assert np.linalg.norm(out) == pytest.approx(1.0, abs=1e-12)


@SETTINGS
@given(raw_quats, raw_quats)
def test_quat_mul_matches_scipy_composition(a, b):
    ra, rb = (Rotation.from_quat(np.roll(x, -1)) for x in (a, b))
    product = g.quat_mul(g.normalize_quat(a), g.normalize_quat(b))
    np.testing.assert_allclose(g.quat_to_rot(product), (ra * rb).as_matrix(), atol=1e-12)


@SETTINGS
@given(raw_quats)
def test_conj_is_inverse(q):
    q = g.normalize_quat(q)
    np.testing.assert_allclose(g.quat_mul(q, g.quat_conj(q)), [1, 0, 0, 0], atol=1e-12)


@SETTINGS
@given(raw_quats)
def test_log_is_half_rotvec_and_sign_invariant(q):
    log = g.quat_log(q)
    rotvec = Rotation.from_quat(np.roll(q, -1)).as_rotvec()
    # scipy's rotation vector has angle in [0, pi]; log has length angle / 2 along the same axis,
    # except at exactly pi where the axis sign is a free choice.
    if np.linalg.norm(rotvec) < np.pi - 1e-6:
        np.testing.assert_allclose(log, rotvec / 2, atol=1e-9)
    np.testing.assert_array_equal(g.quat_log(-q), log)


@SETTINGS
@given(raw_quats)
def test_exp_inverts_log(q):
    assert_same_quat(g.quat_exp(g.quat_log(q)), g.normalize_quat(q), atol=1e-12)


@SETTINGS
@given(arrays(np.float64, (3,), elements=st.floats(-0.9, 0.9, allow_nan=False)))
def test_log_inverts_exp(v):
    """Exact inverse inside the half-angle ball |v| < pi/2 (0.9 * sqrt(3) < pi/2)."""
    np.testing.assert_allclose(g.quat_log(g.quat_exp(v)), v, atol=1e-12)


def test_log_near_identity_is_accurate():
    for half_angle in (1e-3, 1e-7, 1e-10, 1e-14, 0.0):
        q = np.array([np.cos(half_angle), np.sin(half_angle), 0.0, 0.0])
        np.testing.assert_allclose(g.quat_log(q), [half_angle, 0, 0], rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(g.quat_exp([half_angle, 0, 0]), q, atol=1e-16)
    assert np.all(g.quat_log([1.0, 0, 0, 0]) == 0.0)


def test_180_degrees_round_trip_on_every_axis():
    axes = np.concatenate([np.eye(3), np.random.default_rng(0).normal(size=(20, 3))])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for axis in axes:
        R = Rotation.from_rotvec(np.pi * axis).as_matrix()
        q = g.rot_to_quat(R)
        np.testing.assert_allclose(g.quat_to_rot(q), R, atol=1e-12)
        assert abs(q[0]) < 1e-12
        log = g.quat_log(q)
        assert np.linalg.norm(log) == pytest.approx(np.pi / 2, abs=1e-12)
        np.testing.assert_allclose(g.quat_to_rot(g.quat_exp(log)), R, atol=1e-12)


def test_exact_180_degrees_sign_is_canonical():
    q = np.array([0.0, -0.6, 0.8, 0.0])
    np.testing.assert_array_equal(g.normalize_quat(q), [0.0, 0.6, -0.8, 0.0])
    np.testing.assert_array_equal(g.quat_log(q), g.quat_log(-q))


def test_normalize_rejects_zero_and_bad_shape():
    with pytest.raises(ValueError, match="zero or non-finite"):
        g.normalize_quat([0.0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"q: expected shape \(\.\.\., 4\)"):
        g.normalize_quat([1.0, 0, 0])


def test_batched_shapes():
    q = g.normalize_quat(np.random.default_rng(1).normal(size=(2, 5, 4)))
    assert g.quat_to_rot(q).shape == (2, 5, 3, 3)
    assert g.rot_to_quat(g.quat_to_rot(q)).shape == (2, 5, 4)
    assert g.quat_log(q).shape == (2, 5, 3)
    assert g.quat_exp(g.quat_log(q)).shape == (2, 5, 4)
    assert g.quat_mul(q, q[0]).shape == (2, 5, 4)


@SETTINGS
@given(raw_quats, translations)
def test_pose_vector_round_trip(q, t):
    T = g.make_pose(g.quat_to_rot(q), t)
    v = g.pose_to_vec(T)
    np.testing.assert_allclose(v[:3], t)
    assert_same_quat(v[3:], g.normalize_quat(q), atol=1e-9)
    np.testing.assert_allclose(g.vec_to_pose(v), T, atol=1e-12)


@SETTINGS
@given(raw_quats, translations)
def test_invert_pose(q, t):
    T = g.make_pose(g.quat_to_rot(q), t)
    np.testing.assert_allclose(g.invert_pose(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(g.invert_pose(T), np.linalg.inv(T), atol=1e-9)


def test_relative_pose_and_chain_reconstruct_trajectory():
    poses = random_poses(8, seed=3)
    rel = g.relative_pose(poses[:-1], poses[1:])
    np.testing.assert_allclose(rel, np.linalg.inv(poses[:-1]) @ poses[1:], atol=1e-12)
    chained = g.chain_poses(poses[0], rel)
    assert chained.shape == (8, 4, 4)
    np.testing.assert_allclose(chained, poses, atol=1e-12)


def test_chain_of_zero_relative_poses_is_the_initial_pose():
    T0 = random_poses(1, seed=4)[0]
    np.testing.assert_array_equal(g.chain_poses(T0, np.zeros((0, 4, 4))), T0[None])


def test_chain_rejects_bad_shapes():
    with pytest.raises(ValueError, match="chain_poses"):
        g.chain_poses(np.eye(4)[None], np.eye(4)[None])


def test_rotation_angle_matches_scipy_and_is_accurate_at_0_and_pi():
    rots = Rotation.random(50, random_state=5)
    np.testing.assert_allclose(g.rotation_angle(rots.as_matrix()), rots.magnitude(), atol=1e-12)
    # Round-off can push the trace above 3; the angle stays 0, not NaN.
    assert g.rotation_angle(np.eye(3) * (1 + 1e-15)) == 0.0
    assert g.rotation_angle(np.diag([1.0, -1, -1])) == pytest.approx(np.pi)
    for angle in (1e-12, 1e-9, np.pi - 1e-9):
        R = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
        assert g.rotation_angle(R) == pytest.approx(angle, rel=1e-6)
