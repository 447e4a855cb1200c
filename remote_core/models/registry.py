"""Name -> builder registries, one per slot of the pose network (in the spirit of timm's).

A ``RemoteConfig`` names one choice per slot; ``PoseNet`` builds each part through its slot's
registry, and the config accepts exactly the names registered. The module that defines a block
registers its builder next to it, with a one-line description::

    @SHARED_EXTRACTORS.register("mambaout", "MambaOut-Tiny stem + stages 1-2", reduction=8)
    def mambaout() -> MambaOutExtractor:
        return MambaOutExtractor()

The registries are filled when ``remote_core.models`` is imported: its ``__init__`` imports
every module that registers. What each slot's builders take and return:

* ``FLOW_ESTIMATORS`` (config ``flow_source``, besides "external"): ``(centering: str)`` ->
  a ``FlowEstimator`` module (``FastFlowNet`` or a subclass, fastflownet.py): ``centering``,
  ``estimate(prev, cur)``, ``frame_pyramid(frame)``, ``pair_pyramids(prev, cur)``,
  ``flow_from_pyramids(first, second, size)``.
* ``SHARED_EXTRACTORS`` (``shared_extractor``, F_S): ``()`` -> a ``FeatureExtractor`` taking an
  ImageNet-normalised image [B, 3, H, W] to [B, out_channels, H/r, W/r]; registered with
  ``reduction=r`` so a config can be checked without building it.
* ``JOINT_EXTRACTORS`` (``joint_extractor``, F_J): ``(attention: str | None)`` -> a
  ``FeatureExtractor`` taking the normalised pair [B, 6, H, W] to [B, out_channels, H/r, W/r];
  ``attention`` is an ``ATTENTIONS`` name for the extractor's blocks, or None; registered with
  ``reduction=r``.
* ``POSE_DECODERS`` (``pose_decoder``, F_P): ``(in_channels: int, dwconv_groups: int | None)``
  -> a module taking fused features [B, in_channels, h, w] to the raw pose [B, 6];
  ``dwconv_groups`` is the config's ``decoder_dwconv_groups`` (None: depthwise), used by the
  decoders that have grouped convs and ignored by the others.
* ``ATTENTIONS`` (``attention``, the attention inside F_J's blocks): ``(channels: int)`` -> a
  shape-preserving module on [B, channels, H, W].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from torch import Tensor, nn

Built = TypeVar("Built")
"""What the builders of a registry return (a module type, or a Protocol modules satisfy)."""
Builder = Callable[..., Built]


class FeatureExtractor(Protocol):
    """What the F_S and F_J builders return: a module from an image (or pair) [B, C, H, W] to
    features [B, out_channels, H/r, W/r]."""

    out_channels: int

    def __call__(self, x: Tensor) -> Tensor: ...


class FlowEstimator(Protocol):
    """What the flow builders return (``FastFlowNet``, fastflownet.py, is one): a module
    estimating flow [B, 2, H, W] in pixels from RGB frames [B, 3, H, W] in [0, 1], directly or
    from per-frame pyramids (with ``centering`` "frame": each frame centred on its own)."""

    centering: str

    def estimate(self, prev: Tensor, cur: Tensor) -> Tensor: ...

    def frame_pyramid(self, image: Tensor) -> dict[int, Tensor]: ...

    def pair_pyramids(self, prev: Tensor, cur: Tensor) -> tuple[dict[int, Tensor], ...]: ...

    def flow_from_pyramids(
        self, first: dict[int, Tensor], second: dict[int, Tensor], size: tuple[int, int]
    ) -> Tensor: ...


class UnknownNameError(ValueError):
    """A name that is not registered: names the slot and lists the known names."""

    def __init__(self, slot: str, name: object, known: tuple[str, ...]):
        super().__init__(f"unknown {slot} {name!r} (known: {', '.join(known)})")
        self.slot = slot
        self.name = name
        self.known = known


@dataclass(frozen=True)
class Entry(Generic[Built]):
    """One registered choice: its name, builder, description and slot-specific info."""

    name: str
    builder: Builder[Built]
    description: str
    info: Mapping[str, Any]


class Registry(Generic[Built]):
    """The named builders of one slot (``slot``, e.g. "shared extractor", names it in errors).

    ``required_info``: keys every entry must give as keyword info when registered (e.g.
    ``reduction``); the registry refuses an entry without them.
    """

    def __init__(self, slot: str, required_info: tuple[str, ...] = ()):
        self.slot = slot
        self.required_info = required_info
        self._entries: dict[str, Entry[Built]] = {}

    def add(self, name: str, builder: Builder[Built], description: str, **info: Any) -> None:
        """Register ``builder`` under ``name``; a name registered twice is an error."""
        if not isinstance(name, str) or not name:
            raise ValueError(
                f"{self.slot} registry: a name must be a non-empty string, got {name!r}"
            )
        if name in self._entries:
            raise ValueError(f"{self.slot} registry: {name!r} is already registered")
        missing = [key for key in self.required_info if key not in info]
        if missing:
            raise ValueError(f"{self.slot} registry: {name!r} needs info {missing}")
        self._entries[name] = Entry(name, builder, description, dict(info))

    def register(
        self, name: str, description: str, **info: Any
    ) -> Callable[[Builder[Built]], Builder[Built]]:
        """Decorator form of ``add``: registers the decorated builder and returns it unchanged."""

        def decorate(builder: Builder[Built]) -> Builder[Built]:
            self.add(name, builder, description, **info)
            return builder

        return decorate

    def names(self) -> tuple[str, ...]:
        """Registered names, sorted (so independent of the order modules are imported in)."""
        return tuple(sorted(self._entries))

    def entry(self, name: str) -> Entry[Built]:
        """The entry of ``name``; ``UnknownNameError`` if it is not registered."""
        if name not in self:
            raise UnknownNameError(self.slot, name, self.names())
        return self._entries[name]

    def build(self, name: str, **kwargs: Any) -> Built:
        """A new module from the builder of ``name``, called with ``kwargs``."""
        return self.entry(name).builder(**kwargs)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._entries


FLOW_ESTIMATORS: Registry[FlowEstimator] = Registry("flow estimator")
SHARED_EXTRACTORS: Registry[FeatureExtractor] = Registry(
    "shared extractor", required_info=("reduction",)
)
JOINT_EXTRACTORS: Registry[FeatureExtractor] = Registry(
    "joint extractor", required_info=("reduction",)
)
POSE_DECODERS: Registry[nn.Module] = Registry("pose decoder")
ATTENTIONS: Registry[nn.Module] = Registry("attention")
