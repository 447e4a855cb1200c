"""The network's measured pair error (remote_core.pair_error): fitting and metadata."""

from __future__ import annotations

import numpy as np
import pytest

from remote_core.pair_error import PairError, PairErrorError, fit_pair_error


def test_the_fit_is_the_rms_per_component() -> None:
    rng = np.random.default_rng(3)
    truth = rng.normal(0.0, 1e-3, (500, 6))
    scale = np.array([1e-4, 2e-4, 3e-4, 4e-3, 5e-3, 6e-3])
    predicted = truth + rng.normal(0.0, 1.0, (500, 6)) * scale
    error = fit_pair_error(predicted, truth, 4, source="test")
    np.testing.assert_allclose(error.rms, scale, rtol=0.1)
    exact = np.sqrt(np.mean((predicted - truth) ** 2, axis=0))
    np.testing.assert_allclose(error.rms, exact)
    assert (error.stride, error.pairs, error.source) == (4, 500, "test")
    # The variance scales with the pair's span as the motion does.
    np.testing.assert_allclose(error.variance(8.0), 4.0 * exact**2)


def test_a_perfect_component_still_gets_a_floor() -> None:
    truth = np.zeros((3, 6))
    predicted = truth.copy()
    predicted[:, 2] = 1e-3
    error = fit_pair_error(predicted, truth, 4)
    assert min(error.rms) == pytest.approx(1e-9) and error.rms[2] == pytest.approx(1e-3)


def test_metadata_round_trip_and_bad_entries_name_the_field() -> None:
    error = PairError((1e-4, 1e-4, 2e-4, 5e-3, 3e-3, 3e-3), 4, 168, "sim seeds")
    assert PairError.from_metadata(error.to_metadata()) == error
    with pytest.raises(PairErrorError, match="'pair_error': expected a mapping, got list"):
        PairError.from_metadata([1, 2])
    with pytest.raises(PairErrorError, match=r"lacks \['stride'\]"):
        PairError.from_metadata({"rms": [1e-4] * 6, "pairs": 3})
    with pytest.raises(PairErrorError, match="6 positive numbers"):
        PairError.from_metadata({"rms": [1e-4] * 5 + [-1.0], "stride": 4, "pairs": 3})
    with pytest.raises(PairErrorError, match="stride and pairs must be >= 1"):
        PairError.from_metadata({"rms": [1e-4] * 6, "stride": 0, "pairs": 3})


def test_the_fit_refuses_arrays_that_are_not_pair_motions() -> None:
    with pytest.raises(PairErrorError, match=r"two \[N, 6\] arrays"):
        fit_pair_error(np.zeros((4, 3)), np.zeros((4, 3)), 4)
    with pytest.raises(PairErrorError, match="at least 2 pairs"):
        fit_pair_error(np.zeros((1, 6)), np.zeros((1, 6)), 4)
