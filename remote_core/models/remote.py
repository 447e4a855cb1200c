"""The assembled pose network (REMOTE, its ablation variants and the baselines): ``PoseNet``.

Data flow for a pair (frame i-k = ``prev``, frame i = ``cur``), paper Fig. 2 and Eq. 4:

    f_{i-k} = F_S(prev), f_i = F_S(cur)                       modality S
    f_m     = F_S(encode(flow(prev, cur)))                    modality O (FastFlowNet or given)
    f_j     = F_J([prev, cur])                                modality C
    pose    = PoseOutput(F_P(f_i (+) f_{i-k} (+) f_m (+) f_j))  concatenated in this order

Inputs are RGB float32 in [0, 1] at the config's input size; the network normalises them itself
(ImageNet mean/std for the extractors, FastFlowNet's own preparation for the flow) so that an
exported graph is self-contained. The output [B, 7] is the relative pose prev -> cur,
``[tx, ty, tz, qw, qx, qy, qz]``: metres and a unit quaternion with w >= 0, in the camera
frame of ``prev`` (the label is inv(T_prev) @ T_cur).

Per-frame work (F_S on a frame, FastFlowNet's pyramid of a frame) is collected in a
``FrameCache``, so ``predict_pair`` reuses frame i-k's and pays one new image per pair.

Each part is built by name through its slot's registry (registry.py): ``FLOW_ESTIMATORS``,
``SHARED_EXTRACTORS``, ``JOINT_EXTRACTORS`` (whose blocks build ``ATTENTIONS``) and
``POSE_DECODERS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import torch
from torch import Tensor, nn

from remote_core.models.config import RemoteConfig, get_config
from remote_core.models.decoders import build_decoder
from remote_core.models.flow_encoding import FlowEncoding
from remote_core.models.pose_output import PoseOutput
from remote_core.models.registry import FLOW_ESTIMATORS, JOINT_EXTRACTORS, SHARED_EXTRACTORS

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: The four parameter-holding parts of every PoseNet, as ``remote model info`` reports them.
MODULE_NAMES = ("flow", "shared_extractor", "joint_extractor", "pose_decoder")


@dataclass(frozen=True)
class FrameCache:
    """Per-frame features of one frame (opaque to callers): F_S output and flow pyramid."""

    batch: int
    size: tuple[int, int]
    shared: Tensor | None
    flow_pyramid: dict[int, Tensor] | None


@dataclass(frozen=True)
class PairOutput:
    """``PoseNet.predict_detailed``'s answer for a batch of pairs."""

    pose: Tensor
    """Relative pose prev -> cur [B, 7]."""
    log_scale: Tensor | None
    """Laplace log-scales [B, 6] of ``[t (m), log q (rad)]`` (None without the head)."""
    flow: Tensor | None
    """Flow prev -> cur [B, 2, H, W], pixels at the input size (None without modality O)."""
    cache: FrameCache
    """``cur``'s features, for the next pair."""


def head_output(net: Any, prev: Tensor, cur: Tensor, prev_cache: Any, cur_cache: Any) -> PairOutput:
    """``net``'s pair head as a `PairOutput`: its ``pair_head_detailed`` where it has one (a
    PoseNet), else its plain ``pair_head`` with no uncertainty and no flow (an ONNX net)."""
    detailed = getattr(net, "pair_head_detailed", None)
    if detailed is not None:
        return detailed(prev, cur, prev_cache, cur_cache)
    return PairOutput(net.pair_head(prev, cur, prev_cache, cur_cache), None, None, cur_cache)


def pair_output(net: Any, prev: Tensor, cur: Tensor, prev_cache: Any = None) -> PairOutput:
    """``net``'s whole pair as a `PairOutput`: ``predict_detailed`` where it has one, else
    ``predict_pair`` with no uncertainty and no flow."""
    detailed = getattr(net, "predict_detailed", None)
    if detailed is not None:
        return detailed(prev, cur, prev_cache)
    pose, cache = net.predict_pair(prev, cur, prev_cache)
    return PairOutput(pose, None, None, cache)


class PoseNet(nn.Module):
    """Relative pose network built from a ``RemoteConfig`` (module doc)."""

    mean: Tensor
    """ImageNet mean [1, 3, 1, 1] of the extractors' normalisation (a buffer)."""
    std: Tensor
    """ImageNet std [1, 3, 1, 1] of the extractors' normalisation (a buffer)."""

    def __init__(self, config: RemoteConfig):
        super().__init__()
        self.config = config
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        modalities = config.modalities
        self.flow = (
            FLOW_ESTIMATORS.build(config.flow_source, centering=config.flow_centering)
            if config.builtin_flow
            else None
        )
        self.flow_encoding = (
            FlowEncoding(config.flow_value, config.flow_magnitude_scale)
            if config.uses_flow
            else None
        )
        self.shared_extractor = (
            SHARED_EXTRACTORS.build(config.shared_extractor)
            if config.uses_shared_extractor
            else None
        )
        attention = config.attention if config.joint_attention else None
        self.joint_extractor = (
            JOINT_EXTRACTORS.build(config.joint_extractor, attention=attention)
            if "C" in modalities
            else None
        )
        fused = 0
        if self.shared_extractor is not None:
            fused += self.shared_extractor.out_channels * (
                2 * ("S" in modalities) + ("O" in modalities)
            )
        if self.joint_extractor is not None:
            fused += self.joint_extractor.out_channels
        self.fused_channels = fused
        self.pose_decoder = build_decoder(config.pose_decoder, fused, config.decoder_dwconv_groups)
        self.pose_output = PoseOutput(config.translation_scale, config.rotation_scale)
        self.uncertainty_head = (
            UncertaintyHead(
                cast(int, self.pose_decoder.pooled_channels),
                config.translation_scale,
                config.rotation_scale,
            )
            if config.uncertainty_head
            else None
        )

    # -- public API -------------------------------------------------------------------------

    def forward(self, prev: Tensor, cur: Tensor, flow: Tensor | None = None) -> Tensor:
        """Relative pose prev -> cur [B, 7]; ``flow`` [B, 2, H, W] pixels overrides FastFlowNet."""
        self._check_frames(prev, cur)
        batch = prev.shape[0]
        both = self._encode(torch.cat([prev, cur], dim=0), with_pyramid=flow is None)
        prev_cache, cur_cache = _split_cache(both, batch)
        return self._predict(prev, cur, prev_cache, cur_cache, flow)

    def encode_frame(self, frame: Tensor) -> FrameCache:
        """Per-frame features of ``frame`` [B, 3, H, W], for ``predict_pair``'s ``prev_cache``."""
        self._check_frames(frame, frame)
        return self._encode(frame, with_pyramid=True)

    def predict_pair(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache | None = None,
        flow: Tensor | None = None,
    ) -> tuple[Tensor, FrameCache]:
        """Same result as ``forward(prev, cur, flow)``, reusing ``prev``'s cached features.

        ``prev_cache`` is the ``FrameCache`` returned when ``prev`` was the current frame of an
        earlier call (or from ``encode_frame``); None computes it. Returns the pose [B, 7] and
        ``cur``'s cache for the next pair.
        """
        self._check_frames(prev, cur)
        if prev_cache is None:
            prev_cache = self._encode(prev, with_pyramid=True)
        elif (
            not isinstance(prev_cache, FrameCache)
            or prev_cache.batch != prev.shape[0]
            or prev_cache.size != tuple(prev.shape[-2:])
        ):
            raise ValueError(
                "PoseNet.predict_pair: prev_cache is not the FrameCache of a "
                f"[{prev.shape[0]}, 3, {prev.shape[2]}, {prev.shape[3]}] frame "
                "from this network"
            )
        cur_cache = self._encode(cur, with_pyramid=True)
        return self._predict(prev, cur, prev_cache, cur_cache, flow), cur_cache

    def pair_head(
        self, prev: Tensor, cur: Tensor, prev_cache: FrameCache, cur_cache: FrameCache
    ) -> Tensor:
        """The pose [B, 7] prev -> cur from both frames and their ``encode_frame`` caches: what
        ``predict_pair`` runs once ``cur`` is encoded (so another thread may encode it)."""
        self._check_frames(prev, cur)
        return self._predict(prev, cur, prev_cache, cur_cache, None)

    @property
    def has_uncertainty(self) -> bool:
        """Whether the network predicts a per-pair uncertainty (config ``uncertainty_head``)."""
        return self.uncertainty_head is not None

    def forward_uncertain(
        self, prev: Tensor, cur: Tensor, flow: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``forward`` and the uncertainty head's Laplace log-scales [B, 6] (``[t (m), log q
        (rad)]`` components, log of b): ValueError for a network without the head."""
        self._check_frames(prev, cur)
        batch = prev.shape[0]
        both = self._encode(torch.cat([prev, cur], dim=0), with_pyramid=flow is None)
        prev_cache, cur_cache = _split_cache(both, batch)
        return self._predict_uncertain(prev, cur, prev_cache, cur_cache, flow)

    def predict_uncertain(
        self, prev: Tensor, cur: Tensor, prev_cache: FrameCache | None = None
    ) -> tuple[Tensor, Tensor, FrameCache]:
        """``predict_pair`` with the Laplace log-scales [B, 6] of ``forward_uncertain``:
        returns (pose [B, 7], log-scales [B, 6], ``cur``'s cache)."""
        self._check_frames(prev, cur)
        if prev_cache is None:
            prev_cache = self._encode(prev, with_pyramid=True)
        cur_cache = self._encode(cur, with_pyramid=True)
        pose, log_scale = self._predict_uncertain(prev, cur, prev_cache, cur_cache, None)
        return pose, log_scale, cur_cache

    def predict_detailed(
        self, prev: Tensor, cur: Tensor, prev_cache: FrameCache | None = None
    ) -> PairOutput:
        """``predict_pair`` with what else the pair gives: the uncertainty head's log-scales
        (None without the head) and the optical flow the network computed (None without the
        flow modality), for the tracker's fusion and label-free checks."""
        self._check_frames(prev, cur)
        if prev_cache is None:
            prev_cache = self._encode(prev, with_pyramid=True)
        cur_cache = self._encode(cur, with_pyramid=True)
        return self._predict_detailed(prev, cur, prev_cache, cur_cache, None)

    def pair_head_detailed(
        self, prev: Tensor, cur: Tensor, prev_cache: FrameCache, cur_cache: FrameCache
    ) -> PairOutput:
        """`pair_head` with `predict_detailed`'s uncertainty and flow."""
        self._check_frames(prev, cur)
        return self._predict_detailed(prev, cur, prev_cache, cur_cache, None)

    def module_parameter_counts(self) -> dict[str, int]:
        """Parameters of each part in ``MODULE_NAMES`` (0 for an absent part)."""
        counts = {
            name: sum(p.numel() for p in getattr(self, name).parameters())
            if getattr(self, name) is not None
            else 0
            for name in (*MODULE_NAMES, "uncertainty_head")
        }
        total = sum(p.numel() for p in self.parameters())
        if sum(counts.values()) != total:
            raise RuntimeError(
                f"PoseNet: parameters outside {MODULE_NAMES}: {total - sum(counts.values())}"
            )
        if self.uncertainty_head is None:
            del counts["uncertainty_head"]
        return counts

    # -- internals --------------------------------------------------------------------------

    def _normalise(self, rgb: Tensor) -> Tensor:
        return (rgb - self.mean) / self.std

    def _check_frames(self, prev: Tensor, cur: Tensor) -> None:
        height, width = self.config.input_size
        for name, x in (("prev", prev), ("cur", cur)):
            if (
                not isinstance(x, Tensor)
                or x.ndim != 4
                or x.shape[1] != 3
                or tuple(x.shape[-2:]) != (height, width)
                or not x.is_floating_point()
            ):
                shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
                raise ValueError(
                    f"PoseNet: {name} must be a float RGB tensor [B, 3, {height}, "
                    f"{width}] (config {self.config.name!r}), got {shape}"
                )
        if prev.shape != cur.shape:
            raise ValueError(
                f"PoseNet: prev {tuple(prev.shape)} and cur {tuple(cur.shape)} differ in shape"
            )

    def _encode(self, frames: Tensor, with_pyramid: bool) -> FrameCache:
        shared = None
        if self.shared_extractor is not None and "S" in self.config.modalities:
            shared = self.shared_extractor(self._normalise(frames))
        pyramid = None
        if with_pyramid and self.flow is not None and self.flow.centering == "frame":
            pyramid = self.flow.frame_pyramid(frames)
        return FrameCache(frames.shape[0], (frames.shape[-2], frames.shape[-1]), shared, pyramid)

    def _flow(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache,
        cur_cache: FrameCache,
        flow: Tensor | None,
    ) -> Tensor:
        if flow is not None:
            expected = (prev.shape[0], 2, *prev.shape[-2:])
            if not isinstance(flow, Tensor) or tuple(flow.shape) != expected:
                shape = tuple(flow.shape) if isinstance(flow, Tensor) else type(flow).__name__
                raise ValueError(
                    f"PoseNet: flow must be [B, 2, H, W] = {list(expected)} "
                    f"(pixels at input size), got {shape}"
                )
            return flow
        if self.flow is None:
            raise ValueError(
                f"PoseNet: config {self.config.name!r} has flow_source 'external': "
                "pass the flow [B, 2, H, W] (pixels) to forward/predict_pair"
            )
        if self.flow.centering != "frame":
            return self.flow.estimate(prev, cur)
        first = prev_cache.flow_pyramid or self.flow.frame_pyramid(prev)
        second = cur_cache.flow_pyramid or self.flow.frame_pyramid(cur)
        return self.flow.flow_from_pyramids(first, second, (prev.shape[-2], prev.shape[-1]))

    def _predict(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache,
        cur_cache: FrameCache,
        flow: Tensor | None,
    ) -> Tensor:
        fused, _flow = self._fuse(prev, cur, prev_cache, cur_cache, flow)
        return self.pose_output(self.pose_decoder(fused))

    def _predict_uncertain(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache,
        cur_cache: FrameCache,
        flow: Tensor | None,
    ) -> tuple[Tensor, Tensor]:
        if self.uncertainty_head is None:
            raise ValueError(
                f"PoseNet: config {self.config.name!r} has no uncertainty head "
                "(uncertainty_head: false)"
            )
        detail = self._predict_detailed(prev, cur, prev_cache, cur_cache, flow)
        assert detail.log_scale is not None
        return detail.pose, detail.log_scale

    def _predict_detailed(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache,
        cur_cache: FrameCache,
        flow: Tensor | None,
    ) -> PairOutput:
        fused, used_flow = self._fuse(prev, cur, prev_cache, cur_cache, flow)
        pooled = self._decoder_step("pooled", fused)
        pose = self.pose_output(self._decoder_step("head_of", pooled))
        log_scale = None if self.uncertainty_head is None else self.uncertainty_head(pooled)
        return PairOutput(pose, log_scale, used_flow, cur_cache)

    def _decoder_step(self, name: str, x: Tensor) -> Tensor:
        """The pose decoder's ``pooled`` or ``head_of``, also when inference wrapped the decoder
        (a bf16 island, `remote_core.perf.inference`, offers ``run_method`` for that)."""
        run_method = getattr(self.pose_decoder, "run_method", None)
        if run_method is not None:
            return run_method(name, x)
        return getattr(self.pose_decoder, name)(x)

    def _fuse(
        self,
        prev: Tensor,
        cur: Tensor,
        prev_cache: FrameCache,
        cur_cache: FrameCache,
        flow: Tensor | None,
    ) -> tuple[Tensor, Tensor | None]:
        """The fused features [B, C, h, w] of a pair and the flow [B, 2, H, W] (pixels) the
        O modality used (None without it)."""
        modalities = self.config.modalities
        features: list[Tensor] = []
        # Each modality's parts exist by construction (__init__, _encode) when it is configured.
        if "S" in modalities:
            assert cur_cache.shared is not None and prev_cache.shared is not None
            features += [cur_cache.shared, prev_cache.shared]
        if "O" in modalities:
            assert self.shared_extractor is not None and self.flow_encoding is not None
            flow = self._flow(prev, cur, prev_cache, cur_cache, flow)
            features.append(self.shared_extractor(self._normalise(self.flow_encoding(flow))))
        if "C" in modalities:
            assert self.joint_extractor is not None
            pair = torch.cat([self._normalise(prev), self._normalise(cur)], dim=1)
            features.append(self.joint_extractor(pair))
        fused = torch.cat(features, dim=1) if len(features) > 1 else features[0]
        return fused, flow if "O" in modalities else None


class UncertaintyHead(nn.Module):
    """Per-pair uncertainty: pooled decoder features [B, C] -> Laplace log-scales [B, 6].

    ``log b = linear(features) + log(output scale)`` per component, the output scale being the
    config's ``translation_scale`` (m) for t and ``rotation_scale`` (rad of log q) for the
    rotation, so a zero output is an uncertainty of one output unit. Trained with
    ``remote_core.losses.LaplaceNLL``; the standard deviation of a component is ``sqrt(2) b``.
    """

    offset: Tensor

    def __init__(self, in_channels: int, translation_scale: float, rotation_scale: float):
        super().__init__()
        self.linear = nn.Linear(in_channels, 6)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)
        scales = torch.tensor(3 * [translation_scale] + 3 * [rotation_scale])
        self.register_buffer("offset", scales.log(), persistent=False)

    def forward(self, pooled: Tensor) -> Tensor:
        return self.linear(pooled) + self.offset


def _split_cache(cache: FrameCache, batch: int) -> tuple[FrameCache, FrameCache]:
    """Split the cache of a [prev; cur] batch into the two frames' caches."""

    def part(sl: slice) -> FrameCache:
        shared = cache.shared[sl] if cache.shared is not None else None
        pyramid = (
            {k: v[sl] for k, v in cache.flow_pyramid.items()}
            if cache.flow_pyramid is not None
            else None
        )
        return FrameCache(batch, cache.size, shared, pyramid)

    return part(slice(0, batch)), part(slice(batch, None))


def build_model(config: RemoteConfig | str = "remote") -> PoseNet:
    """A freshly initialised ``PoseNet`` for a config or a config name."""
    if isinstance(config, str):
        config = get_config(config)
    if not isinstance(config, RemoteConfig):
        raise TypeError(
            f"build_model: expected a RemoteConfig or a config name, got {type(config).__name__}"
        )
    return PoseNet(config)


def at_input_size(model: PoseNet, size: tuple[int, int]) -> PoseNet:
    """``model`` when it is configured for ``size`` (height, width, pixels), else a copy
    configured for ``size`` with the same weights, mode, dtype and device (the layers do not
    depend on the input size; ValueError for a config whose weights do not fit it)."""
    size = (int(size[0]), int(size[1]))
    if tuple(model.config.input_size) == size:
        return model
    parameter = next(model.parameters())
    resized = build_model(model.config.replace(input_size=size))
    try:
        resized.load_state_dict(model.state_dict())
    except RuntimeError as exc:
        raise ValueError(
            f"config {model.config.name!r} cannot run at input size {size[0]}x{size[1]}: {exc}"
        ) from None
    return resized.to(device=parameter.device, dtype=parameter.dtype).train(model.training)
