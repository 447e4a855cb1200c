"""The fusion filter's algebra (remote_core.fusion): fast, no network."""

from __future__ import annotations

import math

import numpy as np
import pytest

from remote_core.fusion import (
    FusionSettings,
    MotionFilter,
    image_inflation,
    network_variance,
)
from remote_core.motion_prior import MotionPrior
from remote_core.pair_error import PairError

PRIOR = MotionPrior((0.0, 0.0, 6e-4), (0.0, 1e-3, 0.0), (1e-4,) * 3, (1e-3,) * 3, 4, 100)


def _filter(**settings) -> MotionFilter:
    return MotionFilter(PRIOR, settings=FusionSettings(**settings))


def test_the_first_pair_is_the_inverse_variance_mean_of_prior_and_network() -> None:
    motion_filter = _filter()
    prior, spread = motion_filter.predict(4.0)
    np.testing.assert_allclose(prior, PRIOR.mean)  # the anchor, before any pair
    z = PRIOR.mean + np.array([2e-4, 0, 0, 0, 0, 1e-3])
    r = np.full(6, 1e-8)
    fused = motion_filter.update(z, r, 4.0)
    # The innovations raise R where the miss exceeds what prior and head allow.
    expected_r = np.maximum(r, (19 * (spread + r) + (z - prior) ** 2) / 20 - spread)
    np.testing.assert_allclose(fused.network_variance, expected_r)
    r = expected_r
    expected = (prior / spread + z / r) / (1 / spread + 1 / r)
    np.testing.assert_allclose(fused.motion, expected)
    w = spread / (spread + r)
    np.testing.assert_allclose(fused.network_weight, w)
    # The published variance is the honest model's: the velocity starts at the training
    # spread on every axis, the rotation's with a stationary spread of the motion's.
    settings = motion_filter.settings
    a = np.repeat([settings.velocity_persistence, settings.rotation_persistence], 3)
    S = motion_filter.jitter(4.0)
    change = np.concatenate(
        [settings.velocity_change * S[:3], (1 - a[3:] ** 2) * PRIOR.std[3:] ** 2]
    )
    honest = a * a * PRIOR.std**2 + change + S
    np.testing.assert_allclose(fused.variance, (1 - w) ** 2 * honest + w**2 * r)
    # Where the honest model is the tuned one, that is the inverse-variance fusion's variance.
    np.testing.assert_allclose(fused.variance[:3], 1 / (1 / spread[:3] + 1 / r[:3]))


def test_the_published_variance_is_the_filters_when_its_model_is_the_honest_one() -> None:
    # Rotation persistence sqrt(0.9) makes the honest rotation Q (1 - a^2) spread^2 equal the
    # tuned 0.1 S; a motion spread equal to S starts both velocity variances alike.
    jitter = (2e-4, 2e-4, 2e-4, 3e-3, 3e-3, 3e-3)
    settings = FusionSettings(
        rotation_persistence=math.sqrt(0.9), default_jitter_std=jitter, default_motion_std=jitter
    )
    motion_filter = MotionFilter(None, 4, settings)
    rng = np.random.default_rng(5)
    for _ in range(12):
        z = rng.normal(0.0, 1.0, 6) * np.array(jitter)
        fused = motion_filter.update(z, np.square(jitter) * rng.uniform(0.5, 2.0, 6), 4.0)
        c, r = fused.prior_variance, fused.network_variance
        np.testing.assert_allclose(fused.variance, c * r / (c + r), rtol=1e-9)


@pytest.mark.parametrize("spans", [(4,), (4, 8, 2)], ids=["at_the_stride", "mixed_spans"])
def test_the_published_variance_is_calibrated_on_the_honest_model(spans) -> None:
    """Sequences drawn from the honest model (module docstring), the network's error known to
    the filter as its pair error: the normalised errors have unit variance on every axis, also
    where pairs span other than the reference stride (pairs in flight, dropped frames), whose
    motion, jitter and error scale with the span."""
    settings = FusionSettings()
    stride = 4
    spread = np.asarray(settings.default_motion_std)
    S = np.square(settings.default_jitter_std)
    a = np.repeat([settings.velocity_persistence, settings.rotation_persistence], 3)
    change = np.concatenate([settings.velocity_change * S[:3], (1 - a[3:] ** 2) * spread[3:] ** 2])
    error = PairError(tuple(0.7 * np.sqrt(S)), stride, 100)
    rng = np.random.default_rng(11)
    normalised = []
    for _ in range(400):
        motion_filter = MotionFilter(None, stride, settings, pair_error=error)
        velocity = rng.normal(0.0, spread)
        for pair in range(15):
            span = spans[pair % len(spans)]
            scale = span / stride
            velocity = a * velocity + rng.normal(0.0, np.sqrt(change))
            motion = scale * (velocity + rng.normal(0.0, np.sqrt(S)))
            z = motion + rng.normal(0.0, scale * np.asarray(error.rms))
            fused = motion_filter.update(z, None, float(span))
            normalised.append((fused.motion - motion) / np.sqrt(fused.variance))
    variance = np.mean(np.square(normalised), axis=0)
    assert np.all((variance > 0.85) & (variance < 1.15)), variance


def test_an_uninformative_network_yields_the_prior() -> None:
    motion_filter = _filter()
    rng = np.random.default_rng(0)
    for _ in range(30):
        noise = rng.normal(0.0, 1.0, 6)  # metres and radians: nonsense
        fused = motion_filter.update(PRIOR.mean + noise, np.full(6, 1e6), 4.0)
    np.testing.assert_allclose(fused.motion, PRIOR.mean, atol=1e-5)
    assert np.all(fused.network_weight < 1e-6)


def test_a_confident_network_wins() -> None:
    motion_filter = _filter()
    z = PRIOR.mean + PRIOR.std * np.array([1, -1, 1, 1, -1, 0])  # within the prior's spread
    fused = motion_filter.update(z, np.full(6, 1e-14), 4.0)
    np.testing.assert_allclose(fused.motion, z, atol=1e-9)


def test_an_overconfident_network_is_inflated_by_its_innovations() -> None:
    """The head claims 1e-10 m^2 but misses the prior by 1 cm every pair: the innovation test
    grows R until the prior carries the chain."""
    motion_filter = _filter()
    rng = np.random.default_rng(1)
    weights = []
    for _ in range(40):
        z = PRIOR.mean + rng.normal(0.0, 1e-2, 6)
        weights.append(motion_filter.update(z, np.full(6, 1e-10), 4.0).network_weight.max())
    assert weights[0] > 0.5 and max(weights[-5:]) < 0.05


def test_without_a_head_the_noise_is_estimated_online() -> None:
    good, bad = _filter(), _filter()
    rng = np.random.default_rng(2)
    for _ in range(40):
        truth = PRIOR.mean + rng.normal(0.0, 1.0, 6) * PRIOR.std
        fused_good = good.update(truth + rng.normal(0, 1e-7, 6), None, 4.0)
        fused_bad = bad.update(truth + rng.normal(0, 1e-1, 6), None, 4.0)
    assert fused_good.network_weight.min() > 0.6
    assert fused_bad.network_weight.max() < 0.01


def test_constant_velocity_is_learned_from_the_past() -> None:
    motion_filter = _filter(velocity_persistence=1.0, rotation_persistence=1.0)
    velocity = np.array([1e-3, 0, 5e-4, 0, 2e-3, 0])
    for _ in range(50):
        motion_filter.update(velocity, np.full(6, 1e-12), 4.0)
    # The velocity is learned through the pair-to-pair jitter S: to 1 % after 50 pairs.
    prior, _spread = motion_filter.predict(4.0)
    np.testing.assert_allclose(prior, velocity, rtol=0.01, atol=1e-9)
    # half the span, half the motion
    np.testing.assert_allclose(motion_filter.predict(2.0)[0], prior / 2, atol=1e-12)
    motion_filter.reset()
    np.testing.assert_allclose(motion_filter.predict(4.0)[0], PRIOR.mean)


def test_the_rotation_velocity_reverts_to_the_anchor_where_the_network_says_nothing() -> None:
    motion_filter = MotionFilter(None, reference_stride=4)
    velocity = np.array([1e-3, 0, 5e-4, 0, 2e-3, 0])
    for _ in range(50):
        motion_filter.update(velocity, np.full(6, 1e-12), 4.0)
    learnt = motion_filter.predict(4.0)[0]
    for _ in range(20):  # an uninformative network: its motion carries no weight
        motion_filter.update(velocity, np.full(6, 1e6), 4.0)
    prior = motion_filter.predict(4.0)[0]
    # The translation keeps its velocity; the rotation goes back to zero motion (0.8 ** 20).
    np.testing.assert_allclose(prior[:3], learnt[:3], rtol=1e-3)
    assert abs(prior[4]) < 0.02 * abs(learnt[4]) and abs(learnt[4]) > 0.3 * velocity[4]


def test_zero_motion_is_the_anchor_without_a_training_prior() -> None:
    motion_filter = MotionFilter(None, reference_stride=4)
    np.testing.assert_array_equal(motion_filter.predict(4.0)[0], np.zeros(6))
    std = np.sqrt(motion_filter.jitter(4.0))
    np.testing.assert_allclose(std, FusionSettings().default_jitter_std)


def test_image_inflation_and_network_variance() -> None:
    settings = FusionSettings(image_ratio_good=0.5, image_inflation_power=4.0)
    assert image_inflation(0.3, settings) == 1.0
    assert image_inflation(math.nan, settings) == 1.0
    assert image_inflation(1.0, settings) == pytest.approx(16.0)
    assert image_inflation(100.0, settings) == settings.max_inflation
    # Laplace b -> variance 2 b^2; log q's b doubles for the rotation vector.
    variance = network_variance(np.log([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3]))
    np.testing.assert_allclose(variance, [2e-6] * 3 + [8e-6] * 3)


def test_bad_input_is_refused_by_name() -> None:
    motion_filter = _filter()
    with pytest.raises(ValueError, match="network_motion"):
        motion_filter.update(np.full(6, np.nan), None, 4.0)
    with pytest.raises(ValueError, match="network_variance"):
        motion_filter.update(np.zeros(6), np.zeros(6), 4.0)
    with pytest.raises(ValueError, match="velocity_persistence"):
        FusionSettings(velocity_persistence=2.0)
