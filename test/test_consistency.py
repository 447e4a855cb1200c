"""Label-free checks (remote_core.consistency): the image check and self-consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from remote_core.consistency import (
    CheckHistory,
    composition_disagreement,
    default_intrinsics,
    flow_explanation_ratio,
    scale_intrinsics,
)
from remote_core.motion_prior import motion_to_pose

SIZE = 64


def _flow_of(motion: np.ndarray, K: np.ndarray, seed: int = 0) -> np.ndarray:
    """The exact flow [H, W, 2] of a rigid scene of random depth (2-6 cm) under ``motion``."""
    rng = np.random.default_rng(seed)
    depth = 0.02 + 0.04 * rng.random((SIZE, SIZE))
    rows, cols = np.mgrid[0:SIZE, 0:SIZE]
    pixels = np.stack([cols, rows, np.ones_like(cols)], axis=-1).reshape(-1, 3).astype(float)
    points = (pixels @ np.linalg.inv(K).T) * depth.reshape(-1, 1)
    T = motion_to_pose(motion)
    in_b = (points - T[:3, 3]) @ T[:3, :3]  # R^T (X - t)
    projected = in_b @ K.T
    end = projected[:, :2] / projected[:, 2:3]
    return (end - pixels[:, :2]).reshape(SIZE, SIZE, 2)


K = default_intrinsics(SIZE, SIZE)
TRUE = np.array([2e-4, -1e-4, 8e-4, 0.004, -0.003, 0.002])


def test_the_true_motion_explains_the_flow_and_a_wrong_one_does_not() -> None:
    flow = _flow_of(TRUE, K)
    assert flow_explanation_ratio(flow, motion_to_pose(TRUE), K) < 1e-6
    # Any scale of the translation explains it as well (depth is unknown), not its direction.
    assert flow_explanation_ratio(flow, motion_to_pose(TRUE * [3, 3, 3, 1, 1, 1]), K) < 1e-6
    sideways = TRUE.copy()
    sideways[:3] = [8e-4, 2e-4, -1e-4]
    assert flow_explanation_ratio(flow, motion_to_pose(sideways), K) > 0.3
    wrong_rotation = TRUE.copy()
    wrong_rotation[3:] = -TRUE[3:]
    assert flow_explanation_ratio(flow, motion_to_pose(wrong_rotation), K) > 0.3
    assert flow_explanation_ratio(flow, np.eye(4), K) == pytest.approx(1.0)


def test_noise_flow_is_not_explained() -> None:
    rng = np.random.default_rng(4)
    noise = rng.normal(0.0, 1.0, (SIZE, SIZE, 2))
    assert flow_explanation_ratio(noise, motion_to_pose(TRUE), K) > 0.5


def test_the_valid_mask_and_degenerate_cases() -> None:
    flow = _flow_of(TRUE, K)
    mask = np.zeros((SIZE, SIZE), bool)
    assert math.isnan(flow_explanation_ratio(flow, motion_to_pose(TRUE), K, mask))
    assert math.isnan(flow_explanation_ratio(np.zeros_like(flow), motion_to_pose(TRUE), K))
    # Rotation only: the residual is the derotated flow itself.
    rotation = np.r_[0, 0, 0, TRUE[3:]]
    assert flow_explanation_ratio(_flow_of(rotation, K), motion_to_pose(rotation), K) < 1e-6
    with pytest.raises(ValueError, match="flow"):
        flow_explanation_ratio(flow[..., 0], np.eye(4), K)


def test_scale_intrinsics_to_the_network_input() -> None:
    native = np.array([[1000.0, 0, 959.5], [0, 1000.0, 539.5], [0, 0, 1]])
    scaled = scale_intrinsics(native, (1080, 1920), (420, 0, 1080, 1080), (128, 128))
    np.testing.assert_allclose(scaled[0, 0], 1000 * 128 / 1080)
    np.testing.assert_allclose(scaled[:2, 2], [63.5, 63.5])


def test_composition_disagreement() -> None:
    first, second = motion_to_pose(TRUE), motion_to_pose(TRUE * 1.1)
    translation, rotation = composition_disagreement(first, second, first @ second)
    assert translation == pytest.approx(0.0, abs=1e-12) and rotation == pytest.approx(0, abs=1e-6)
    direct = first @ second
    direct[:3, 3] *= 1.2
    translation, _ = composition_disagreement(first, second, direct)
    assert translation == pytest.approx(0.2 / 1.2)


def test_history_summary() -> None:
    history = CheckHistory(size=3)
    for ratio in (0.1, 0.2, 0.9, 0.3):
        history.add(ratio, (0.2, 0.01))
    history.add(math.nan, None)
    summary = history.summary()
    assert summary["image_ratio_median"] == pytest.approx(0.3)  # the last three
    assert summary["image_ratio_pairs"] == 3 and summary["consistency_pairs"] == 3
    history.clear()
    assert math.isnan(history.summary()["image_ratio_median"])
