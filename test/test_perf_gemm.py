"""The bench's ceiling logic (remote_core.perf.gemm, bench.ceiling_figures), fed measured values:
the best of the probe's rounds with its spread, and no fraction above 1 of a measured ceiling.
No timing here: the probe itself is timed in test_perf_backends / test_bench_cli."""

from __future__ import annotations

import pytest

from remote_core.perf import gemm
from remote_core.perf.bench import ceiling_figures

# Five rounds of one script on a loaded 2-core EPYC (issue 22): fp32 only.
ROUNDS = [{"fp32": v, "bf16": None, "int8": None} for v in (58.6, 118.8, 97.2, 61.0, 103.4)]


def _ceiling(fp32: float, int8: float | None = None) -> dict:
    return {"threads": 2, "size": 1024, "rounds": 5, "fp32": fp32, "bf16": None, "int8": int8}


def test_the_best_round_is_kept_with_the_spread() -> None:
    best, spread = gemm.best_of_rounds(ROUNDS)
    assert best == {"fp32": 118.8, "bf16": None, "int8": None}
    assert spread == {"fp32": [58.6, 118.8]}
    # A precision measured in some rounds only (int8 refused once) keeps what was measured.
    mixed = [{"fp32": 50.0, "int8": 200.0}, {"fp32": 70.0, "int8": None}]
    best, spread = gemm.best_of_rounds(mixed)
    assert best == {"fp32": 70.0, "bf16": None, "int8": 200.0}
    assert spread == {"fp32": [50.0, 70.0], "int8": [200.0, 200.0]}
    with pytest.raises(ValueError, match="no probe rounds"):
        gemm.best_of_rounds([])
    with pytest.raises(ValueError, match="fp32 rates must be > 0"):
        gemm.best_of_rounds([{"fp32": 0.0}])


def test_a_pipeline_above_the_measured_ceiling_raises_it() -> None:
    assert gemm.settle_peak(118.8, 90.0) == (118.8, False)
    assert gemm.settle_peak(100.0, 108.9) == (108.9, True)
    with pytest.raises(ValueError, match="measured_peak > 0"):
        gemm.settle_peak(0.0, 1.0)


@pytest.mark.parametrize(
    ("ceiling", "precision", "pairs_per_s", "raised"),
    [
        (_ceiling(100.0), "fp32", 2.0, False),  # 40 of 100: within
        (_ceiling(100.0), "int8", 5.445, True),  # int8 on fp32's ceiling (no VNNI): 108.9
        (_ceiling(100.0, int8=400.0), "int8", 5.445, False),  # a native int8 ceiling
        (_ceiling(30.0), "fp32", 2.0, True),  # the probe came out low
    ],
)
def test_no_figure_exceeds_the_ceiling_it_is_divided_by(
    ceiling, precision, pairs_per_s, raised
) -> None:
    figures = ceiling_figures(ceiling, precision, 20.0, pairs_per_s, 30.0, 1.2)
    assert figures["peak_raised"] is raised
    assert 0 < figures["fraction_of_peak"] <= 1.0
    assert 0 < figures["baseline_fraction_of_fp32_peak"] <= 1.0
    achieved = 20.0 * pairs_per_s
    measured = ceiling[figures["peak_precision"]]
    assert figures["measured_peak_gflops"] == measured
    assert figures["peak_gflops"] == pytest.approx(max(measured, achieved), abs=0.05)
    if raised:
        assert figures["fraction_of_peak"] == 1.0
    else:
        assert figures["fraction_of_peak"] == pytest.approx(achieved / measured, abs=1e-4)


def test_the_baseline_and_an_fp32_pipeline_share_one_fp32_ceiling() -> None:
    # The baseline (36 GFLOP/s) beats the probe's 30: fp32's ceiling is 36 for both.
    figures = ceiling_figures(_ceiling(30.0), "fp32", 10.0, 2.0, 30.0, 1.2)
    assert figures["fp32_peak_gflops"] == pytest.approx(36.0)
    assert figures["baseline_fraction_of_fp32_peak"] == 1.0
    assert figures["fraction_of_peak"] == pytest.approx(20.0 / 36.0, abs=1e-4)
