"""Inference backends, the int8 accuracy gate, threads and the GEMM ceiling (remote_core.perf).

A randomly initialised REMOTE net at 64x64 is exported once as a per-frame encoder and a pair
head and quantised once, for real, on the gate's calibration sequences; ONNX Runtime sessions
run on one thread. Nothing here is timed: speed is what ``remote bench`` measures
(docs/benchmarks.md). Tests that exercise the builder's logic (gate, fallback, cache, tracker
options) reuse the exported and quantised files instead of making them again, and run the real
gate on fewer check frames (`small_gate`); the slow test runs the whole gate on the shipped
checkpoint.
"""

from __future__ import annotations

import copy
import itertools
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper
from torch import nn

from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint
from remote_core.models.export import cache_names, export_split_onnx
from remote_core.perf import backends, gemm, int8_gate, onnx_backend, threads
from remote_core.perf.bench import BenchSettings, bench_frames, run_pipeline_bench
from remote_core.perf.cpu import cpu_info, read_cpuinfo
from remote_core.perf.inference import PrecisionError, prepare_for_inference, resolve_precision
from remote_core.perf.onnx_backend import BackendAccuracyError, OnnxPoseNet
from remote_core.tracker_options import TrackerOptions

SIZE = 64
INT8 = onnx.TensorProto.INT8
SHIPPED = Path(__file__).resolve().parents[1] / "remote_ros" / "data" / "remote_sim.pt"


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


@pytest.fixture(scope="module")
def quantised(split, tmp_path_factory) -> tuple[Path, Path]:
    """The module's graphs quantised for real on 3 keyframes of each calibration sequence."""
    encoder, head, names = split
    sequences = int8_gate.calibration_sequences((SIZE, SIZE), 4, None, keyframes=3)
    return onnx_backend._quantise(encoder, head, names, sequences, tmp_path_factory.mktemp("q"))


@pytest.fixture
def small_gate(monkeypatch) -> None:
    """The real gate on one nasal and one colon check sequence of 3 keyframes."""
    monkeypatch.setattr(int8_gate, "CHECK_SEQUENCES", (("nasal", 4800), ("colon", 4810)))
    monkeypatch.setattr(int8_gate, "CHECK_KEYFRAMES", 3)


def _wrong_scale(graph: Path, target: Path, factor: float) -> Path:
    """A copy of the int8 ``graph`` whose every int8 weight dequantises with ``factor`` times
    its scale: a quantiser that got its weight scales wrong."""
    model = onnx.load(str(graph))
    initialisers = {i.name: i for i in model.graph.initializer}
    changed = 0
    for node in model.graph.node:
        weight = initialisers.get(node.input[0]) if node.op_type == "DequantizeLinear" else None
        if weight is not None and weight.data_type == INT8:
            scale = initialisers[node.input[1]]
            value = numpy_helper.to_array(scale) * np.float32(factor)
            scale.CopyFrom(numpy_helper.from_array(value.astype(np.float32), scale.name))
            changed += 1
    assert changed > 10
    onnx.save(model, str(target))
    return target


@pytest.fixture
def reuse_quantised(monkeypatch, quantised) -> list[float]:
    """Builds copy the module's real int8 graphs instead of quantising again; set the returned
    list's item to a factor other than 1 to damage the head's weight scales (`_wrong_scale`)."""
    factor = [1.0]

    def copy(encoder, head, names, sequences, folder):
        assert len(sequences) == len(int8_gate.CALIBRATION_SEQUENCES)
        q_encoder = Path(shutil.copy(quantised[0], Path(folder) / "encoder_int8.onnx"))
        q_head = _wrong_scale(quantised[1], Path(folder) / "head_int8.onnx", factor[0])
        return q_encoder, q_head

    monkeypatch.setattr(onnx_backend, "_quantise", copy)
    return factor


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


def test_int8_quantises_the_arithmetic_but_not_the_pose_output(model, split, quantised) -> None:
    names = split[2]
    q_encoder, q_head = quantised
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


def test_accuracy_cost_is_zero_for_the_reference_and_sees_an_offset(model, small_gate) -> None:
    same = int8_gate.accuracy_cost(model, model)
    assert same["vs_fp32_translation_rmse_mm"] == 0.0 and same["ate_cost"] == 0.0
    assert same["vs_fp32_rotation_rmse_deg"] == 0.0 and same["refusals"] == []
    assert same["pairs"] == 4 and same["ate_fp32_mm"] > 0 and same["rot_fp32_deg"] > 0
    assert [(s["scene"], s["seed"]) for s in same["sequences"]] == [
        ("nasal", 4800),
        ("colon", 4810),
    ]
    moved = int8_gate.accuracy_cost(_Offset(model), model)
    # 1 mm per pair accumulates along each 2-pair chain: 0, 1 and 2 mm off, RMSE sqrt(5/3).
    assert moved["vs_fp32_translation_rmse_mm"] == pytest.approx(np.sqrt(5 / 3), rel=0.02)
    assert moved["vs_fp32_translation_of_ate"] == pytest.approx(
        moved["vs_fp32_translation_rmse_mm"] / moved["ate_fp32_mm"], rel=1e-3
    )
    assert moved["vs_fp32_rotation_max_deg"] == 0.0


def test_the_gate_frames_come_from_the_realistic_camera() -> None:
    frames, poses = int8_gate.sim_keyframes("nasal", 4800, 3, 4, (SIZE, SIZE), None)
    assert len(frames) == 3 and poses.shape == (3, 4, 4)
    assert int8_gate.render_size((128, 128), "center") == (160, 160)
    assert int8_gate.render_size((128, 128), (420, 0, 1080, 1080)) == (160, 160)
    assert int8_gate.render_size((128, 128), (0, 0, 1920, 1080)) == (288, 160)
    corner, centre = frames[0][0, :, :3, :3], frames[0][0, :, 28:36, 28:36]
    assert corner.max() < 0.05 < centre.mean()  # the circular field-of-view mask is black
    seeds = {seed for _, seed in int8_gate.CALIBRATION_SEQUENCES + int8_gate.CHECK_SEQUENCES}
    assert len(seeds) == 7 and all(4700 <= seed < 4900 for seed in seeds)  # unused seeds
    assert {scene for scene, _ in int8_gate.CHECK_SEQUENCES} == {"nasal", "colon"}


def _figures(**changes) -> dict:
    figures = {
        "ate_mm": 2.0,
        "ate_fp32_mm": 2.0,
        "ate_cost": 0.0,
        "vs_fp32_translation_rmse_mm": 0.1,
        "vs_fp32_translation_of_ate": 0.05,
        "vs_fp32_rotation_rmse_deg": 0.01,
        "vs_fp32_rotation_of_error": 0.02,
    }
    return figures | changes


def test_the_gate_bounds_the_deviation_from_fp32_both_ways() -> None:
    assert int8_gate.refusals(_figures()) == []
    limit = int8_gate.MAX_TRANSLATION_DEVIATION
    assert int8_gate.refusals(_figures(vs_fp32_translation_of_ate=limit)) == []
    # A build that lowers the ATE but moves the trajectory is refused.
    (reason,) = int8_gate.refusals(_figures(ate_cost=-0.2, vs_fp32_translation_of_ate=limit + 0.01))
    assert reason.startswith("trajectory 0.100 mm RMSE from fp32 torch's, 0.160 of its ATE")
    rotated = int8_gate.MAX_ROTATION_DEVIATION + 0.01
    (reason,) = int8_gate.refusals(_figures(ate_cost=-0.2, vs_fp32_rotation_of_error=rotated))
    assert reason.startswith("orientation 0.010 deg RMS from fp32 torch's")
    (reason,) = int8_gate.refusals(_figures(ate_cost=int8_gate.MAX_ATE_COST + 0.01))
    assert f"+{100 * int8_gate.MAX_ATE_COST + 1:.1f}% against fp32 torch's" in reason
    nan = float("nan")
    broken = _figures(ate_cost=nan, vs_fp32_translation_of_ate=nan, vs_fp32_rotation_of_error=nan)
    assert len(int8_gate.refusals(broken)) == 3


def test_the_real_int8_build_passes_the_gate_and_a_wrong_scale_is_refused(
    model, split, quantised, small_gate, tmp_path
) -> None:
    names = split[2]
    int8 = OnnxPoseNet(model, *quantised, names, "int8", threads=1)
    passed = int8_gate.accuracy_cost(int8, model)
    assert passed["refusals"] == [] and passed["vs_fp32_translation_rmse_mm"] > 0
    damaged = _wrong_scale(quantised[1], tmp_path / "head.onnx", 2.0)
    refused = int8_gate.accuracy_cost(
        OnnxPoseNet(model, quantised[0], damaged, names, "int8", threads=1), model
    )
    assert any(r.startswith("trajectory") for r in refused["refusals"]), refused
    assert refused["vs_fp32_translation_of_ate"] > 2 * int8_gate.MAX_TRANSLATION_DEVIATION


@pytest.mark.slow  # 18-22 s: kept out of the 4-minute default set
def test_a_refused_int8_build_falls_back_with_the_gate_reason(
    model, reuse_export, reuse_quantised, small_gate, monkeypatch, caplog
) -> None:
    reuse_quantised[0] = 2.0  # a wrong scale: the real gate refuses it
    with pytest.raises(BackendAccuracyError, match=r"refused by its accuracy gate .*; trajectory"):
        onnx_backend.build_onnx_posenet(model, "int8")
    with caplog.at_level(logging.WARNING):
        fallback = onnx_backend.build_onnx_posenet(model, "auto")
    assert fallback.inference_precision == "fp32" and fallback.accuracy["refusals"] == []
    assert fallback.accuracy["refused_int8"]["refusals"]
    assert "int8 refused (ATE" in caplog.text and "; trajectory" in caplog.text
    monkeypatch.setattr(backends, "has_amx", lambda: False)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert backends.prepare_backend(model, "auto", "auto", "cpu", 1) == (model, "torch")
    assert "backend auto: ONNX Runtime int8 refused by its accuracy gate (ATE" in caplog.text
    reuse_quantised[0] = 1.0  # the real quantisation passes
    assert onnx_backend.build_onnx_posenet(model, "auto").inference_precision == "int8"
    net, engine = backends.prepare_backend(model, "auto", "auto", "cpu", 1)
    assert engine == "onnxruntime" and net.inference_precision == "int8"
    assert net.accuracy["refusals"] == []
    monkeypatch.setattr(backends, "has_amx", lambda: True)
    assert backends.prepare_backend(model, "auto", "auto", "cpu", 1) == (model, "torch")


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_shipped_checkpoint_passes_the_whole_gate_and_a_wrong_scale_is_refused(
    monkeypatch, tmp_path, caplog
) -> None:
    """The real build of the shipped checkpoint as the node makes it (its stride and crop, the
    whole gate: calibration and check sequences at full length) passes; the same quantisation
    with the pair head's weight scales 3 % too large is refused and ``auto`` falls back to fp32.
    That damage can lower the ATE (an ATE-only gate passes it) while it moves the trajectory
    and its orientations: the two-sided bounds refuse it."""
    monkeypatch.setenv("REMOTE_ROS_CACHE", "")
    model, metadata = load_checkpoint(SHIPPED)
    model = model.float()
    stride, crop = metadata["frame_stride"], metadata["crop"]
    made: list[tuple[Path, Path]] = []
    real_quantise = onnx_backend._quantise

    def keep(encoder, head, names, sequences, folder):
        assert [len(s) for s in sequences] == [8, 8, 8]
        graphs = real_quantise(encoder, head, names, sequences, folder)
        made.append(tuple(Path(shutil.copy(g, tmp_path / g.name)) for g in graphs))
        return graphs

    monkeypatch.setattr(onnx_backend, "_quantise", keep)
    int8 = onnx_backend.build_onnx_posenet(model, "int8", frame_stride=stride, crop=crop)
    report = int8.accuracy
    print({key: value for key, value in report.items() if key != "sequences"})
    assert report["refusals"] == [], report
    assert report["pairs"] == 60 and report["vs_fp32_translation_rmse_mm"] > 0
    assert report["vs_fp32_translation_of_ate"] <= int8_gate.MAX_TRANSLATION_DEVIATION
    assert report["vs_fp32_rotation_of_error"] <= int8_gate.MAX_ROTATION_DEVIATION

    def damaged(encoder, head, names, sequences, folder):
        q_encoder = Path(shutil.copy(made[0][0], Path(folder) / "encoder_int8.onnx"))
        return q_encoder, _wrong_scale(made[0][1], Path(folder) / "head_int8.onnx", 1.03)

    monkeypatch.setattr(onnx_backend, "_quantise", damaged)
    with caplog.at_level(logging.WARNING):
        fallback = onnx_backend.build_onnx_posenet(model, "auto", frame_stride=stride, crop=crop)
    assert fallback.inference_precision == "fp32"
    refused = fallback.accuracy["refused_int8"]
    assert any(r.startswith("trajectory") for r in refused["refusals"]), refused
    assert any(r.startswith("orientation") for r in refused["refusals"]), refused
    assert "int8 refused (" in caplog.text


@pytest.mark.slow  # 18-22 s: kept out of the 4-minute default set
def test_a_build_is_kept_on_disk_and_reused_until_anything_it_depends_on_changes(
    model, reuse_export, reuse_quantised, small_gate, monkeypatch, tmp_path
) -> None:
    monkeypatch.setenv("REMOTE_ROS_CACHE", str(tmp_path))
    builds = []
    real_build = onnx_backend._build
    monkeypatch.setattr(onnx_backend, "_build", lambda *a: builds.append(a) or real_build(*a))
    first = onnx_backend.build_onnx_posenet(model, "int8")
    assert not first.from_cache and first.cache_folder.parent == tmp_path / "onnx"
    again = onnx_backend.build_onnx_posenet(model, "int8", threads=2)
    assert again.from_cache and len(builds) == 1 and again.threads == 2
    assert (again.inference_precision, again.accuracy) == ("int8", first.accuracy)
    assert again.accuracy["limits"]["vs_fp32_translation_of_ate"] == 0.15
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
    monkeypatch.setitem(int8_gate.GATE_RECIPE, "version", int8_gate.GATE_VERSION + 1)
    assert not onnx_backend.build_onnx_posenet(model, "int8").from_cache  # another gate
    monkeypatch.setitem(int8_gate.GATE_RECIPE, "version", int8_gate.GATE_VERSION)
    assert len(builds) == 4
    (first.cache_folder / "build.json").write_text("{")  # damaged: ignored, built anew
    rebuilt = onnx_backend.build_onnx_posenet(model, "int8")
    assert not rebuilt.from_cache and len(builds) == 5
    assert onnx_backend.build_onnx_posenet(model, "int8").from_cache
    (rebuilt.cache_folder / "encoder.onnx").write_bytes(b"not a graph")
    assert not onnx_backend.build_onnx_posenet(model, "int8").from_cache and len(builds) == 6
    monkeypatch.setenv("REMOTE_ROS_CACHE", "")
    off = onnx_backend.build_onnx_posenet(model, "int8")
    assert (off.from_cache, off.cache_folder, len(builds)) == (False, None, 7)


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
    model, reuse_export, small_gate
) -> None:
    frames = bench_frames(count=4, frame_stride=1, size_wh=(96, 96))
    # fusion off: the engines' arithmetic is compared (ONNX Runtime gives no flow for the image
    # check, so the fused chains differ by design: docs/results.md, "Priors and fusion")
    common = {"frame_period_ns": 1, "frame_stride": 1, "precision": "fp32", "threads": 1}
    common["fusion"] = False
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
    report = trackers[1].model.accuracy  # the fp32 build's real gate figures, as a report
    assert report["refusals"] == [] and report["vs_fp32_translation_rmse_mm"] < 1e-3


def test_the_bench_times_the_onnx_backend_by_its_own_stages(
    model, reuse_export, reuse_quantised, small_gate
) -> None:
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
    cost = result["accuracy_cost"]  # the build's own gate figures
    assert (
        cost["refusals"] == [] and cost["pairs"] == 4 and cost["vs_fp32_translation_rmse_mm"] < 1e-3
    )
    ceiling = result["ceiling"]
    assert ceiling["peak_precision"] == "fp32"
    # fp32's probe (0.01 s here, so it may come out low), raised where the pipeline or its
    # fp32 baseline ran faster than it (`settle_peak`): then that one's fraction is exactly 1
    probe = ceiling["gemm_gflops"]["fp32"]
    assert result["peak_gflops"] == ceiling["fp32_peak_gflops"]
    if ceiling["peak_raised"]:
        assert result["peak_gflops"] >= probe
        assert 1.0 in (result["fraction_of_peak"], ceiling["baseline_fraction_of_fp32_peak"])
    else:
        assert result["peak_gflops"] == probe
        assert result["fraction_of_peak"] <= 1.0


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
