"""The network's measured pair error (remote_core.pair_error): fitting and metadata."""

from __future__ import annotations

import numpy as np
import pytest

from remote_core.pair_error import (
    PairError,
    PairErrorError,
    SpanError,
    fit_pair_error,
    fit_span_errors,
)
from remote_core.tracker_options import TrackerOptions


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


def test_errors_at_longer_spans_are_interpolated_log_log_and_scaled_outside() -> None:
    base = np.array([1e-4, 1e-4, 2e-4, 3e-3, 3e-3, 1e-3])
    at_16 = base * np.array([2.0, 2.0, 8.0, 2.0, 2.0, 8.0])  # z grows as span^1.5, x as ^0.5
    error = PairError(tuple(base), 4, 100, "", (SpanError(16.0, tuple(at_16), 50),))
    np.testing.assert_allclose(error.variance(4.0), base**2)
    np.testing.assert_allclose(error.variance(16.0), at_16**2)
    # Halfway in log span (8 frames): the geometric mean of the two RMS.
    np.testing.assert_allclose(error.variance(8.0), base * at_16)
    np.testing.assert_allclose(error.variance(2.0), (base / 2) ** 2)  # below: linear
    np.testing.assert_allclose(error.variance(32.0), (2 * at_16) ** 2)  # above: linear
    assert PairError.from_metadata(error.to_metadata()) == error
    options = TrackerOptions(pair_error=error)
    assert "pair_error=100 pairs at k=4, 50 at 16.0 (default)" in options.describe()


def test_bad_span_entries_are_refused_by_name() -> None:
    rms = (1e-4,) * 6
    with pytest.raises(PairErrorError, match="must differ and exceed the stride 4"):
        PairError(rms, 4, 10, "", (SpanError(4.0, rms, 10),))
    with pytest.raises(PairErrorError, match="must differ and exceed the stride 4"):
        PairError(rms, 4, 10, "", (SpanError(8.0, rms, 10), SpanError(8.0, rms, 12)))
    with pytest.raises(PairErrorError, match=r"SpanError\.rms: expected 6 positive numbers"):
        SpanError(8.0, (1e-4,) * 5, 10)
    with pytest.raises(PairErrorError, match=r"'pair_error'.*'span'"):
        PairError.from_metadata(
            {"rms": list(rms), "stride": 4, "pairs": 3, "at_spans": [{"rms": list(rms)}]}
        )


def test_span_errors_come_in_bins_of_one_stride_scaled_to_the_bins_mean_span() -> None:
    rng = np.random.default_rng(5)
    spans = rng.integers(5, 17, 400).astype(float)
    truth = rng.normal(0.0, 1e-3, (400, 6))
    # An error proportional to the span squared: each bin's RMS follows its mean span.
    predicted = truth + rng.normal(0.0, 1.0, (400, 6)) * 1e-5 * spans[:, None] ** 2
    entries = fit_span_errors(predicted, truth, spans, 4, min_pairs=10)
    np.testing.assert_allclose([e.span for e in entries], [6.5, 10.5, 14.5], atol=0.5)
    assert sum(e.pairs for e in entries) == 400
    for entry in entries:
        assert 4 < entry.span <= 16
        np.testing.assert_allclose(entry.rms, 1e-5 * entry.span**2, rtol=0.3)
    few = fit_span_errors(predicted[:12], truth[:12], spans[:12], 4, min_pairs=10)
    assert few == ()  # 12 pairs over three bins: none has 10
    with pytest.raises(PairErrorError, match="3 spans for 400 pairs"):
        fit_span_errors(predicted, truth, spans[:3], 4)
