"""Inference backends, threads and the GEMM ceiling (remote_core.perf, issue 14).

A randomly initialised REMOTE net at 64x64 is exported once as a per-frame encoder and a pair
head; ONNX Runtime sessions run on one thread. Nothing here is timed: speed is what
``remote bench`` measures (docs/benchmarks.md). Tests that exercise the builder's logic
(accuracy gate, tracker options) reuse the exported files instead of exporting again.
"""

from __future__ import annotations

import copy
import itertools
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from remote_core.models import build_model, get_config
from remote_core.models.export import cache_names, export_split_onnx
from remote_core.perf import backends, gemm, onnx_backend, threads
from remote_core.perf.bench import BenchSettings, bench_frames, run_pipeline_bench
from remote_core.perf.cpu import cpu_info, read_cpuinfo
from remote_core.perf.inference import PrecisionError, prepare_for_inference, resolve_precision
from remote_core.perf.onnx_backend import BackendAccuracyError, OnnxPoseNet
from remote_core.tracker_options import TrackerOptions

SIZE = 64


@pytest.fixture(scope="module")
def model(remote64) -> nn.Module:
    return remote64


@pytest.fixture(scope="module")
def split(model, tmp_path_factory) -> tuple[Path, Path, tuple[str, ...]]:
    return export_split_onnx(model, tmp_path_factory.mktemp("split"))


@pytest.fixture
def reuse_export(monkeypatch, split) -> None:
    """Builds copy the module's exported graphs instead of exporting again."""

    def copy(_model, folder):
        folder = Path(folder)
        return (
            Path(shutil.copy(split[0], folder / "encoder.onnx")),
            Path(shutil.copy(split[1], folder / "head.onnx")),
            split[2],
        )

    monkeypatch.setattr(onnx_backend, "export_split_onnx", copy)


def _frames(count: int, seed: int = 0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.rand(1, 3, SIZE, SIZE, generator=generator) for _ in range(count)]


def test_split_graphs_give_predict_pair_with_reuse(model, split) -> None:
    encoder, head, names = split
    assert names == ("shared", "pyramid2", "pyramid3", "pyramid4", "pyramid5", "pyramid6")
    graph = onnx.load(str(head))
    assert [i.name for i in graph.graph.input][:3] == ["prev", "cur", "prev_shared"]
    net = OnnxPoseNet(model, encoder, head, names, "fp32", threads=1)
    frames = _frames(3)
    torch_cache = onnx_cache = None
    with torch.inference_mode():
        for prev, cur in itertools.pairwise(frames):
            expected, torch_cache = model.predict_pair(prev, cur, torch_cache)
            got, onnx_cache = net.predict_pair(prev, cur, onnx_cache)
            np.testing.assert_allclose(got.numpy(), expected.numpy(), atol=1e-4, rtol=0)
        np.testing.assert_allclose(
            net(frames[0], frames[1]).numpy(),
            model(frames[0], frames[1]).numpy(),
            atol=1e-4,
            rtol=0,
        )
    with pytest.raises(ValueError, match=r"prev must be a CPU RGB tensor \[1, 3, 64, 64\]"):
        net.predict_pair(torch.zeros(2, 3, SIZE, SIZE), frames[0])
    with pytest.raises(ValueError, match="prev_cache must be an OnnxFrameCache"):
        net.predict_pair(frames[0], frames[1], torch_cache)


def test_a_config_with_external_flow_does_not_split_and_auto_keeps_torch(monkeypatch) -> None:
    external = build_model(get_config("remote-tvl1", input_size=(SIZE, SIZE)))
    with pytest.raises(ValueError, match="external flow"):
        cache_names(external)
    monkeypatch.setattr(backends, "has_amx", lambda: False)
    assert backends.prepare_backend(external, "auto", "auto", "cpu", 1) == (external, "torch")


def test_int8_quantises_the_arithmetic_but_not_the_pose_output(model, split, tmp_path) -> None:
    encoder, head, names = split
    q_encoder, q_head = onnx_backend._quantise(encoder, head, names, _frames(3, seed=1), tmp_path)
    graph = onnx.load(str(q_head)).graph
    producers = {out: node for node in graph.node for out in node.output}
    quantised_inputs = [
        node
        for node in graph.node
        if node.op_type in ("Conv", "MatMul")
        and producers.get(node.input[1]) is not None
        and producers[node.input[1]].op_type == "DequantizeLinear"
    ]
    assert len(quantised_inputs) > 20
    output_layer = next(node for node in graph.node if node.name == "/pose_decoder/head/Gemm")
    assert all(
        getattr(producers.get(name), "op_type", None) != "DequantizeLinear"
        for name in output_layer.input
    )
    net = OnnxPoseNet(model, q_encoder, q_head, names, "int8", threads=1)
    with torch.inference_mode():
        pose, _cache = net.predict_pair(*_frames(2, seed=2))
    assert pose.shape == (1, 7) and torch.isfinite(pose).all()
    assert torch.linalg.norm(pose[0, 3:]).item() == pytest.approx(1.0, abs=1e-5)


class _Offset(nn.Module):
    """The reference network with 1 mm added to every relative translation's x."""

    def __init__(self, reference: nn.Module):
        super().__init__()
        self.reference = reference

    def predict_pair(self, prev, cur, prev_cache=None):
        pose, cache = self.reference.predict_pair(prev, cur, prev_cache)
        return pose + torch.tensor([[1e-3, 0, 0, 0, 0, 0, 0]]), cache


def test_accuracy_cost_is_zero_for_the_reference_and_sees_an_offset(model) -> None:
    same = onnx_backend.accuracy_cost(model, model, frame_stride=1, frames=3)
    assert same["vs_fp32_translation_rmse_mm"] == 0.0 and same["ate_cost"] == 0.0
    assert same["pairs"] == 4 and same["ate_fp32_mm"] > 0
    moved = onnx_backend.accuracy_cost(_Offset(model), model, frame_stride=1, frames=3)
    # Offsets of 1 mm per pair accumulate along each 2-pair chain: 1 and ~2 mm off.
    assert 0.7 < moved["vs_fp32_translation_rmse_mm"] < 2.0
    assert moved["vs_fp32_rotation_max_deg"] == 0.0


def _fake_costs(monkeypatch, int8_cost: float) -> None:
    def cost(net, _reference, *_args, **_kwargs):
        value = int8_cost if net.inference_precision == "int8" else 0.0
        return {"ate_cost": value, "precision": net.inference_precision}

    monkeypatch.setattr(onnx_backend, "accuracy_cost", cost)
    monkeypatch.setattr(onnx_backend, "_quantise", lambda encoder, head, *_args: (encoder, head))
    monkeypatch.setattr(onnx_backend, "_sim_frames", lambda *_args: (_frames(2), []))


def test_int8_above_the_ate_limit_is_refused_and_auto_falls_back(
    model,
    reuse_export,
    monkeypatch,
) -> None:
    _fake_costs(monkeypatch, onnx_backend.MAX_ATE_COST + 0.01)
    with pytest.raises(BackendAccuracyError, match=r"ATE 3\.0% above fp32 torch's"):
        onnx_backend.build_onnx_posenet(model, "int8")
    fallback = onnx_backend.build_onnx_posenet(model, "auto")
    assert fallback.inference_precision == "fp32"
    assert fallback.accuracy["refused_int8"]["ate_cost"] == pytest.approx(0.03)
    _fake_costs(monkeypatch, onnx_backend.MAX_ATE_COST)
    assert onnx_backend.build_onnx_posenet(model, "auto").inference_precision == "int8"
    # backend auto: ONNX Runtime int8 on a CPU without AMX, else torch
    monkeypatch.setattr(backends, "has_amx", lambda: False)
    net, engine = backends.prepare_backend(model, "auto", "auto", "cpu", 1)
    assert engine == "onnxruntime" and net.inference_precision == "int8"
    _fake_costs(monkeypatch, 0.5)
    assert backends.prepare_backend(model, "auto", "auto", "cpu", 1) == (model, "torch")
    monkeypatch.setattr(backends, "has_amx", lambda: True)
    assert backends.prepare_backend(model, "auto", "auto", "cpu", 1) == (model, "torch")


def test_a_build_is_kept_on_disk_and_reused_until_anything_it_depends_on_changes(
    model, reuse_export, monkeypatch, tmp_path
) -> None:
    monkeypatch.setenv("REMOTE_ROS_CACHE", str(tmp_path))
    _fake_costs(monkeypatch, 0.0)
    builds = []
    real_build = onnx_backend._build
    monkeypatch.setattr(onnx_backend, "_build", lambda *a: builds.append(a) or real_build(*a))
    first = onnx_backend.build_onnx_posenet(model, "int8")
    assert not first.from_cache and first.cache_folder.parent == tmp_path / "onnx"
    again = onnx_backend.build_onnx_posenet(model, "int8", threads=2)
    assert again.from_cache and len(builds) == 1 and again.threads == 2
    assert (again.inference_precision, again.accuracy) == ("int8", first.accuracy)
    frames = _frames(2)
    with torch.inference_mode():
        torch.testing.assert_close(
            again.predict_pair(*frames)[0], first.predict_pair(*frames)[0], rtol=0, atol=0
        )
    onnx_backend.build_onnx_posenet(model, "int8", frame_stride=2)
    changed = copy.deepcopy(model)
    with torch.no_grad():
        next(changed.parameters()).add_(1e-3)
    onnx_backend.build_onnx_posenet(changed, "int8")
    assert len(builds) == 3  # another stride, other weights: other keys
    (first.cache_folder / "build.json").write_text("{")  # damaged: ignored, built anew
    rebuilt = onnx_backend.build_onnx_posenet(model, "int8")
    assert not rebuilt.from_cache and len(builds) == 4
    assert onnx_backend.build_onnx_posenet(model, "int8").from_cache
    (rebuilt.cache_folder / "encoder.onnx").write_bytes(b"not a graph")
    assert not onnx_backend.build_onnx_posenet(model, "int8").from_cache and len(builds) == 5
    monkeypatch.setenv("REMOTE_ROS_CACHE", "")
    off = onnx_backend.build_onnx_posenet(model, "int8")
    assert (off.from_cache, off.cache_folder, len(builds)) == (False, None, 6)


def test_options_refuse_a_precision_the_backend_cannot_run() -> None:
    with pytest.raises(ValueError, match="int8 runs on backend onnxruntime"):
        TrackerOptions(backend="torch", precision="int8")
    with pytest.raises(ValueError, match="bf16 runs on backend torch"):
        TrackerOptions.resolve(None, {"backend": "onnxruntime", "precision": "bf16"})
    with pytest.raises(ValueError, match=r"backend: 'openvino' is not one of"):
        TrackerOptions(backend="openvino")
    with pytest.raises(ValueError, match="threads: must be >= 1"):
        TrackerOptions(threads=0)
    options = TrackerOptions.resolve(None, {"backend": "onnxruntime", "threads": "auto"})
    assert "backend=onnxruntime (override)" in options.describe()
    assert "threads=auto (override)" in options.describe()
    assert "threads=torch's (default)" in TrackerOptions().describe()
    with pytest.raises(PrecisionError, match="int8 runs on backend onnxruntime"):
        resolve_precision("int8")


def test_a_tracker_on_onnxruntime_tracks_like_the_torch_one(
    model,
    reuse_export,
    monkeypatch,
) -> None:
    monkeypatch.setattr(onnx_backend, "accuracy_cost", lambda *_a, **_k: {"ate_cost": 0.0})
    frames = bench_frames(count=4, frame_stride=1, size_wh=(96, 96))
    common = {"frame_period_ns": 1, "frame_stride": 1, "precision": "fp32", "threads": 1}
    trackers = [
        TrackerOptions(backend=name, **common).build(model) for name in ("torch", "onnxruntime")
    ]
    assert [(t.backend, t.precision, t.threads) for t in trackers] == [
        ("torch", "fp32", 1),
        ("onnxruntime", "fp32", 1),
    ]
    assert isinstance(trackers[1].model, OnnxPoseNet) and torch.get_num_threads() == 1
    for stamp, frame in enumerate(frames):
        torch_pose, onnx_pose = (t.push(frame, stamp) for t in trackers)
        assert torch_pose.state == onnx_pose.state
        np.testing.assert_allclose(onnx_pose.pose, torch_pose.pose, atol=1e-5)


def test_the_bench_times_the_onnx_backend_by_its_own_stages(
    model,
    reuse_export,
    monkeypatch,
) -> None:
    stub = {"ate_cost": 0.001, "note": "stub"}
    monkeypatch.setattr(onnx_backend, "accuracy_cost", lambda *_a, **_k: stub)
    settings = BenchSettings.quick(
        backend="onnxruntime", precision="fp32", threads=1, tvl1_repeats=0, ceiling_s=0.01
    )
    result = run_pipeline_bench(model, bench_frames(3, 1, (96, 96)), settings)
    assert (result["pipeline"]["backend"], result["pipeline"]["precision"]) == (
        "onnxruntime",
        "fp32",
    )
    assert set(result["stages"]["optimised_onnxruntime_fp32"]) == {
        "preprocess",
        "frame_encoder",
        "pair_head",
        "chaining",
    }
    assert result["accuracy_cost"] == stub
    assert result["ceiling"]["peak_precision"] == "fp32"
    assert result["peak_gflops"] == result["ceiling"]["gemm_gflops"]["fp32"]


def test_a_prepared_backend_passes_through_prepare_for_inference() -> None:
    prepared = nn.Module()
    prepared.inference_precision = "int8"
    assert prepare_for_inference(prepared, "auto") == (prepared, "int8")
    with pytest.raises(PrecisionError, match="'fp32' asked of a network prepared at 'int8'"):
        prepare_for_inference(prepared, "fp32")
    with pytest.raises(PrecisionError, match="runs on the CPU"):
        prepare_for_inference(prepared, "int8", "cuda")


def test_busy_cpus_reads_proc_stat_and_sees_a_busy_process(tmp_path) -> None:
    stat = tmp_path / "stat"
    stat.write_text(
        "cpu  30 0 10 60 0 0 0 0 0 0\n"
        "cpu0 20 0 5 25 0 0 0 0 0 0\n"
        "cpu1 10 0 5 35 5 0 0 0 0 0\n"
        "intr 12345\n"
    )
    assert threads._cpu_times(stat, {0}) == (25, 50)
    assert threads._cpu_times(stat, {0, 1}) == (40, 105)  # iowait is idle time
    assert threads._cpu_times(tmp_path / "missing", {0}) is None
    assert threads.busy_cpus(0.05, stat) is None  # no ticks passed between the two reads
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        busy = threads.busy_cpus(0.5)
    finally:
        burner.kill()
        burner.wait()
    assert busy is not None and 0.8 <= busy <= threads.available_cpus() + 1e-9


def test_free_cores_and_thread_options() -> None:
    assert threads.free_cores(4, 1.4) == 3 and threads.free_cores(2, 5.0) == 1
    with pytest.raises(ValueError, match="cpus must be >= 1"):
        threads.free_cores(0, 0.0)
    assert backends.parse_count("auto") == "auto" and backends.parse_count("3") == 3
    for bad, message in (("0", "--threads must be >= 1"), ("two", "'auto' or an integer")):
        with pytest.raises(ValueError, match=message):
            backends.parse_count(bad)
    saved = torch.get_num_threads()
    try:
        assert backends.start_threads(1) == 1 and torch.get_num_threads() == 1
        torch.set_num_threads(2)
        assert backends.start_threads(None) == 2  # None: as the caller left it
    finally:
        torch.set_num_threads(saved)


def test_the_probe_keeps_the_faster_thread_count() -> None:
    chosen = []

    def call() -> None:  # slow on one thread, instant on two
        time.sleep(0.02 if chosen[-1] == 1 else 0.0)

    best, times = threads.probe_threads(call, (1, 2), repeats=1, set_threads=chosen.append)
    assert best == 2 and times[1] > times[2] and chosen == [1, 2, 2]
    with pytest.raises(ValueError, match="thread counts >= 1"):
        threads.probe_threads(call, (0,))


def test_the_probe_times_the_onnx_network_on_its_own_sessions(model, split) -> None:
    net = OnnxPoseNet(model, *split[:2], split[2], "fp32", threads=1)
    assert backends.probe_network_threads(net, 1) == 1  # one free core: nothing to probe
    best = backends.probe_network_threads(net, 2)
    assert best in (1, 2) and net.threads == best
    options = net.encoder.get_session_options()
    if net.parallel_branches:
        assert best == 2 and (options.inter_op_num_threads, options.intra_op_num_threads) == (2, 1)
    else:
        assert options.intra_op_num_threads == best


def test_onnx_threads_per_branch_give_the_same_poses(model, split) -> None:
    import onnxruntime as ort

    net = OnnxPoseNet(model, *split[:2], split[2], "fp32", threads=1)
    seeded = torch.Generator().manual_seed(4)
    frames = torch.rand(2, 1, 3, *model.config.input_size, generator=seeded)
    sequential = net.predict_pair(frames[0], frames[1])[0]
    net.set_threads(2, parallel_branches=True)
    options = net.head.get_session_options()
    assert options.execution_mode == ort.ExecutionMode.ORT_PARALLEL
    assert (options.inter_op_num_threads, options.intra_op_num_threads) == (2, 1)
    torch.testing.assert_close(
        net.predict_pair(frames[0], frames[1])[0], sequential, rtol=0, atol=1e-6
    )


def test_gemm_ceiling_measures_what_the_cpu_has_natively() -> None:
    ceiling = gemm.gemm_ceiling(1, size=64, min_time_s=0.01)
    assert ceiling["threads"] == 1 and ceiling["size"] == 64 and ceiling["fp32"] > 0
    info = cpu_info()
    assert (ceiling["bf16"] is not None) == info.fast_bf16
    assert (ceiling["int8"] is not None) == gemm.native_int8(info, read_cpuinfo()[1])
    with pytest.raises(ValueError, match="threads must be >= 1"):
        gemm.gemm_ceiling(0)
    table = {"fp32": 93.7, "bf16": None, "int8": None}
    assert gemm.peak_for(table, "int8") == (93.7, "fp32")
    assert gemm.peak_for(table | {"int8": 300.0}, "int8") == (300.0, "int8")
    assert gemm.fraction_of_peak(18.3, 3.5, 93.7) == pytest.approx(18.3 * 3.5 / 93.7)
