"""`make demo` (remote_ros.demo) end to end on a short sequence: simulate and convert, then
tracker_node, pose_recorder and bag_player as separate processes over real DDS, then scoring."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FRAMES, STRIDE = 41, 4


@pytest.mark.slow
@pytest.mark.e2e
def test_the_demo_tracks_a_short_sequence_over_dds_and_scores_it(tmp_path: Path) -> None:
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        default_checkpoint()
    except MissingAssetError as exc:
        pytest.skip(str(exc))
    out = tmp_path / "demo"
    done = subprocess.run(
        [sys.executable, "-m", "remote_ros.demo", "--out", str(out), "--frames", str(FRAMES),
         "--size", "64", "64", "--rate", "0.5", "--backend", "torch"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "protocol paper" in done.stdout and "ATE (cm)" in done.stdout

    estimate = np.loadtxt(out / "estimate.tum", ndmin=2)
    truth = np.loadtxt(out / "ground_truth.tum", ndmin=2)
    keyframes = 1 + (FRAMES - 1) // STRIDE
    assert keyframes / 2 <= len(estimate) <= keyframes
    np.testing.assert_array_equal(estimate[:, 0], truth[:, 0])
    assert np.all(np.isfinite(estimate))
    np.testing.assert_allclose(np.linalg.norm(estimate[:, 4:], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(estimate[0, 1:], truth[0, 1:], atol=1e-9)  # the initial pose

    metrics = json.loads((out / "metrics.json").read_text())
    assert all(math.isfinite(metrics[m]["mean"]) for m in ("ATE", "RTE", "ROT", "DE", "CE"))
    diagnostics = json.loads((out / "diagnostics.json").read_text())
    assert int(diagnostics["published"]) == len(estimate)
    assert diagnostics["errors"] == "0" and diagnostics["bad"] == "0"
    # The rates and latencies are the last tracking interval's, not the idle end's.
    assert float(diagnostics["pose_fps"]) > 0 and float(diagnostics["latency_ms_mean"]) > 0
    assert (out / "table.txt").read_text().startswith("demo: tracker_node over DDS")
    assert {p.name for p in out.glob("*.png")} >= {"errors.png", "trajectory_3d.png"}
    timing = json.loads((out / "timing.json").read_text())
    # The watch subscribes best effort (it must match any publisher): it may miss an image.
    assert 0 < timing["images"] <= FRAMES and timing["frame_stride"] == STRIDE
    assert timing["keyframes"] == math.ceil(timing["images"] / STRIDE)
    assert 0 < timing["poses"] <= len(estimate)
    assert 0 < timing["latency_ms_median"] <= timing["latency_ms_p90"]
    assert "real time at rate 0.5: " in done.stdout and "keyframes dropped" in done.stdout
