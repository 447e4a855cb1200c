"""The chained pose's covariance (remote_core.pose_covariance) and its calibration
(remote_core.covariance_calibration): Monte Carlo against sampled chains, fast, no network."""

from __future__ import annotations

import numpy as np
import pytest

from remote_core.covariance_calibration import (
    CalibrationError,
    CalibrationPair,
    CovarianceCalibration,
    fit_covariance_calibration,
    pair_normalised_error_variance,
    pose_normalised_error_variance,
)
from remote_core.motion_prior import motion_to_pose, pose_to_motion
from remote_core.pose_covariance import PoseCovariance, persistence

MOTION = np.array([0.01, 0.0, 0.02, 0.0, 0.1, 0.05])
VARIANCE = np.array([1e-6, 4e-6, 1e-6, 1e-4, 4e-4, 1e-4])


def _sampled_chains(
    rng: np.random.Generator, pairs: int, count: int, tau: float, span: float = 4.0
) -> tuple[np.ndarray, list[np.ndarray]]:
    """``count`` chains of ``pairs`` pairs of MOTION whose errors (std sqrt(VARIANCE)) follow
    the model's autoregression with ``tau``: the nominal end pose and each chain's poses."""
    phi = persistence(span, tau)
    b = rng.normal(size=(count, 6))
    pose = np.broadcast_to(np.eye(4), (count, 4, 4))
    poses = []
    for _ in range(pairs):
        b = phi * b + np.sqrt(1 - phi * phi) * rng.normal(size=(count, 6))
        pose = pose @ motion_to_pose(MOTION) @ motion_to_pose(np.sqrt(VARIANCE) * b)
        poses.append(pose)
    return motion_to_pose(MOTION), poses


@pytest.mark.parametrize("tau", [0.0, 40.0])
def test_the_covariance_follows_sampled_chains(tau: float) -> None:
    """Monte Carlo: pair errors drawn from the model (independent at tau 0, persisting over
    40 frames at tau 40), chained; the end pose's spread as a body-frame perturbation matches
    the carried covariance."""
    rng = np.random.default_rng(3)
    covariance = PoseCovariance.start(tau)
    nominal = np.eye(4)
    for _ in range(6):
        covariance = covariance.after_pair(motion_to_pose(MOTION), VARIANCE, 4.0)
        nominal = nominal @ motion_to_pose(MOTION)
    _step, poses = _sampled_chains(rng, 6, 4000, tau)
    sampled = np.cov(pose_to_motion(np.linalg.inv(nominal) @ poses[-1]).T)
    np.testing.assert_allclose(np.diag(sampled), np.diag(covariance.pose), rtol=0.12)


def test_persisting_errors_widen_the_chain_and_leave_one_pair_alone() -> None:
    one = PoseCovariance.start(100.0).after_pair(np.eye(4), VARIANCE, 4.0)
    np.testing.assert_allclose(np.diag(one.pose), VARIANCE)
    independent, correlated = PoseCovariance.start(0.0), PoseCovariance.start(100.0)
    for _ in range(10):
        independent = independent.after_pair(np.eye(4), VARIANCE, 4.0)
        correlated = correlated.after_pair(np.eye(4), VARIANCE, 4.0)
    np.testing.assert_allclose(np.diag(independent.pose), 10 * VARIANCE)
    phi = persistence(4.0, 100.0)[0]
    # Ten unit-variance errors with correlation phi^|i-j|: their sum's variance.
    lags = np.abs(np.subtract.outer(np.arange(10), np.arange(10)))
    np.testing.assert_allclose(np.diag(correlated.pose), np.sum(phi**lags) * VARIANCE)
    grown = correlated.after_gap(np.ones(6))
    np.testing.assert_allclose(np.diag(grown.pose), np.diag(correlated.pose) + 1)
    with pytest.raises(ValueError, match="correlation_frames"):
        PoseCovariance.start(-1.0)


def _labelled(rng: np.random.Generator, tau: float, inflate: np.ndarray, sequences: int):
    """Sequences of 12 pairs whose real errors are ``inflate`` x the published std and persist
    over ``tau`` frames: what a miscalibrated filter publishes, with the truth known."""
    _step, poses = _sampled_chains(rng, 12, sequences, tau)
    nominal = [np.linalg.matrix_power(motion_to_pose(MOTION), n + 1) for n in range(12)]
    truth = np.stack(poses, axis=1)  # [sequence, pair, 4, 4]
    before = np.concatenate([np.broadcast_to(np.eye(4), (sequences, 1, 4, 4)), truth[:, :-1]], 1)
    pair_error = MOTION - pose_to_motion(np.linalg.inv(before) @ truth)
    pose_error = pose_to_motion(np.linalg.inv(np.stack(nominal)) @ truth)
    return [
        [
            CalibrationPair(
                motion_to_pose(MOTION), VARIANCE / inflate, 4.0, pair_error[s, n], pose_error[s, n]
            )
            for n in range(12)
        ]
        for s in range(sequences)
    ]


def test_the_fit_recovers_the_scale_and_calibrates_held_out_chains() -> None:
    """Errors drawn 0.25-4x wider than published and persisting over 30 frames: the fit finds
    the scale; on chains drawn afresh the calibrated poses' normalised errors have unit
    variance where the uncalibrated ones are 2x off or more; errors that do not persist get
    no correlation."""
    inflate = np.array([4.0, 0.25, 1.0, 2.0, 1.0, 0.5])
    grid = (0.0, 4.0, 8.0, 15.0, 30.0, 60.0, 120.0, 240.0)
    fitted = _labelled(np.random.default_rng(5), 30.0, inflate, 120)
    calibration = fit_covariance_calibration(fitted, source="drawn", grid=grid, rounds=1)
    np.testing.assert_allclose(calibration.scale, inflate, rtol=0.25)
    assert 8.0 <= float(np.median(calibration.correlation_frames)) <= 120.0
    assert calibration.pairs == 1440 and calibration.sequences == 120
    held_out = _labelled(np.random.default_rng(6), 30.0, inflate, 120)
    pairs = pair_normalised_error_variance(held_out, calibration.scale)
    poses = pose_normalised_error_variance(
        held_out, calibration.scale, calibration.correlation_frames
    )
    np.testing.assert_allclose(pairs, 1.0, rtol=0.25)
    np.testing.assert_allclose(poses, 1.0, rtol=0.4)
    uncorrected = pose_normalised_error_variance(held_out)
    assert np.all(uncorrected[inflate >= 1] > 2.0), uncorrected
    independent = _labelled(np.random.default_rng(7), 0.0, np.ones(6), 120)
    fitted_independent = fit_covariance_calibration(independent, grid=grid, rounds=1)
    assert float(np.median(fitted_independent.correlation_frames)) <= 4.0


def test_the_calibration_round_trips_and_bad_entries_are_named() -> None:
    calibration = CovarianceCalibration((1.0, 2.0, 3.0, 0.5, 0.5, 1.0), (64.0,) * 6, 100, 8, "x")
    assert CovarianceCalibration.from_metadata(calibration.to_metadata()) == calibration
    with pytest.raises(CalibrationError, match="lacks \\['correlation_frames'\\]"):
        CovarianceCalibration.from_metadata({"scale": [1] * 6, "pairs": 1, "sequences": 1})
    with pytest.raises(CalibrationError, match="scale: expected 6 positive"):
        CovarianceCalibration.from_metadata(
            {"scale": [1, 1, 0, 1, 1, 1], "correlation_frames": 0, "pairs": 1, "sequences": 1}
        )
    with pytest.raises(CalibrationError, match="correlation_frames: expected 6 numbers >= 0"):
        CovarianceCalibration((1.0,) * 6, (4.0, -2.0, 1.0, 1.0, 1.0, 1.0), 1, 1)
    with pytest.raises(CalibrationError, match="at least 2 pairs"):
        fit_covariance_calibration([[]])
