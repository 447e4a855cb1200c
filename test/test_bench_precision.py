"""remote_core.perf.inference: the bf16 path's choice, its fp32 islands, and bounds on how far its
poses may move from the float32 reference (eager, the same weights).

A randomly initialised REMOTE net at 64x64 runs on simulated colon frames (remote_core.sim), one
torch thread (the cores are shared). Bounds are relative to what the network predicts, so they
say "bf16 keeps the prediction", not "the prediction is good". The slow test repeats them on the
shipped (trained) checkpoint when it is present.
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from remote_core.frames import prepare_frame
from remote_core.geometry import quat_conj, quat_mul
from remote_core.models import build_model, get_config
from remote_core.models.correlation import Correlation
from remote_core.perf import cpu as cpu_module
from remote_core.perf import inference
from remote_core.perf.bench import bench_frames
from remote_core.perf.inference import (
    Bf16Island,
    Float32Island,
    PrecisionError,
    fold_batchnorms,
    prepare_for_inference,
    resolve_precision,
)
from remote_core.tracked_pose import TrackState
from remote_core.tracker import Tracker

SIZE = 64
STRIDE = 4
PERIOD_NS = 33_333_333
# bf16 keeps 8 significant bits (relative step 2^-8 = 0.4 %); errors through the whole network
# measured 0.4-1 % of the translation here, so these bounds leave room but catch a broken island.
MAX_TRANSLATION_ERROR = 0.03  # of |t|
MAX_ROTATION_ERROR = 0.03  # of the rotation angle


@pytest.fixture(scope="module")
def model() -> Iterator[torch.nn.Module]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield build_model(get_config("remote", input_size=(SIZE, SIZE))).eval()
    torch.set_num_threads(threads)


@pytest.fixture
def one_thread() -> Iterator[None]:
    """torch on one thread: on a CPU without native bf16 (AVX2 only) and both cores busy, two
    threads ran the shipped file's bf16 pairs 15x slower than one (38 s against 2.4 s a pair,
    the flake hunt of 79cd822 timed out on them)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def keyframes() -> list[np.ndarray]:
    """Nine keyframes (every 4th frame) of a simulated colon sequence, 96x96."""
    return bench_frames(count=9, frame_stride=STRIDE, size_wh=(96, 96), seed=3)


def _inputs(frames: list[np.ndarray]) -> list[torch.Tensor]:
    return [torch.from_numpy(prepare_frame(f, (SIZE, SIZE)))[None] for f in frames]


def rotation_angle(q: np.ndarray) -> np.ndarray:
    """Angle (radians) of unit quaternions [..., 4] (w first), stable near zero."""
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def pose_errors(reference: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of [N, 7] poses: translation error / |t_ref| and rotation error / angle_ref."""
    translation = np.linalg.norm(other[:, :3] - reference[:, :3], axis=1)
    rotation = rotation_angle(quat_mul(quat_conj(reference[:, 3:]), other[:, 3:]))
    return (
        translation / np.linalg.norm(reference[:, :3], axis=1),
        rotation / rotation_angle(reference[:, 3:]),
    )


def fake_cpu(amx: bool, avx512_bf16: bool) -> cpu_module.CpuInfo:
    return cpu_module.CpuInfo("test CPU", 2, (), "AVX2", amx, avx512_bf16)


@pytest.mark.parametrize(
    ("amx", "avx512_bf16", "expected"),
    [(True, True, "bf16"), (False, True, "bf16"), (True, False, "bf16"), (False, False, "fp32")],
)
def test_auto_is_bf16_exactly_where_the_cpu_has_native_bf16(
    monkeypatch, amx, avx512_bf16, expected
) -> None:
    monkeypatch.setattr(inference, "cpu_info", lambda: fake_cpu(amx, avx512_bf16))
    assert resolve_precision("auto", "cpu") == expected
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"  # explicit: runs (emulated) anyway


def test_auto_on_this_machine_follows_its_detected_features() -> None:
    info = cpu_module.cpu_info()
    assert resolve_precision("auto") == ("bf16" if info.fast_bf16 else "fp32")
    assert info.amx_bf16 == torch.cpu._is_amx_tile_supported()


def test_cpuinfo_flags_are_read_and_a_missing_file_is_no_features(tmp_path, monkeypatch) -> None:
    path = tmp_path / "cpuinfo"
    path.write_text(
        "processor\t: 0\nmodel name\t: Test Xeon\nflags\t\t: fpu avx2 avx512f "
        "avx512_bf16 amx_tile amx_bf16\n\nprocessor\t: 1\nflags\t\t: fpu\n"
    )
    assert cpu_module.read_cpuinfo(path) == (
        "Test Xeon",
        {"fpu", "avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"},
    )
    assert cpu_module.read_cpuinfo(tmp_path / "absent") == ("", set())
    monkeypatch.setattr(cpu_module, "_torch_query", lambda name: None)  # an older torch
    info = cpu_module.cpu_info(path)
    assert info.model == "Test Xeon" and info.fast_bf16
    assert info.flags == ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16")
    assert not cpu_module.cpu_info(tmp_path / "absent").fast_bf16


def test_unknown_precision_and_cuda_without_cuda_are_errors_that_name_them() -> None:
    with pytest.raises(PrecisionError, match="'fp16' is not one of"):
        resolve_precision("fp16")
    if not torch.cuda.is_available():
        assert resolve_precision("auto", "cuda") == "fp32"
        with pytest.raises(PrecisionError, match="bf16 requested but cuda"):
            resolve_precision("bf16", "cuda")


def test_fp32_is_the_model_itself_and_bf16_a_copy_that_leaves_it_alone(model) -> None:
    before = {k: v.clone() for k, v in model.state_dict().items()}
    net, precision = prepare_for_inference(model, "fp32")
    assert net is model and precision == "fp32"
    fast, precision = prepare_for_inference(model, "bf16")
    assert precision == "bf16" and fast is not model
    for path in (
        "shared_extractor",
        "joint_extractor",
        "pose_decoder",
        "flow.pyramid",
        "flow.decoder2",
        "flow.rconv6",
    ):
        assert isinstance(fast.get_submodule(path), Bf16Island), path
    assert all(
        v.dtype == before[k].dtype and torch.equal(v, before[k])
        for k, v in model.state_dict().items()
    )
    assert next(model.parameters()).dtype == torch.float32
    attention = [m for m in fast.joint_extractor.modules() if isinstance(m, Float32Island)]
    assert len(attention) == 7  # one per F_J BasicBlock, float32 weights exactly as trained
    original = model.joint_extractor.layer1[0].attention.branches[0]
    kept = fast.joint_extractor.block.layer1[0].attention.block.branches[0]
    assert kept.weight.dtype == torch.float32 and torch.equal(kept.weight, original.weight)
    assert fast.joint_extractor.block.conv1.weight.dtype == torch.bfloat16


@pytest.mark.parametrize(
    ("name", "pairs"),
    [("remote", 16), ("remote-res", 26), ("posenet-resnet18", 20), ("remote-fc", 16)],
)
def test_batchnorm_folding_keeps_fp32_outputs(name, pairs, keyframes) -> None:
    torch.manual_seed(1)
    net = build_model(get_config(name, input_size=(SIZE, SIZE))).eval()
    with torch.no_grad():  # non-trivial running statistics, as a trained net has
        for bn in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)):
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.5, 2.0)
    folded = copy.deepcopy(net)
    assert fold_batchnorms(folded) == pairs
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    prev, cur = _inputs(keyframes[:2])
    flow = torch.zeros(1, 2, SIZE, SIZE) if net.config.uses_flow and net.flow is None else None
    with torch.inference_mode():
        torch.testing.assert_close(
            folded(prev, cur, flow), net(prev, cur, flow), atol=1e-5, rtol=1e-4
        )


def test_correlation_warping_and_pose_output_stay_float32(model, keyframes) -> None:
    fast, _ = prepare_for_inference(model, "bf16")
    dtypes: dict[str, set[torch.dtype]] = {"corr": set(), "output": set()}
    corr = next(m for m in fast.modules() if isinstance(m, Correlation))
    hooks = [
        corr.register_forward_hook(
            lambda _m, args, _o: dtypes["corr"].update(a.dtype for a in args)
        ),
        fast.pose_output.register_forward_hook(
            lambda _m, args, out: dtypes["output"].update({args[0].dtype, out.dtype})
        ),
    ]
    prev, cur = _inputs(keyframes[:2])
    with torch.inference_mode():
        pose = fast(prev, cur)
    for hook in hooks:
        hook.remove()
    assert dtypes == {"corr": {torch.float32}, "output": {torch.float32}}
    assert pose.dtype == torch.float32


def test_bf16_relative_poses_stay_within_bounds_of_fp32(model, keyframes) -> None:
    fast, _ = prepare_for_inference(model, "bf16")
    inputs = _inputs(keyframes)
    with torch.inference_mode():
        pairs = list(itertools.pairwise(inputs))
        reference = torch.cat([model(a, b) for a, b in pairs]).double().numpy()
        lowered = torch.cat([fast(a, b) for a, b in pairs]).double().numpy()
    translation, rotation = pose_errors(reference, lowered)
    assert translation.max() < MAX_TRANSLATION_ERROR, translation
    assert rotation.max() < MAX_ROTATION_ERROR, rotation
    assert not np.array_equal(lowered, reference)  # it does run in bf16


def test_bf16_cached_pairs_equal_its_uncached_forward(model, keyframes) -> None:
    fast, _ = prepare_for_inference(model, "bf16")
    inputs = _inputs(keyframes[:4])
    with torch.inference_mode():
        cache, cached = None, []
        for a, b in itertools.pairwise(inputs):
            out, cache = fast.predict_pair(a, b, prev_cache=cache)
            cached.append(out)
        direct = [fast(a, b) for a, b in itertools.pairwise(inputs)]
    torch.testing.assert_close(torch.cat(cached), torch.cat(direct), atol=1e-6, rtol=0)


def test_bf16_flow_stays_close_to_fp32(model, keyframes) -> None:
    fast, _ = prepare_for_inference(model, "bf16")
    prev, cur = _inputs(keyframes[:2])
    with torch.inference_mode():
        reference = model.flow.estimate(prev, cur)
        lowered = fast.flow.estimate(prev, cur)
    end_point = torch.linalg.vector_norm(lowered - reference, dim=1)
    magnitude = torch.linalg.vector_norm(reference, dim=1)
    assert float(end_point.mean()) < 0.02 * float(magnitude.mean())


def _track(model, frames, precision) -> np.ndarray:
    tracker = Tracker(model, frame_stride=STRIDE, frame_period_ns=PERIOD_NS, precision=precision)
    answers = [tracker.push(f, i * STRIDE * PERIOD_NS) for i, f in enumerate(frames)]
    assert [a.state for a in answers[1:]] == [TrackState.TRACKING] * (len(frames) - 1)
    assert tracker.precision == precision
    return np.stack([a.pose for a in answers])


def test_the_bf16_tracker_trajectory_stays_close_to_the_fp32_one(model, keyframes) -> None:
    # bf16 asked for by name: "auto" is fp32 on a CPU without native bf16, where comparing the
    # default with fp32 would compare fp32 with itself (explicit bf16 runs there, emulated).
    reference = _track(model, keyframes, "fp32")
    lowered = _track(model, keyframes, "bf16")
    assert not np.array_equal(lowered, reference)  # it does run in bf16
    path = np.linalg.norm(np.diff(reference[:, :3, 3], axis=0), axis=1).sum()
    drift = np.linalg.norm(lowered[:, :3, 3] - reference[:, :3, 3], axis=1)
    assert drift.max() < MAX_TRANSLATION_ERROR * path


@pytest.mark.slow
def test_bf16_bounds_hold_for_the_shipped_checkpoint(keyframes, one_thread) -> None:
    from remote_core.models.checkpoint import load_checkpoint
    from remote_ros.assets import MissingAssetError, default_checkpoint

    try:
        trained, _ = load_checkpoint(default_checkpoint())
    except MissingAssetError as exc:
        pytest.skip(str(exc))
    size = tuple(trained.config.input_size)
    fast, _ = prepare_for_inference(trained, "bf16")
    inputs = [torch.from_numpy(prepare_frame(f, size))[None] for f in keyframes]
    with torch.inference_mode():
        pairs = list(itertools.pairwise(inputs))
        reference = torch.cat([trained(a, b) for a, b in pairs]).double().numpy()
        lowered = torch.cat([fast(a, b) for a, b in pairs]).double().numpy()
    translation, rotation = pose_errors(reference, lowered)
    # An interim 64x64 training checkpoint measured 0.7 % and 1.0 % at most (3.4 % rotation
    # before the BatchNorms were folded into their convolutions).
    assert translation.max() < MAX_TRANSLATION_ERROR, translation
    assert rotation.max() < MAX_ROTATION_ERROR, rotation
