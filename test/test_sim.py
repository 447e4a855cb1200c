"""The simulator's Python API: determinism, geometry, motion limits and exact flow."""

from __future__ import annotations

import multiprocessing

import cv2
import numpy as np
import pytest

from remote_core.geometry import relative_pose, rotation_angle
from remote_core.sim import (
    RenderOptions,
    SimConfig,
    SimConfigError,
    Simulation,
    default_intrinsics,
    exact_flow,
    simulate,
)

SIZE = (64, 64)


@pytest.fixture(scope="module")
def colon() -> Simulation:
    return Simulation(SimConfig(scene="colon", size=SIZE, frames=10, seed=1))


@pytest.fixture(scope="module")
def nasal() -> Simulation:
    return Simulation(SimConfig(scene="nasal", size=SIZE, frames=10, seed=1))


def test_default_intrinsics_scale_simcol_camera() -> None:
    K = default_intrinsics(256, 128)
    assert K[0, 0] == pytest.approx(227.60416 * 256 / 475)
    assert K[1, 1] == pytest.approx(227.60416 * 128 / 475)
    assert (K[0, 2], K[1, 2]) == pytest.approx((128.0, 64.0))
    assert np.allclose(
        SimConfig(size=(475, 475)).intrinsics()[:2, :],
        [[227.60416, 0, 237.5], [0, 227.60416, 237.5]],
    )


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"scene": "stomach"}, "scene"),
        ({"size": (8, 64)}, "size"),
        ({"frames": 0}, "frames"),
        ({"seed": -1}, "seed"),
        ({"fps": 0.0}, "fps"),
        ({"K": [[1, 0, 0], [0, 1, 0]]}, "K"),
        ({"K": [[-5, 0, 1], [0, 5, 1], [0, 0, 1]]}, "K"),
    ],
)
def test_bad_config_names_the_setting(kwargs: dict, word: str) -> None:
    with pytest.raises(SimConfigError, match=word):
        SimConfig(**kwargs)


def test_bad_render_option_names_the_setting() -> None:
    with pytest.raises(SimConfigError, match="vignetting"):
        RenderOptions(vignetting=2.0)


def test_frame_contents(colon: Simulation) -> None:
    frame = colon.frame(3)
    assert frame.rgb.shape == (64, 64, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_m.shape == (64, 64) and frame.depth_m.dtype == np.float32
    assert frame.index == 3 and frame.stamp_ns == round(3 * 1e9 / 30)
    # Centimetre anatomy: the wall is millimetres to decimetres away, never behind the camera.
    assert frame.depth_m.min() > 0.001 and frame.depth_m.max() < 0.6
    assert 0.01 < np.median(frame.depth_m) < 0.05
    R = frame.pose[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.array_equal(frame.pose[3], [0, 0, 0, 1])
    # Lit near walls, dark far lumen: the image is neither flat nor blown out.
    grey = frame.rgb.mean(axis=2)
    assert 20 < grey.mean() < 200 and grey.std() > 10
    assert np.corrcoef(grey.ravel(), frame.depth_m.ravel())[0, 1] < -0.3
    with pytest.raises(IndexError):
        colon.frame(10)


def test_nasal_cavity_is_narrower_than_colon(colon: Simulation, nasal: Simulation) -> None:
    assert np.median(nasal.frame(0).depth_m) < 0.5 * np.median(colon.frame(0).depth_m)
    assert nasal.lumen.radius.mean() < 0.5 * colon.lumen.radius.mean()
    assert 0.015 <= colon.lumen.radius.mean() <= 0.03


def test_same_seed_same_output_different_seed_differs(nasal: Simulation) -> None:
    streamed = list(simulate(SimConfig(scene="nasal", size=SIZE, frames=10, seed=1)))
    for frame in reversed(streamed):  # random access gives the same frames as streaming
        ref = nasal.frame(frame.index)
        assert np.array_equal(frame.rgb, ref.rgb)
        assert np.array_equal(frame.depth_m, ref.depth_m)
        assert np.array_equal(frame.pose, ref.pose)
    other = Simulation(SimConfig(scene="nasal", size=SIZE, frames=10, seed=2))
    assert not np.allclose(other.poses, nasal.poses)
    assert not np.allclose(other.lumen.radius[:100], nasal.lumen.radius[:100])
    assert np.abs(other.frame(0).rgb.astype(int) - streamed[0].rgb.astype(int)).mean() > 5


def test_motion_is_endoscope_like() -> None:
    sim = Simulation(SimConfig(scene="colon", size=(16, 16), frames=600, seed=4))
    rel = relative_pose(sim.poses[:-1], sim.poses[1:])
    step_mm = 1000 * np.linalg.norm(rel[:, :3, 3], axis=1)
    step_deg = np.degrees(rotation_angle(rel[:, :3, :3]))
    assert step_mm.max() < 3.0 and step_deg.max() < 3.0
    assert np.median(step_mm) > 0.05  # it moves
    forward = np.einsum("ij,ij->i", rel[:, :3, 3], np.array([[0, 0, 1.0]]).repeat(len(rel), 0))
    assert (forward > 0).mean() > 0.5 and (forward < 0).any()  # mostly advances, also retracts
    # The tip stays inside: every pixel's ray hits the wall in front of it.
    for i in range(0, 600, 100):
        assert sim.depth(i).min() > 0.0005


def test_exact_flow_of_a_translated_plane() -> None:
    K = default_intrinsics(32, 24)
    depth = np.full((24, 32), 0.05)
    pose_j = np.eye(4)
    pose_j[:3, 3] = [0.002, -0.001, 0.0]  # camera j moved right and up: points move left, down
    flow, valid = exact_flow(depth, np.eye(4), pose_j, K)
    assert np.allclose(flow[..., 0], -K[0, 0] * 0.002 / 0.05, atol=1e-4)
    assert np.allclose(flow[..., 1], K[1, 1] * 0.001 / 0.05, atol=1e-4)
    cols = np.arange(32)[None, :] + flow[..., 0]
    rows = np.arange(24)[:, None] + flow[..., 1]
    assert np.array_equal(valid, (cols >= 0) & (cols <= 31) & (rows >= 0) & (rows <= 23))
    assert 0.5 < valid.mean() < 1.0
    zero, all_valid = exact_flow(depth, np.eye(4), np.eye(4), K)
    assert np.abs(zero).max() < 1e-6 and all_valid.all()


def test_exact_flow_marks_occlusion() -> None:
    K = default_intrinsics(32, 32)
    depth = np.full((32, 32), 0.05)
    blocker = depth.copy()
    blocker[:, :16] = 0.02  # something nearer covers the left half in frame j
    _, valid = exact_flow(depth, np.eye(4), np.eye(4), K, depth_j=blocker)
    assert not valid[:, :15].any() and valid[:, 17:].all()
    with pytest.raises(ValueError, match="depth_j"):
        exact_flow(depth, np.eye(4), np.eye(4), K, depth_j=blocker[:10])


def test_flow_warp_reproduces_the_earlier_frame() -> None:
    sim = Simulation(
        SimConfig(scene="colon", size=(96, 96), frames=6, seed=5, render=RenderOptions(specular=0))
    )
    stride = 2
    first, later = sim.frame(0).rgb.astype(np.float64), sim.frame(stride).rgb
    flow, valid = sim.flow(0, stride)
    assert valid.mean() > 0.5
    rows, cols = np.mgrid[0:96, 0:96].astype(np.float32)
    warped = cv2.remap(later, cols + flow[..., 0], rows + flow[..., 1], cv2.INTER_LINEAR)
    warp_error = np.abs(warped - first)[valid].mean()
    still_error = np.abs(later - first)[valid].mean()
    assert warp_error < 0.5 * still_error


def test_fov_mask_blacks_out_corners_and_invalidates_their_flow() -> None:
    sim = Simulation(
        SimConfig(scene="nasal", size=SIZE, frames=3, seed=2, render=RenderOptions(fov_mask=True))
    )
    frame = sim.frame(0)
    assert frame.rgb[0, 0].max() == 0 and frame.rgb[-1, -1].max() == 0
    assert frame.rgb[32, 32].max() > 0
    _, valid = sim.flow(0, 2)
    assert not valid[0, 0] and not valid[-1, -1]


def test_sensor_noise_is_deterministic_per_frame() -> None:
    config = SimConfig(
        scene="nasal",
        size=SIZE,
        frames=3,
        seed=3,
        render=RenderOptions(noise_sigma=4.0, blur_sigma_px=0.7),
    )
    a, b = Simulation(config), Simulation(config)
    assert np.array_equal(a.frame(2).rgb, b.frame(2).rgb)
    assert not np.array_equal(a.frame(1).rgb, a.frame(2).rgb)


def _render_in_child(sim: Simulation, queue: multiprocessing.Queue) -> None:
    queue.put(sim.frame(1).rgb)


def test_renders_in_a_forked_worker(nasal: Simulation) -> None:
    """A Simulation made before a fork (as DataLoader workers do) still renders in the child."""
    expected = nasal.frame(1).rgb  # the parent's ray-casting threads exist before the fork
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_render_in_child, args=(nasal, queue))
    child.start()
    rgb = queue.get(timeout=60)
    child.join(timeout=60)
    assert child.exitcode == 0
    assert np.array_equal(rgb, expected)
