"""One set of tracker options for every caller: defaults <- checkpoint metadata <- overrides.

The ROS node, ``remote evaluate``, ``remote bench`` and validation during training build their
`Tracker` through `TrackerOptions`, so a checkpoint is tracked with the preprocessing it was
trained with wherever it runs ("same poses offline and live"):

1. defaults: the dataclass field defaults (the paper's k = 4, no crop, ...);
2. the checkpoint: its metadata ``frame_stride``, ``crop``, ``motion_prior`` (written by
   ``remote train``; a ``crop`` of None there means trained on whole frames),
   ``pair_error`` (``bench/fit_pair_error.py``), ``covariance_calibration``
   (``bench/fit_covariance.py``) and the keyframe rule
   (``keyframe_motion_px``, ``keyframe_max_span``: `remote_core.keyframes`), and the
   network input size of the model's config (``model.config.input_size``, (height, width),
   source ``model``);
3. overrides: explicit node parameters or command-line flags; an override of None is "not
   given" and leaves the value below it.

``backend`` (torch, onnxruntime, auto) and ``threads`` (None: torch's as the caller set it,
``"auto"``: the free cores, probed; a count) choose the engine and its CPU threads
(`remote_core.perf.backends`); `build` applies them.

Normalisation is not a tracker option: the network scales its [0, 1] RGB input itself (ImageNet
mean/std in the REMOTE extractors' forward), so it always matches the weights; `describe`
reports it as the model's.

Every effective value keeps where it came from (``default``, ``checkpoint``, ``model`` or
``override``, see `TrackerOptions.sources`) for the node's start-up log (`describe`). A bad value
raises ValueError naming the option and its source, e.g. ``checkpoint run/best.pt metadata
crop: ...``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike

from remote_core.covariance_calibration import CovarianceCalibration, describe_calibration
from remote_core.frames import CropSpec, FrameCheck, parse_crop
from remote_core.models.remote import PoseNet, at_input_size
from remote_core.motion_prior import MotionPrior
from remote_core.pair_error import PairError
from remote_core.perf.backends import (
    check_backend,
    check_backend_precision,
    check_thread_option,
    prepare_backend,
    probe_network_threads,
    start_threads,
)
from remote_core.perf.inference import PRECISIONS
from remote_core.tracker import Tracker

CHECKPOINT_KEYS = (
    "frame_stride",
    "crop",
    "motion_prior",
    "pair_error",
    "covariance_calibration",
    "keyframe_motion_px",
    "keyframe_max_span",
)
"""The checkpoint metadata entries that set tracker options (same names as the options)."""

_FRAME_CHECK = FrameCheck()


def _integer(value: Any) -> int:
    """``value`` as an int when it is an integral number (not a bool), else ValueError."""
    numbers = (int, np.integer, float, np.floating)
    if not isinstance(value, numbers) or isinstance(value, bool) or not float(value).is_integer():
        raise ValueError(f"expected an integer, got {value!r}")
    return int(value)


def _real(value: Any) -> float:
    """``value`` as a finite float (not a bool), else ValueError."""
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ValueError(f"expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"expected a finite number, got {value!r}")
    return float(value)


def _check_frame_stride(value: Any) -> int:
    stride = _integer(value)
    if stride < 1:
        raise ValueError(f"must be >= 1 (frame periods between keyframes), got {stride}")
    return stride


def _check_motion_px(value: Any) -> float:
    motion = _real(value)
    if motion < 0:
        raise ValueError(
            f"must be >= 0 pixels at the network input (0: fixed stride), got {motion}"
        )
    return motion


def _check_input_size(value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if len(items) != 2:
        raise ValueError(f"expected (height, width) in pixels, got {value!r}")
    height, width = (_integer(v) for v in items)
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1 pixel, got {height}x{width}")
    return height, width


def _check_tolerance(value: Any) -> float:
    tolerance = _real(value)
    if tolerance < 0:
        raise ValueError(f"must be >= 0 frame periods, got {tolerance}")
    return tolerance


def _check_period(value: Any) -> int | None:
    if value is None:
        return None
    period = _integer(value)
    if period <= 0:
        raise ValueError(f"must be a positive number of nanoseconds, got {period}")
    return period


def _check_bool(value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"expected true or false, got {value!r}")
    return bool(value)


def _check_precision(value: Any) -> str:
    if value not in PRECISIONS:
        raise ValueError(f"{value!r} is not one of {list(PRECISIONS)}")
    return str(value)


def _check_level(value: Any) -> float:
    level = _real(value)
    if not 0.0 <= level <= 1.0:
        raise ValueError(f"must be an intensity in [0, 1], got {level}")
    return level


def _check_interval(value: Any) -> int:
    interval = _integer(value)
    if interval < 0:
        raise ValueError(f"must be >= 0 pairs (0: never), got {interval}")
    return interval


_Record = MotionPrior | PairError | CovarianceCalibration


def _metadata_record(record: type[_Record]) -> Callable[[Any], Any]:
    """The check of a checkpoint metadata record: None, a ``record`` already, or its metadata
    form (``record.from_metadata``; its error, a ValueError, names the key)."""

    def check(value: Any) -> _Record | None:
        if value is None or isinstance(value, record):
            return value
        try:
            return record.from_metadata(value)
        except ValueError as exc:
            raise ValueError(str(exc)) from None

    return check


_CHECKS = {
    "frame_stride": _check_frame_stride,
    "keyframe_motion_px": _check_motion_px,
    "keyframe_max_span": _check_frame_stride,
    "input_size": _check_input_size,
    "crop": parse_crop,
    "pairing_tolerance": _check_tolerance,
    "frame_period_ns": _check_period,
    "reuse_features": _check_bool,
    "precision": _check_precision,
    "backend": check_backend,
    "threads": check_thread_option,
    "dark_level": _check_level,
    "bright_level": _check_level,
    "min_contrast": _check_level,
    "fusion": _check_bool,
    "image_check": _check_bool,
    "consistency_interval": _check_interval,
    "motion_prior": _metadata_record(MotionPrior),
    "pair_error": _metadata_record(PairError),
    "covariance_calibration": _metadata_record(CovarianceCalibration),
}


@dataclass(frozen=True)
class TrackerOptions:
    """Everything a `Tracker` takes except the model, the device and the initial pose.

    Build one with `resolve` (defaults <- checkpoint <- overrides, module docstring) or directly
    (then every value is ``default`` or ``override``: see `sources`). Values are checked: a bad
    one raises ValueError naming the option.
    """

    frame_stride: int = 4
    """k: keyframes are k frame periods apart (by stamp); the paper's 4. With
    ``keyframe_motion_px``: the earliest keyframe."""
    keyframe_motion_px: float = 0.0
    """Median image motion (pixels at the network input) from which a frame at or after
    ``frame_stride`` is the next keyframe (`remote_core.keyframes`); 0: the fixed stride."""
    keyframe_max_span: int = 16
    """With ``keyframe_motion_px``: the latest keyframe, in frame periods after the anchor."""
    input_size: tuple[int, int] | None = None
    """Network input (height, width) in pixels; None: the model's config."""
    crop: CropSpec | None = None
    """(x, y, width, height) in native pixels, or ``"center"`` (the centred square of each
    frame), cut before resizing; None: the whole frame."""
    pairing_tolerance: float = 1.0
    """How far (frame periods) a keyframe's span may be late; see `remote_core.tracker`."""
    frame_period_ns: int | None = None
    """Nominal frame period in nanoseconds; None: estimated from the stamps."""
    reuse_features: bool = True
    """Reuse the anchor frame's features (same poses, one feature pass less per pair)."""
    precision: str = "auto"
    """Network arithmetic: auto, fp32, bf16 (torch) or int8 (onnxruntime)
    (`remote_core.perf.inference`, `remote_core.perf.backends`)."""
    backend: str = "torch"
    """Inference engine: torch, onnxruntime or auto (`remote_core.perf.backends`)."""
    threads: int | str | None = None
    """CPU threads: a count >= 1, ``"auto"`` (the free cores, a 1-vs-N probe) or None (torch's
    thread count as the caller left it)."""
    dark_level: float = _FRAME_CHECK.dark_level
    """Mean intensity (0..1) below which a frame is skipped as bad (`FrameCheck`)."""
    bright_level: float = _FRAME_CHECK.bright_level
    """Mean intensity (0..1) above which a frame is skipped as bad."""
    min_contrast: float = _FRAME_CHECK.min_contrast
    """Per-channel intensity std (0..1) below which a frame is skipped as bad."""
    fusion: bool = True
    """Chain each pair's motion fused with the motion prior (`remote_core.fusion`); False: the
    network's own motion (the paper's raw numbers)."""
    image_check: bool = True
    """Run the label-free image check on each pair (`remote_core.consistency`)."""
    consistency_interval: int = 8
    """Every n-th pair also predicts the double pair for the self-consistency check; 0: never."""
    motion_prior: MotionPrior | None = None
    """The training data's per-pair motion (checkpoint metadata ``motion_prior``): the fusion
    filter's anchor; None: zero motion."""
    pair_error: PairError | None = None
    """The network's measured per-pair error (checkpoint metadata ``pair_error``): the least
    variance the fusion filter gives the network; None: none known."""
    covariance_calibration: CovarianceCalibration | None = None
    """The fused covariance's calibration (checkpoint metadata ``covariance_calibration``: a
    variance scale and the pair errors' correlation time, `remote_core.covariance_calibration`);
    None: the filter's variance, pairs independent."""
    sources: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)
    """Option name -> where its value came from: default, checkpoint, model or override."""

    def __post_init__(self) -> None:
        for name in option_names():
            try:
                object.__setattr__(self, name, _CHECKS[name](getattr(self, name)))
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None
        if self.bright_level <= self.dark_level:
            raise ValueError(_level_order(self.dark_level, self.bright_level))
        try:
            check_backend_precision(self.backend, self.precision)
        except ValueError as exc:
            raise ValueError(f"backend {self.backend}: {exc}") from None
        unknown = set(self.sources) - set(option_names())
        if unknown:
            raise ValueError(f"sources: unknown options {sorted(unknown)}")
        full = {name: self.sources.get(name, "default") for name in option_names()}
        object.__setattr__(self, "sources", MappingProxyType(full))
        if self.keyframe_motion_px > 0 and self.keyframe_max_span < self.frame_stride:
            latest = f"keyframe_max_span {self.keyframe_max_span} ({full['keyframe_max_span']})"
            earliest = f"frame_stride {self.frame_stride} ({full['frame_stride']})"
            raise ValueError(f"{latest} is below {earliest}: the latest keyframe comes first")

    @classmethod
    def resolve(
        cls,
        metadata: Mapping[str, Any] | None = None,
        overrides: Mapping[str, Any] | None = None,
        *,
        model: torch.nn.Module | None = None,
        checkpoint: str | Path | None = None,
        override_label: str = "override",
    ) -> TrackerOptions:
        """Merge defaults <- ``metadata`` (a checkpoint's) <- ``overrides``.

        ``metadata``: the checkpoint's metadata dict; of it, `CHECKPOINT_KEYS` are used.
        ``model``: its ``config.input_size`` is the input size unless overridden (source
        ``model``). ``overrides``: option name -> value, None meaning not given. ``checkpoint``
        (the file) and ``override_label`` (e.g. "parameter", "option") only name the source in
        errors: ValueError ``checkpoint X.pt metadata crop: ...`` or ``parameter crop: ...``.
        """
        names = option_names()
        unknown = sorted(set(overrides or {}) - set(names))
        if unknown:
            raise ValueError(f"{override_label}: unknown tracker options {unknown}")
        values: dict[str, Any] = {}
        sources: dict[str, str] = {}
        where = "checkpoint" if checkpoint is None else f"checkpoint {checkpoint}"
        for key in CHECKPOINT_KEYS:
            if metadata is not None and key in metadata:
                if key != "crop" and metadata[key] is None:
                    continue  # not recorded; a crop of None is "whole frames"
                values[key] = _checked(key, metadata[key], f"{where} metadata")
                sources[key] = "checkpoint"
        size = _model_input_size(model)
        if size is not None:
            values["input_size"] = _checked("input_size", size, "model config")
            sources["input_size"] = "model"
        for key, value in (overrides or {}).items():
            if value is not None:
                values[key] = _checked(key, value, override_label)
                sources[key] = "override"
        dark = values.get("dark_level", cls.dark_level)
        bright = values.get("bright_level", cls.bright_level)
        if bright <= dark:
            dark_from = sources.get("dark_level", "default")
            bright_from = sources.get("bright_level", "default")
            raise ValueError(_level_order(dark, bright, dark_from, bright_from))
        return cls(**values, sources=sources)

    def tracker_kwargs(self) -> dict[str, Any]:
        """The `Tracker` constructor's keyword arguments for these options."""
        kwargs = {name: getattr(self, name) for name in option_names()}
        check = FrameCheck(
            kwargs.pop("dark_level"), kwargs.pop("bright_level"), kwargs.pop("min_contrast")
        )
        del kwargs["backend"], kwargs["threads"]  # applied by `build`
        return kwargs | {"frame_check": check}

    def build(
        self,
        model: PoseNet,
        *,
        device: str | torch.device = "cpu",
        initial_pose: ArrayLike | None = None,
    ) -> Tracker:
        """A `Tracker` around ``model`` on ``device`` with these options; ``initial_pose``
        T_world_cam [4, 4] of the first frame (None: identity).

        Sets torch's thread count for ``threads`` and runs ``model`` on ``backend`` (an ONNX
        Runtime build exports, calibrates and checks its accuracy: seconds); the tracker's
        ``threads`` and ``backend`` attributes say what was chosen. PrecisionError
        (a ValueError) for a backend or precision the device cannot run.
        """
        threads = start_threads(self.threads)
        if self.input_size is not None:
            model = at_input_size(model, self.input_size)
        net, backend = prepare_backend(
            model, self.backend, self.precision, device, threads, self.frame_stride, self.crop
        )
        tracker = Tracker(net, device=device, initial_pose=initial_pose, **self.tracker_kwargs())
        if self.threads == "auto":
            threads = probe_network_threads(tracker.model, threads, device)
        tracker.threads, tracker.backend = threads, backend
        return tracker

    def describe(self) -> str:
        """One line for logs: every option with its source, and where normalisation happens,
        e.g. ``frame_stride=4 (checkpoint), crop=center (checkpoint), input_size=128x128
        (model), ...``."""
        parts = [f"{name}={self._text(name)} ({self.sources[name]})" for name in option_names()]
        return ", ".join([*parts, "normalisation=in the network (model)"])

    def _text(self, name: str) -> str:
        value = getattr(self, name)
        if name == "input_size":
            return "the model's" if value is None else f"{value[0]}x{value[1]}"
        if name == "crop":
            if value is None or isinstance(value, str):
                return "none" if value is None else value
            return str(list(value))
        if name == "frame_period_ns":
            return "estimated" if value is None else f"{value * 1e-6:g}ms"
        if name == "reuse_features":
            return "on" if value else "off"
        if name == "threads" and value is None:
            return "torch's"
        if name in ("fusion", "image_check"):
            return "on" if value else "off"
        if name == "covariance_calibration":
            return describe_calibration(value)
        if name in ("motion_prior", "pair_error"):
            if value is None:
                return "none"
            longer = getattr(value, "at_spans", ())
            spans = "".join(f", {e.pairs} at {e.span:.1f}" for e in longer)
            return f"{value.pairs} pairs at k={value.stride}{spans}"
        return str(value)


def option_names() -> tuple[str, ...]:
    """The names of the `TrackerOptions` options, in order (without ``sources``)."""
    return tuple(f.name for f in fields(TrackerOptions) if f.name != "sources")


def _level_order(dark: float, bright: float, dark_from: str = "", bright_from: str = "") -> str:
    """The error text for a dark level not below the bright level (sources in brackets)."""
    dark_text = f"dark_level {dark}" + (f" ({dark_from})" if dark_from else "")
    bright_text = f"bright_level {bright}" + (f" ({bright_from})" if bright_from else "")
    return f"{dark_text} must be below {bright_text}"


def _checked(name: str, value: Any, where: str) -> Any:
    """``value`` of option ``name`` checked; ValueError ``{where} {name}: ...`` otherwise."""
    try:
        return _CHECKS[name](value)
    except ValueError as exc:
        raise ValueError(f"{where} {name}: {exc}") from None


def _model_input_size(model: torch.nn.Module | None) -> tuple[int, int] | None:
    """``model.config.input_size`` (height, width), or None without a model or a config."""
    size = getattr(getattr(model, "config", None), "input_size", None)
    return None if size is None else (size[0], size[1])


class LoadedTracker(NamedTuple):
    """What `load_tracker` returns."""

    tracker: Tracker
    options: TrackerOptions
    metadata: dict[str, Any]
    """The checkpoint's metadata, as stored."""


def load_tracker(
    path: str | Path,
    *,
    device: str | torch.device = "cpu",
    initial_pose: ArrayLike | None = None,
    override_label: str = "override",
    **overrides: Any,
) -> LoadedTracker:
    """Load checkpoint ``path`` (weights_only=True) and build its tracker with the merged options.

    ``overrides`` are `TrackerOptions` fields (None: not given, the checkpoint's or the default
    applies). Raises ``remote_core.models.checkpoint.CheckpointError`` for a missing or bad
    file, ValueError naming the option and its source for a bad value.
    """
    from remote_core.models.checkpoint import load_checkpoint

    model, metadata = load_checkpoint(path, map_location=device)
    options = TrackerOptions.resolve(
        metadata, overrides, model=model, checkpoint=path, override_label=override_label
    )
    tracker = options.build(model, device=device, initial_pose=initial_pose)
    return LoadedTracker(tracker, options, metadata)
