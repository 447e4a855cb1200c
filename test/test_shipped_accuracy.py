"""The shipped checkpoint against "no motion" on held-out simulated sequences.

No other test would notice a broken checkpoint or a preprocessing regression (crop, input size,
stride, flow weights): these track held-out simulator seeds (never used by training or
validation; docs/results.md) with the shipped file and its own options, as `remote evaluate`
does, and require it to stay within 1.2x of the ratios to holding the initial pose that it
gives today. The default set tracks one short colon sequence; the slow set two long ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from remote_core.evaluate import held_still, track_sequence
from remote_core.tracker_options import load_tracker
from remote_core.train.sources import simulate_sequence
from remote_ros.assets import default_checkpoint

# Ratios of the means (model / no motion; ATE, RTE, ROT) the shipped checkpoint gave on
# 2026-12-22 (`python` of `_ratios(spec)` below, one torch thread): the bounds are 1.2x these.
MARGIN = 1.2
SHORT = ("sim:3320:48:colon:128x128", (0.678, 0.661, 0.861))
HELD_OUT = (
    ("sim:3300:180:nasal:160x160:random", (0.534, 0.392, 1.019)),
    ("sim:3310:180:colon:160x160", (0.127, 0.282, 0.465)),
)


def _ratios(spec: str) -> dict[str, float]:
    """The shipped checkpoint's mean ATE, RTE and ROT on ``spec`` over those of no motion: the
    network's own chain (fusion off), what the bounds were measured on and docs/results.md's
    held-out tables give; the fused chain's floor is test_fusion_sim.py's."""
    seq = simulate_sequence(spec)
    loaded = load_tracker(default_checkpoint(), initial_pose=seq.poses[0], fusion=False)
    trajectory = track_sequence(loaded.tracker, seq)
    assert np.all(np.isfinite(trajectory.estimate))
    model = trajectory.metrics("paper")
    still = held_still(trajectory).metrics("paper")
    return {k: model[k]["mean"] / still[k]["mean"] for k in ("ATE", "RTE", "ROT")}


def _assert_within(ratios: dict[str, float], measured: tuple[float, float, float]) -> None:
    bounds = dict(zip(("ATE", "RTE", "ROT"), (MARGIN * m for m in measured), strict=True))
    assert all(ratios[k] <= bounds[k] for k in bounds), (ratios, bounds)


def test_shipped_checkpoint_beats_no_motion_on_a_short_colon_sequence(one_torch_thread) -> None:
    _assert_within(_ratios(SHORT[0]), SHORT[1])


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.parametrize(("spec", "measured"), HELD_OUT)
def test_shipped_checkpoint_beats_no_motion(spec: str, measured, one_torch_thread) -> None:
    _assert_within(_ratios(spec), measured)
