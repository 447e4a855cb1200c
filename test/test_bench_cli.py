"""`remote bench` and its harness: timing statistics, peak memory, stages, the naive baseline,
the node-overhead measurement through real rclpy messages, and the JSON report.

Speed targets are not asserted here (they are what the benchmark measures on a quiet machine,
docs/benchmarks.md); these tests check that every figure is measured and reported consistently.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

import remote_ros.assets
from remote_core.frames import prepare_frame
from remote_core.geometry import vec_to_pose
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_core.perf import bench
from remote_core.perf.bench import bench_model
from remote_core.perf.stages import STAGES, naive_pair, stage_calls
from remote_core.perf.timing import Timing, measure, merge, peak_rss_bytes, reset_peak_rss
from remote_core.tracker import Tracker
from remote_ros.cli import main
from remote_ros.node_bench import node_overhead

SIZE = 64


@pytest.fixture(scope="module")
def model() -> Iterator[torch.nn.Module]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield build_model(get_config("remote", input_size=(SIZE, SIZE))).eval()
    torch.set_num_threads(threads)


def frames(count: int = 2, height: int = 80, width: int = 96) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(20, 230, size=(height, width, 3), dtype=np.uint8) for _ in range(count)]


def test_timing_order_statistics_and_merge() -> None:
    timing = Timing(wall_s=(0.01, 0.02, 0.03, 0.04, 0.10), cpu_s=(0.01,) * 5)
    assert timing.median_ms == pytest.approx(30.0)
    assert timing.p90_ms == pytest.approx(76.0)  # linear interpolation between 40 and 100
    assert timing.min_ms == pytest.approx(10.0)
    assert timing.per_s == pytest.approx(1 / 0.03)
    both = merge([timing, Timing((0.5,), (0.2,))])
    assert len(both.wall_s) == 6 and both.median_ms == pytest.approx(35.0)
    assert both.to_dict()["samples"] == 6


def test_measure_runs_warmup_then_repeats_and_counts_cpu_time() -> None:
    calls = []
    timing = measure(lambda: calls.append(sum(range(200_000))), repeats=4, warmup=2)
    assert len(calls) == 6 and len(timing.wall_s) == 4
    assert all(c > 0 for c in timing.cpu_s) and all(w > 0 for w in timing.wall_s)
    with pytest.raises(ValueError, match="repeats"):
        measure(lambda: None, repeats=0)


def test_peak_rss_sees_an_allocation_and_resets() -> None:
    if not reset_peak_rss():
        pytest.skip("this kernel does not let a process reset its peak RSS")
    start = peak_rss_bytes()
    block = np.ones(64 * 1024 * 1024, dtype=np.uint8)  # touched: resident
    assert peak_rss_bytes() >= start + 60 * 1024 * 1024
    del block
    assert reset_peak_rss()
    assert peak_rss_bytes() < start + 60 * 1024 * 1024


def test_every_stage_runs_on_fp32_and_bf16_networks(model) -> None:
    from remote_core.perf.inference import prepare_for_inference

    prev, cur = frames()
    for precision in ("fp32", "bf16"):
        net, _ = prepare_for_inference(model, precision)
        calls = stage_calls(net, prev, cur, torch.device("cpu"))
        assert tuple(calls) == STAGES
        with torch.inference_mode():
            results = {name: call() for name, call in calls.items()}
        assert results["preprocess"].shape == (1, 3, SIZE, SIZE)
        assert results["flow_decode"].shape == (1, 2, SIZE, SIZE)
        assert results["shared_extractor"].shape == (1, 192, SIZE // 8, SIZE // 8)
        assert results["pose_decoder"].shape == (1, 7)
        assert results["chaining"].shape == (4, 4)


def test_stages_of_a_variant_without_flow_leave_the_flow_out() -> None:
    net = build_model(get_config("remote-SC", input_size=(SIZE, SIZE))).eval()
    calls = stage_calls(net, *frames(), torch.device("cpu"))
    assert "flow_decode" not in calls and "joint_extractor" in calls
    with torch.inference_mode():
        assert calls["pose_decoder"]().shape == (1, 7)


def test_naive_pair_is_the_fp32_forward_chained(model) -> None:
    prev, cur = frames()
    start = np.diag([1.0, 1.0, 1.0, 1.0])
    start[:3, 3] = [0.1, 0.2, 0.3]
    pose = naive_pair(model, start, prev, cur, torch.device("cpu"))
    tensors = [torch.from_numpy(prepare_frame(f, (SIZE, SIZE)))[None] for f in (prev, cur)]
    with torch.no_grad():
        vector = model(*tensors)[0].double().numpy()
    np.testing.assert_allclose(pose, start @ vec_to_pose(vector), atol=1e-9)


def test_bench_model_resizes_a_checkpoint_with_its_weights(tmp_path, model) -> None:
    path = tmp_path / "net.pt"
    save_checkpoint(path, model, {"note": "test"})
    resized, source, metadata = bench_model(path, (96, 128))
    assert source == str(path) and resized.config.input_size == (96, 128)
    assert metadata["note"] == "test"
    assert all(
        torch.equal(a, b)
        for a, b in zip(resized.state_dict().values(), model.state_dict().values(), strict=True)
    )
    random_net, source, metadata = bench_model(None, (SIZE, SIZE))
    assert source.startswith("random init") and random_net.config.name == "remote"
    assert metadata == {}


PAIR_DELAY_S = 0.05


def test_the_workers_figure_times_every_timed_pair_and_only_counts_those(
    model, monkeypatch
) -> None:
    """Each pair head made PAIR_DELAY_S slower (a sleep: the GIL is free, so two workers can
    overlap two) and its start and end recorded: the timed window holds every timed pair, from
    the first one's start to the last one's end, and the report counts the pairs timed."""
    tracker = Tracker(model, frame_stride=2, frame_period_ns=bench.FRAME_PERIOD_NS)
    net_class = type(tracker.model)
    pair_head = net_class.pair_head_detailed  # what the pair workers run (pose, flow, scale)
    calls: list[tuple[int, float, float]] = []  # (thread, start, end) in perf_counter seconds
    lock = threading.Lock()

    def slow_pair_head(self, *args, **kwargs):
        began = time.perf_counter()
        time.sleep(PAIR_DELAY_S)
        result = pair_head(self, *args, **kwargs)
        with lock:
            calls.append((threading.get_ident(), began, time.perf_counter()))
        return result

    monkeypatch.setattr(net_class, "pair_head_detailed", slow_pair_head)
    result = bench._workers_rate(tracker, frames(3), workers=2, pairs=6, warmup=1)
    assert (result["workers"], result["pairs"]) == (2, 6)
    assert len(calls) == (1 + 2) + 6  # warm-up stream (warmup + workers pairs), then the timed
    timed = sorted(calls, key=lambda call: call[1])[-6:]
    assert len({thread for thread, _, _ in timed}) == 2  # the pairs ran on both workers
    span_s = max(end for _, _, end in timed) - min(start for _, start, _ in timed)
    assert span_s >= 3 * PAIR_DELAY_S  # 6 pairs, at most 2 at a time
    assert result["wall_s"] >= span_s - 1e-3, (result, span_s)  # 1e-3: the report's rounding
    assert result["pairs_per_s"] <= 6 / span_s * 1.01, (result, span_s)


def test_node_overhead_times_receive_and_publish_through_rclpy() -> None:
    result = node_overhead(
        frames(1, 120, 160)[0], frame_stride=4, path_length=50, repeats=3, warmup=1
    )
    assert result["frame_hw"] == [120, 160] and result["path_length"] == 50
    receive, publish = result["receive_per_frame"], result["publish_per_pair"]
    alone = result["publish_per_pair_no_path"]
    assert receive["samples"] == publish["samples"] == alone["samples"] == 3
    assert result["overhead_per_pair_ms"] == pytest.approx(
        4 * receive["median_ms"] + publish["median_ms"], abs=3e-3
    )
    assert result["overhead_per_pair_no_path_ms"] == pytest.approx(
        4 * receive["median_ms"] + alone["median_ms"], abs=3e-3
    )


def test_remote_bench_quick_reports_every_figure(tmp_path, capsys) -> None:
    out = tmp_path / "bench" / "result.json"
    began = time.monotonic()
    code = main(
        [
            "bench",
            "--quick",
            "--size",
            str(SIZE),
            str(SIZE),
            "--threads",
            "1",
            "--backend",
            "torch",
            "--frame-stride",
            "2",
            "--workers",
            "2",
            "--json",
            str(out),
        ]
    )
    took_s = time.monotonic() - began
    assert code == 0
    result = json.loads(out.read_text())
    workers = result["workers"]
    assert workers["workers"] == 2 and workers["pairs"] == 8
    assert 0 < workers["wall_s"] < took_s  # a part of this run (its timing: the test above)
    assert workers["speedup"] == pytest.approx(
        workers["pairs_per_s"] / result["baseline_pairs_per_s"], rel=1e-2
    )
    assert result["pairs_per_s"] > 0 and result["baseline_pairs_per_s"] > 0
    assert result["speedup"] == pytest.approx(
        result["pairs_per_s"] / result["baseline_pairs_per_s"], rel=1e-2
    )
    pipeline = result["pipeline"]
    assert pipeline["input_size_hw"] == [SIZE, SIZE] and pipeline["threads"] == 1
    probe = result["baseline"]["thread_probe"]  # the baseline runs at its faster count
    assert "1" in probe and result["baseline"]["threads"] == int(max(probe, key=probe.get))
    ceiling = result["ceiling"]
    assert result["peak_gflops"] > 0 and ceiling["gemm_threads"] == 1
    assert result["fraction_of_peak"] == pytest.approx(
        ceiling["gflop_per_pair"] * result["pairs_per_s"] / result["peak_gflops"], rel=1e-2
    )
    assert 0 < result["fraction_of_peak"] <= 1 and ceiling["gemm_rounds"] >= 1
    measured = ceiling["gemm_gflops"][ceiling["peak_precision"]]
    assert ceiling["measured_peak_gflops"] == measured
    assert result["peak_gflops"] >= measured
    assert not ceiling["peak_raised"] or result["fraction_of_peak"] == 1.0
    assert "ate_cost" in result["accuracy_cost"] and pipeline["backend"] == "torch"
    assert pipeline["reuse_features"] and not result["baseline"]["reuse_features"]
    assert pipeline["samples"] == 3 and pipeline["median_ms"] <= pipeline["p90_ms"]
    stages = result["stages"]
    assert set(stages) == {f"optimised_{pipeline['precision']}", "reference_fp32"}
    assert all(set(timings) == set(STAGES) for timings in stages.values())
    assert result["tvl1"]["size_hw"] == [SIZE, SIZE] and result["tvl1"]["median_ms"] > 0
    node = result["node_overhead"]
    assert node["frame_stride"] == 2 and node["frame_hw"] == [475, 475]
    assert "frame_stride=2 (override)" in result["tracker_options"]
    assert node["fraction_of_pair"] == pytest.approx(
        node["overhead_per_pair_ms"] / pipeline["median_ms"], rel=1e-2
    )
    assert result["memory"]["process_peak_rss_mb"] > 0
    env = result["environment"]
    shipped = (Path(remote_ros.assets.__file__).parent / "data" / "remote_sim.pt").resolve()
    assert env["torch"] == torch.__version__
    if shipped.is_file():  # the bench times the shipped checkpoint when there is one
        assert Path(env["model"]).resolve() == shipped
    else:
        assert env["model"].startswith("random init")
    assert len(env["load_average_before"]) == 3
    printed = capsys.readouterr().out
    assert "pairs/s" in printed and "speedup" in printed and "node overhead" in printed
    assert "ceiling: dense GEMM" in printed and "accuracy cost" in printed
    assert "pairs in flight (2 workers" in printed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--threads", "0"], "--threads must be >= 1"),
        (["--repeats", "0"], "--repeats must be >= 1"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--checkpoint", "/nonexistent/net.pt"], "/nonexistent/net.pt"),
    ],
)
def test_bad_options_exit_2_naming_them(args, message, capsys) -> None:
    assert main(["bench", "--quick", *args]) == 2
    assert message in capsys.readouterr().err


def test_cuda_is_refused_where_there_is_none(capsys) -> None:
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    assert main(["bench", "--quick", "--device", "cuda"]) == 2
    assert "CUDA is not available" in capsys.readouterr().err
