"""MotionPrior: fit, metadata round trip, motion <-> pose."""

from __future__ import annotations

import numpy as np
import pytest

from remote_core.geometry import make_pose, quat_exp, quat_to_rot
from remote_core.motion_prior import (
    MotionPrior,
    MotionPriorError,
    fit_motion_prior,
    fit_sequences_prior,
    motion_to_pose,
    pose_to_motion,
    prior_from_metadata,
)


def _pose(t, rotvec):
    return make_pose(quat_to_rot(quat_exp(0.5 * np.asarray(rotvec))), t)


def test_motion_round_trip():
    rng = np.random.default_rng(0)
    motion = np.concatenate([rng.normal(0, 1e-3, (5, 3)), rng.normal(0, 0.05, (5, 3))], axis=1)
    np.testing.assert_allclose(pose_to_motion(motion_to_pose(motion)), motion, atol=1e-12)
    # rotation vector is axis times the full angle
    assert pose_to_motion(_pose([0, 0, 0], [0, 0, 0.3]))[5] == pytest.approx(0.3)


def test_fit_mean_and_spread():
    rng = np.random.default_rng(1)
    t = rng.normal([0.0, 0.0, 5e-4], 1e-4, (400, 3))
    r = rng.normal([0.0, 2e-3, 0.0], 1e-3, (400, 3))
    prior = fit_motion_prior(np.stack([_pose(a, b) for a, b in zip(t, r, strict=True)]), stride=4)
    np.testing.assert_allclose(prior.mean, np.r_[t.mean(0), r.mean(0)], atol=1e-9)
    np.testing.assert_allclose(prior.std, np.r_[t.std(0), r.std(0)], rtol=1e-6)
    assert prior.pairs == 400 and prior.stride == 4
    # constant velocity at twice the stride is twice the motion
    np.testing.assert_allclose(pose_to_motion(prior.relative_pose(8)), 2 * prior.mean, atol=1e-12)


def test_metadata_round_trip_and_errors():
    prior = MotionPrior((0, 0, 1e-3), (0, 0, 0), (1e-4,) * 3, (1e-3,) * 3, 4, 10, "sim")
    assert MotionPrior.from_metadata(prior.to_metadata()) == prior
    assert prior_from_metadata({"motion_prior": prior.to_metadata()}) == prior
    assert prior_from_metadata({}) is None
    broken = prior.to_metadata() | {"translation_m": [0, 0]}
    with pytest.raises(MotionPriorError, match="translation_m"):
        MotionPrior.from_metadata(broken)
    with pytest.raises(MotionPriorError, match="lacks"):
        MotionPrior.from_metadata({"stride": 4})
    with pytest.raises(MotionPriorError, match="N >= 1"):
        fit_motion_prior(np.zeros((0, 4, 4)), 4)


def test_fit_sequences_skips_invalid_ends():
    class Seq:
        poses = np.stack([_pose([0, 0, 1e-3 * i], [0, 0, 0]) for i in range(10)])
        valid = np.array([True] * 9 + [False])

    prior = fit_sequences_prior([Seq()], stride=2)
    assert prior.pairs == 7
    assert prior.translation_m[2] == pytest.approx(2e-3)


def test_jitter_is_the_pair_to_pair_change_not_the_spread_across_sequences() -> None:
    class Seq:
        def __init__(self, speed: float) -> None:
            self.poses = np.stack([_pose([0, 0, speed * i], [0, 0, 0]) for i in range(12)])
            self.valid = np.ones(12, bool)

    prior = fit_sequences_prior([Seq(1e-3), Seq(3e-3)], stride=2)
    assert prior.translation_std_m[2] == pytest.approx(2e-3)  # across the two speeds
    np.testing.assert_allclose(prior.jitter_std, 0.0, atol=1e-12)  # each one is constant
    assert MotionPrior.from_metadata(prior.to_metadata()) == prior
