"""The ONNX Runtime inference backend: the network as a per-frame encoder and a pair head.

``build_onnx_posenet(model, precision, ...)`` exports ``model`` with
`remote_core.models.export.export_split_onnx` (so the anchor frame's features are reused, as in
``PoseNet.predict_pair``) and returns an `OnnxPoseNet`: an object with the PoseNet inference
interface (``config``, ``encode_frame``, ``predict_pair``, ``forward``) that the Tracker runs
like the torch network, on the CPU.

Precisions:

* ``fp32``: the exported graphs as they are (ONNX Runtime's graph optimisations on).
* ``int8``: post-training static quantisation in QDQ form (``onnxruntime.quantization``):
  per-channel int8 weights and uint8 activations of the convolutions and matrix products,
  calibrated (min/max) on held-out domain-randomised nasal and colon simulator sequences with
  the realistic camera, preprocessed like the tracker's (`remote_core.perf.int8_gate`); the
  pose output layer (F_P's last linear layer and the exp-map after it) stays float32. On a CPU
  without int8 dot products (no VNNI) activations use 7 bits (``reduce_range``), as the AVX2
  u8 x s8 instruction saturates otherwise.
* ``auto``: int8 when it passes the accuracy gate, else fp32 (the reason logged).

Every build measures its accuracy cost (`int8_gate.accuracy_cost`) on other held-out
randomised sequences than the calibration's: the trajectory chained from the backend's relative
poses against the one from fp32 torch, in metres and degrees, and both against the ground
truth. An int8 build outside the gate's two-sided bounds on that deviation (`int8_gate`) is
refused (`BackendAccuracyError`); ``auto`` falls back to fp32.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from remote_core.frames import CropSpec
from remote_core.models.export import export_split_onnx
from remote_core.models.remote import PoseNet
from remote_core.perf import int8_gate, onnx_cache
from remote_core.perf.cpu import cpu_info, read_cpuinfo
from remote_core.perf.gemm import native_int8
from remote_core.perf.int8_gate import accuracy_cost

ONNX_PRECISIONS = ("auto", "fp32", "int8")
#: Graph node name prefixes never quantised: the pose output layer and what follows it.
FLOAT32_NODES = ("/pose_decoder/head/", "/pose_output/")
#: Operators quantised to int8 (the arithmetic; the rest stays float32).
QUANTISED_OPS = ("Conv", "MatMul", "Gemm")
_LOG = logging.getLogger(__name__)


class BackendAccuracyError(ValueError):
    """An int8 build the accuracy gate refused (`int8_gate.refusals`)."""


@dataclass(frozen=True)
class OnnxFrameCache:
    """One frame's encoder outputs (opaque to callers), what ``predict_pair`` reuses."""

    arrays: tuple[NDArray[np.float32], ...]


def _session(graph: bytes, threads: int, parallel_branches: bool) -> Any:
    """An ONNX Runtime CPU session on ``threads`` threads: inside each operator (intra-op), or
    with ``parallel_branches`` one per independent branch of the graph (inter-op, ORT's parallel
    executor, each operator single-threaded)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    if parallel_branches:
        options.execution_mode = ort.ExecutionMode.ORT_PARALLEL
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = threads
    else:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])


class OnnxPoseNet(nn.Module):
    """The PoseNet inference interface on two ONNX Runtime sessions (module doc), built from
    the ``encoder`` and ``head`` graph files (read once: the files may go afterwards).

    ``inference_precision`` (fp32 or int8) and ``backend`` say what runs; ``accuracy`` is the
    `accuracy_cost` report of the build (None when not measured). Batch 1, CPU only; inputs and
    outputs are torch tensors as for PoseNet: RGB [1, 3, H, W] float in [0, 1] -> [1, 7].
    """

    backend = "onnxruntime"

    def __init__(
        self,
        model: PoseNet,
        encoder: Path,
        head: Path,
        names: tuple[str, ...],
        precision: str,
        threads: int,
    ):
        super().__init__()
        self.config = model.config
        self.names = names
        self.inference_precision = precision
        self.graphs = (encoder.read_bytes(), head.read_bytes())
        """The encoder's and the head's ONNX files, as bytes."""
        self.set_threads(threads)
        self.head_inputs = {i.name for i in self.head.get_inputs()}
        self.accuracy: dict[str, Any] | None = None
        self.cache_folder: Path | None = None
        """Where the build is kept on disk (`build_onnx_posenet`); None: not kept."""
        self.from_cache = False

    def set_threads(self, threads: int, parallel_branches: bool = False) -> None:
        """Run on ``threads`` threads from now on, intra-op or, with ``parallel_branches``, one
        per independent graph branch (`_session`); both sessions are rebuilt."""
        if threads < 1:
            raise ValueError(f"OnnxPoseNet: threads must be >= 1, got {threads}")
        self.threads = threads
        self.parallel_branches = parallel_branches
        self.encoder = _session(self.graphs[0], threads, parallel_branches)
        self.head = _session(self.graphs[1], threads, parallel_branches)

    def _check(self, frame: Tensor, name: str) -> NDArray[np.float32]:
        height, width = self.config.input_size
        if (
            not isinstance(frame, Tensor)
            or tuple(frame.shape) != (1, 3, height, width)
            or frame.device.type != "cpu"
        ):
            shape = tuple(frame.shape) if isinstance(frame, Tensor) else type(frame).__name__
            raise ValueError(
                f"OnnxPoseNet: {name} must be a CPU RGB tensor [1, 3, {height}, "
                f"{width}] (batch 1), got {shape}"
            )
        return np.ascontiguousarray(frame.detach().numpy(), dtype=np.float32)

    def encode_frame(self, frame: Tensor) -> OnnxFrameCache:
        """The encoder's outputs for ``frame`` [1, 3, H, W], for ``predict_pair``'s cache."""
        return OnnxFrameCache(tuple(self.encoder.run(None, {"frame": self._check(frame, "frame")})))

    def predict_pair(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: OnnxFrameCache | None = None,
        flow: Tensor | None = None,
    ) -> tuple[Tensor, OnnxFrameCache]:
        """Relative pose prev -> cur [1, 7] reusing ``prev_cache`` (None: computed), and
        ``cur``'s cache for the next pair. ``flow`` must be None (built-in flow only)."""
        if flow is not None:
            raise ValueError(
                "OnnxPoseNet: the exported graphs compute their own flow; flow must be None"
            )
        prev_array, cur_array = self._check(prev, "prev"), self._check(cur, "cur")
        if prev_cache is None:
            prev_cache = self.encode_frame(prev)
        elif not isinstance(prev_cache, OnnxFrameCache):
            raise ValueError(
                f"OnnxPoseNet.predict_pair: prev_cache must be an OnnxFrameCache "
                f"from this backend, got {type(prev_cache).__name__}"
            )
        cur_cache = self.encode_frame(cur)
        return self.head_pose(prev_array, cur_array, prev_cache, cur_cache), cur_cache

    def pair_head(
        self, prev: Tensor, cur: Tensor, prev_cache: OnnxFrameCache, cur_cache: OnnxFrameCache
    ) -> Tensor:
        """The pose [1, 7] prev -> cur from both frames and their ``encode_frame`` caches."""
        return self.head_pose(self._check(prev, "prev"), self._check(cur, "cur"), prev_cache,
                              cur_cache)  # fmt: skip

    def head_pose(
        self,
        prev: NDArray[np.float32],
        cur: NDArray[np.float32],
        prev_cache: OnnxFrameCache,
        cur_cache: OnnxFrameCache,
    ) -> Tensor:
        """The pair head alone on both frames (arrays [1, 3, H, W]) and their caches: [1, 7]."""
        feed = {"prev": prev, "cur": cur}
        for prefix, cache in (("prev", prev_cache), ("cur", cur_cache)):
            feed |= {
                f"{prefix}_{name}": array
                for name, array in zip(self.names, cache.arrays, strict=True)
            }
        feed = {k: v for k, v in feed.items() if k in self.head_inputs}
        return torch.from_numpy(self.head.run(None, feed)[0])

    def forward(self, prev: Tensor, cur: Tensor, flow: Tensor | None = None) -> Tensor:
        """Relative pose prev -> cur [1, 7], both frames encoded anew."""
        return self.predict_pair(prev, cur, None, flow)[0]


class _Calibration:
    """onnxruntime's CalibrationDataReader protocol over a list of feeds."""

    def __init__(self, feeds: list[dict[str, NDArray[np.float32]]]):
        self._feeds: Iterator[dict[str, NDArray[np.float32]]] = iter(feeds)

    def get_next(self) -> dict[str, NDArray[np.float32]] | None:
        return next(self._feeds, None)


def _reduce_range() -> bool:
    """7-bit activations: on a CPU without int8 dot products (module doc)."""
    return not native_int8(cpu_info(), read_cpuinfo()[1])


def _quantise(
    encoder: Path,
    head: Path,
    names: tuple[str, ...],
    sequences: list[list[Tensor]],
    folder: Path,
) -> tuple[Path, Path]:
    """int8 QDQ copies of the two graphs, calibrated on the frames of ``sequences`` (the
    encoder on each frame, the pair head on each consecutive pair of one sequence)."""
    import onnxruntime as ort
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static

    float_encoder = ort.InferenceSession(str(encoder), providers=["CPUExecutionProvider"])
    encoder_feeds, head_feeds = [], []
    for frames in sequences:
        arrays = [f.numpy() for f in frames]
        caches = [float_encoder.run(None, {"frame": a}) for a in arrays]
        encoder_feeds += [{"frame": a} for a in arrays]
        for i in range(1, len(arrays)):
            feed = {"prev": arrays[i - 1], "cur": arrays[i]}
            feed |= {f"prev_{n}": v for n, v in zip(names, caches[i - 1], strict=True)}
            feed |= {f"cur_{n}": v for n, v in zip(names, caches[i], strict=True)}
            head_feeds.append(feed)
    reduce_range = _reduce_range()
    outputs = []
    for source, feeds in ((encoder, encoder_feeds), (head, head_feeds)):
        graph = onnx.load(str(source))
        excluded = [n.name for n in graph.graph.node if n.name.startswith(FLOAT32_NODES)]
        wanted = {i.name for i in graph.graph.input}
        target = folder / f"{source.stem}_int8.onnx"
        root = logging.getLogger()
        level = root.level
        # The quantiser advises (root logger) on every bias the exporter left as a node output.
        root.setLevel(logging.ERROR)
        try:
            quantize_static(
                str(source),
                str(target),
                _Calibration([{k: v for k, v in f.items() if k in wanted} for f in feeds]),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                reduce_range=reduce_range,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                op_types_to_quantize=list(QUANTISED_OPS),
                nodes_to_exclude=excluded,
            )
        finally:
            root.setLevel(level)
        outputs.append(target)
    return outputs[0], outputs[1]


def build_onnx_posenet(
    model: PoseNet,
    precision: str = "auto",
    *,
    threads: int = 1,
    frame_stride: int = 4,
    crop: CropSpec | None = None,
    calibration_frames: int = 8,
    check_accuracy: bool = True,
) -> OnnxPoseNet:
    """``model`` (a float32 PoseNet, left unchanged) on ONNX Runtime at ``precision`` (module
    doc) on ``threads`` intra-op threads.

    ``frame_stride`` and ``crop`` are the tracker's (calibration and held-out frames are
    preprocessed like its input); ``calibration_frames`` keyframes of each calibration
    sequence calibrate int8. ``check_accuracy`` measures `accuracy_cost` (for fp32 too, as a
    report) and refuses an int8 build the gate refuses (`int8_gate.refusals`):
    BackendAccuracyError naming each bound it breaks for an explicit int8; for ``auto`` a
    logged warning and fp32, whose report keeps the refused build's under ``refused_int8``.
    ValueError for an unknown precision or a model that does not split
    into encoder and head. A finished build is kept on disk and reused by the next call with
    the same model and options (`remote_core.perf.onnx_cache`); ``cache_folder`` on the result
    says where (None: caching off or not writable), ``from_cache`` whether it was reused.
    """
    if precision not in ONNX_PRECISIONS:
        raise ValueError(
            f"onnxruntime backend: precision {precision!r} is not one of {list(ONNX_PRECISIONS)}"
        )
    model = model.to("cpu").eval()
    root = onnx_cache.cache_root()
    if root is None:
        return _build(model, precision, threads, frame_stride, crop, calibration_frames,
                      check_accuracy)  # fmt: skip
    recipe = {
        "precision": precision,
        "frame_stride": frame_stride,
        "crop": crop,
        "calibration_frames": calibration_frames,
        "check_accuracy": check_accuracy,
        "reduce_range": _reduce_range(),
        "accuracy_gate": int8_gate.GATE_RECIPE,
    }
    key = onnx_cache.build_key(model, recipe)
    entry = onnx_cache.load(root, key)
    if entry is not None:
        try:
            net = OnnxPoseNet(
                model, entry.encoder, entry.head, entry.names, entry.precision, threads
            )
        except Exception as exc:  # removed meanwhile, or not a graph ORT loads (its own errors)
            _LOG.warning(
                "rebuilding: the cached build %s could not be loaded: %s", entry.folder, exc
            )
        else:
            net.accuracy, net.cache_folder, net.from_cache = entry.accuracy, entry.folder, True
            return net
    net = _build(model, precision, threads, frame_stride, crop, calibration_frames, check_accuracy)
    net.cache_folder = onnx_cache.store(
        root, key, net.graphs, net.names, net.inference_precision, net.accuracy
    )
    return net


def _build(
    model: PoseNet,
    precision: str,
    threads: int,
    frame_stride: int,
    crop: CropSpec | None,
    calibration_frames: int,
    check_accuracy: bool,
) -> OnnxPoseNet:
    """`build_onnx_posenet` without the cache."""
    with tempfile.TemporaryDirectory(prefix="remote_onnx_") as tmp:
        folder = Path(tmp)
        encoder, head, names = export_split_onnx(model, folder)
        net = OnnxPoseNet(model, encoder, head, names, "fp32", threads)
        if precision == "fp32":
            if check_accuracy:
                net.accuracy = accuracy_cost(net, model, frame_stride, crop)
            return net
        sequences = int8_gate.calibration_sequences(
            model.config.input_size, frame_stride, crop, calibration_frames
        )
        q_encoder, q_head = _quantise(encoder, head, names, sequences, folder)
        quantised = OnnxPoseNet(model, q_encoder, q_head, names, "int8", threads)
    if not check_accuracy:
        return quantised
    quantised.accuracy = accuracy_cost(quantised, model, frame_stride, crop)
    refusals = quantised.accuracy["refusals"]
    if not refusals:
        return quantised
    reason = "; ".join(refusals)
    if precision == "int8":
        raise BackendAccuracyError(
            f"onnxruntime int8 refused by its accuracy gate on the held-out simulated "
            f"sequences: {reason}"
        )
    _LOG.warning("onnxruntime precision auto: int8 refused (%s); running fp32", reason)
    net.accuracy = accuracy_cost(net, model, frame_stride, crop) | {
        "refused_int8": quantised.accuracy
    }
    return net
