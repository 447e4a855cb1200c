"""Which engine runs the network, on how many threads: the ``backend`` and ``threads`` options.

Backends (`BACKENDS`):

* ``torch``: the PoseNet itself through `prepare_for_inference` (fp32, or bf16 islands).
* ``onnxruntime``: the network exported as a per-frame encoder and a pair head on ONNX Runtime,
  fp32 or int8 (`remote_core.perf.onnx_backend`); CPU only.
* ``auto``: ``torch`` on a GPU, or on a CPU with AMX (torch's bf16 islands on AMX tiles win
  there: 13.3 pairs/s against ONNX Runtime int8's 7.6); elsewhere ONNX Runtime int8 when it
  passes its accuracy gate (`remote_core.perf.int8_gate`), else torch at the ``auto``
  precision, the gate's reasons logged. On an AVX-512 BF16 CPU without AMX, torch bf16
  is a little faster one pair at a time but int8 wins with two pairs in flight, as the node
  and `remote evaluate` run by default (10.3 against 7.6 pairs/s on an EPYC); on AVX2, issue
  14's feasibility run had ONNX Runtime fp32 slower than torch's cached pair and int8 the
  fastest per core (docs/benchmarks.md, `bash bench/cpu_kind_rows.sh`).
  An explicit precision narrows it: fp32 and bf16 run on torch, int8 on ONNX Runtime; a
  network that does not split into encoder and head (external or pair-centred flow) runs on
  torch.

OpenVINO is not a backend: on the AVX2 EPYC of issue 14 its fp32 lost to torch (layout reorders)
and its NNCF int8 moved the shipped model's rotation by up to 49 %.

Threads (`start_threads`, `probe_network_threads`): None leaves torch's thread count as the
caller set it; ``"auto"`` takes the free cores, then times one pair of the built network (torch
or ONNX Runtime) at 1 thread and at that count and keeps the faster; a count is used as given.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from remote_core.perf.cpu import cpu_info
from remote_core.perf.inference import PrecisionError
from remote_core.perf.threads import check_threads, free_cores, probe_threads

if TYPE_CHECKING:
    from remote_core.models.remote import PoseNet
    from remote_core.perf.inference import TrackerNetwork

BACKENDS = ("auto", "torch", "onnxruntime")
AUTO_THREADS = "auto"
_LOG = logging.getLogger(__name__)


def check_backend(value: Any) -> str:
    """The ``backend`` option checked; ValueError naming the choices otherwise."""
    if value not in BACKENDS:
        raise ValueError(f"{value!r} is not one of {list(BACKENDS)}")
    return str(value)


def check_thread_option(value: Any) -> int | str | None:
    """The ``threads`` option checked: None (torch's as set), ``"auto"`` or a count >= 1."""
    if value == AUTO_THREADS:
        return AUTO_THREADS
    return check_threads(value)


def parse_count(text: str, flag: str = "--threads") -> int | str:
    """A command-line count: ``"auto"`` or an integer >= 1; ValueError naming ``flag``
    otherwise (``--threads``, ``--workers``)."""
    if text == AUTO_THREADS:
        return AUTO_THREADS
    try:
        count = int(text)
    except ValueError:
        raise ValueError(f"{flag} must be 'auto' or an integer >= 1, got {text!r}") from None
    if count < 1:
        raise ValueError(f"{flag} must be >= 1, got {count}")
    return count


def check_backend_precision(backend: str, precision: str) -> None:
    """ValueError for a precision the backend cannot run: int8 needs ONNX Runtime (or auto),
    bf16 needs torch (or auto)."""
    if precision == "int8" and backend == "torch":
        raise ValueError("precision int8 runs on backend onnxruntime (or auto), not torch")
    if precision == "bf16" and backend == "onnxruntime":
        raise ValueError("precision bf16 runs on backend torch (or auto), not onnxruntime")


def start_threads(threads: int | str | None) -> int:
    """The thread count a build starts with for the ``threads`` option, set in torch (module
    doc): None: torch's as it is; a count; ``"auto"``: `free_cores` (`probe_network_threads`
    then narrows it once the network is built)."""
    threads = check_thread_option(threads)
    if threads is None:
        return torch.get_num_threads()
    count = free_cores() if threads == AUTO_THREADS else int(threads)
    torch.set_num_threads(count)
    return count


def probe_network_threads(
    net: TrackerNetwork, free: int, device: str | torch.device = "cpu"
) -> int:
    """The faster of 1 and ``free`` threads for one cached pair of ``net`` (the network a
    Tracker runs: torch's, or an `OnnxPoseNet`, whose sessions are rebuilt at each count), left
    set; ``free`` itself off the CPU or when it is 1. An `OnnxPoseNet` also tries ``free``
    threads given to the graph's independent branches instead of to each operator
    (``parallel_branches``) and keeps that when it is the fastest of the three."""
    if free <= 1 or torch.device(device).type != "cpu":
        return free
    height, width = net.config.input_size
    frame = torch.zeros(1, 3, height, width)

    def call() -> None:
        with torch.inference_mode():
            cache: Any = net.encode_frame(frame)  # the network's own frame cache, opaque here
            net.predict_pair(frame, frame, cache)

    set_threads: Callable[..., None] = getattr(net, "set_threads", torch.set_num_threads)
    best, times = probe_threads(call, (1, free), set_threads=set_threads)
    if getattr(net, "backend", "torch") != "onnxruntime":
        return best
    _, branch_times = probe_threads(
        call, (free,), set_threads=lambda count: set_threads(count, parallel_branches=True)
    )
    if branch_times[free] < times[best]:
        return free
    set_threads(best)
    return best


def has_amx() -> bool:
    """True on a CPU with AMX bf16 tiles, where ``auto`` keeps torch (module doc)."""
    return cpu_info().amx_bf16


def prepare_backend(
    model: PoseNet,
    backend: str,
    precision: str,
    device: str | torch.device,
    threads: int,
    frame_stride: int = 4,
    crop: Any = None,
) -> tuple[TrackerNetwork, str]:
    """(network for the Tracker, the backend that runs it) for ``model`` (a float32 PoseNet).

    The torch backend returns ``model`` itself (the Tracker prepares its precision); ONNX
    Runtime returns an `OnnxPoseNet` on ``threads`` threads, built for the tracker's
    ``frame_stride`` and ``crop`` (calibration and the accuracy gate). Backend and precision
    ``auto`` on a CPU build ONNX Runtime at precision ``auto`` (cached with its verdict) and
    run torch, with a warning naming the gate's reasons, when int8 was refused.
    PrecisionError for a backend the device cannot run or a precision the backend cannot run.
    """
    from remote_core.models.export import split_refusal
    from remote_core.perf.onnx_backend import build_onnx_posenet

    check_backend(backend)
    try:
        check_backend_precision(backend, precision)
    except ValueError as exc:
        raise PrecisionError(str(exc)) from None
    device = torch.device(device)
    if backend == "onnxruntime" and device.type != "cpu":
        raise PrecisionError(f"backend onnxruntime runs on the CPU, not {device}")
    if backend == "auto":
        if precision == "int8":
            if device.type != "cpu":
                raise PrecisionError(f"precision int8 runs on the CPU (ONNX Runtime), not {device}")
            return build_onnx_posenet(
                model, "int8", threads=threads, frame_stride=frame_stride, crop=crop
            ), "onnxruntime"
        if (
            device.type != "cpu"
            or precision in ("bf16", "fp32")
            or has_amx()
            or split_refusal(model) is not None
        ):
            return model, "torch"
        built = build_onnx_posenet(
            model, "auto", threads=threads, frame_stride=frame_stride, crop=crop
        )
        if built.inference_precision == "int8":
            return built, "onnxruntime"
        refused = (built.accuracy or {}).get("refused_int8", {})
        _LOG.warning(
            "backend auto: ONNX Runtime int8 refused by its accuracy gate (%s); running torch",
            "; ".join(refused.get("refusals", [])) or "no report",
        )
        return model, "torch"
    if backend == "torch":
        return model, "torch"
    return build_onnx_posenet(
        model, precision, threads=threads, frame_stride=frame_stride, crop=crop
    ), "onnxruntime"
