"""The pose network's configuration: every REMOTE variant and baseline as data.

``RemoteConfig`` is a frozen dataclass with a dict and YAML round trip; ``get_config(name)``
returns the named configurations (the paper's model, its ablation variants, the baselines);
``resolve_config(spec)`` takes a name or a YAML file, as the command line does.

Modalities (paper Table "Ablation on different modalities"): ``S`` the two frames, each through
the shared extractor F_S; ``C`` the concatenated pair through the joint extractor F_J; ``O`` the
optical flow, encoded as an image, through F_S.

The choices of the slot fields (``flow_source``, ``shared_extractor``, ``joint_extractor``,
``pose_decoder``, ``attention``) are the names registered in ``registry``'s slot registries.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from remote_core.models.baselines import BASELINES
from remote_core.models.decoders import DECODER_WIDTH
from remote_core.models.registry import (
    ATTENTIONS,
    FLOW_ESTIMATORS,
    JOINT_EXTRACTORS,
    POSE_DECODERS,
    SHARED_EXTRACTORS,
    UnknownNameError,
)

MODALITIES = "SCO"
#: The flow_source that builds no flow network: forward() is given the flow.
EXTERNAL_FLOW = "external"
FLOW_CENTERINGS = ("frame", "pair")
FLOW_VALUES = ("tanh", "minmax")
#: The MUD reading of configs stored before the ``attention`` field existed (checkpoints).
LEGACY_ATTENTION = "plane"


class ConfigError(ValueError):
    """A configuration is malformed: names the field (and the file, when read from one)."""


@dataclass(frozen=True)
class RemoteConfig:
    """Architecture of one pose network (REMOTE, an ablation variant, or a baseline).

    Fields (units in brackets):
      name: label carried into checkpoints and reports.
      input_size: (height, width) [pixels] the network takes; multiples of 8, at least 32.
      modalities: subset of "SCO" (see the module docstring), kept in S, C, O order.
      shared_extractor: F_S, a ``SHARED_EXTRACTORS`` name: "mambaout" (MambaOut-Tiny stem +
        stages 1-2, 192 ch at 1/8), "resnet18" (ImageNet-style ResNet-18 conv1..layer2, 128 ch
        at 1/8: the "Res" ablation); for the per-frame baselines "resnet18-l3" (..layer3, 256
        ch at 1/16), "resnet18-l4" and "resnet34-l4" (..layer4, 512 ch at 1/32).
      joint_extractor: F_J, a ``JOINT_EXTRACTORS`` name: "resnet34" (ResNet-34 conv1..layer2,
        6-ch input, 128 ch at 1/8, the paper's) or, for the baselines, the full ResNet-18
        encoder to layer4 (512 ch at 1/32): "resnet18" plain, "resnet18-sab" / "resnet18-dual"
        / "resnet18-mhsa" with EndoSLAM's spatial attention, dual attention or self-attention
        layers (joint.py). F_S and F_J must end at the same resolution when both are used.
      joint_attention: the multi-dimensional attention (MUD) inside every F_J BasicBlock.
      attention: the ``ATTENTIONS`` name built in F_J's blocks, a reading of MUD (attention.py):
        "mca" (the authors' MCA gate: avg + std pooled over each view's trailing axes, a 1-D
        conv along its leading axis) or "plane" (our first reading, the shipped checkpoint's:
        pooled over the leading axis, a 1x3 conv over the plane left). Stored configs without
        this field are "plane" (checkpoints made before it existed); used only when
        joint_attention is true.
      pose_decoder: F_P, a ``POSE_DECODERS`` name: "ours" (paper), "pre" (Monodepth2/EndoSLAM)
        or "fc" (one linear).
      decoder_dwconv_groups: groups of the 7x7 conv in the "ours" decoder blocks; None means
        depthwise (one group per channel, our reading); 3 is the other reading of "divided into
        3 groups" (see decoders.py).
      flow_source: a ``FLOW_ESTIMATORS`` name, built in ("fastflownet"; a flow passed to
        forward() overrides it), or "external" (no flow network; forward() must be given it).
      flow_centering: FastFlowNet input centring: "frame" subtracts each image's own channel
        means (per-frame, so the pyramid of frame i-k is reusable), "pair" the mean of both
        images as upstream FastFlowNet does (exact upstream input; no pyramid reuse).
      flow_value: flow -> HSV value channel: "tanh" = tanh(|flow| / flow_magnitude_scale)
        (absolute magnitude kept) or "minmax" = |flow| / max |flow| per image (predecessor).
      flow_magnitude_scale: [pixels at input size] magnitude that maps to value tanh(1).
      translation_scale: [metres] per decoder output unit.
      rotation_scale: [radians of log q, i.e. half the rotation angle] per decoder output unit.
      uncertainty_head: a heteroscedastic head beside the pose: one linear layer on the
        decoder's pooled features that predicts, per pose component ``[t (m), log q (rad)]``,
        the log of a Laplace scale b (the per-pair uncertainty; ``PoseNet.predict_uncertain``).
        Off in stored configs made before it existed.
    """

    name: str = "remote"
    input_size: tuple[int, int] = (224, 224)
    modalities: str = "SCO"
    shared_extractor: str = "mambaout"
    joint_extractor: str = "resnet34"
    joint_attention: bool = True
    attention: str = "mca"
    pose_decoder: str = "ours"
    decoder_dwconv_groups: int | None = None
    flow_source: str = "fastflownet"
    flow_centering: str = "frame"
    flow_value: str = "tanh"
    flow_magnitude_scale: float = 10.0
    translation_scale: float = 0.01
    rotation_scale: float = 0.01
    uncertainty_head: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "input_size", _check_size(self.input_size))
        object.__setattr__(self, "modalities", _check_modalities(self.modalities))
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"RemoteConfig.name: must be a non-empty string, got {self.name!r}")
        for attr, registry, others in (
            ("shared_extractor", SHARED_EXTRACTORS, ()),
            ("joint_extractor", JOINT_EXTRACTORS, ()),
            ("attention", ATTENTIONS, ()),
            ("pose_decoder", POSE_DECODERS, ()),
            ("flow_source", FLOW_ESTIMATORS, (EXTERNAL_FLOW,)),
        ):
            known = (*registry.names(), *others)
            if getattr(self, attr) not in known:
                raise ConfigError(
                    f"RemoteConfig.{attr}: "
                    f"{UnknownNameError(registry.slot, getattr(self, attr), known)}"
                )
        for attr, choices in (("flow_centering", FLOW_CENTERINGS), ("flow_value", FLOW_VALUES)):
            if getattr(self, attr) not in choices:
                raise ConfigError(
                    f"RemoteConfig.{attr}: {getattr(self, attr)!r} is not one of {list(choices)}"
                )
        for attr in ("joint_attention", "uncertainty_head"):
            if not isinstance(getattr(self, attr), bool):
                raise ConfigError(
                    f"RemoteConfig.{attr}: must be true or false, got {getattr(self, attr)!r}"
                )
        groups = self.decoder_dwconv_groups
        if groups is not None and (
            not _is_int(groups) or groups < 1 or DECODER_WIDTH % groups != 0
        ):
            raise ConfigError(
                f"RemoteConfig.decoder_dwconv_groups: must be null (depthwise) or "
                f"a positive divisor of {DECODER_WIDTH}, got {groups!r}"
            )
        for attr in ("flow_magnitude_scale", "translation_scale", "rotation_scale"):
            value = getattr(self, attr)
            if not _is_number(value) or not value > 0:
                raise ConfigError(f"RemoteConfig.{attr}: must be a positive number, got {value!r}")
            object.__setattr__(self, attr, float(value))
        if "C" in self.modalities and self.uses_shared_extractor:
            joint = JOINT_EXTRACTORS.entry(self.joint_extractor).info["reduction"]
            shared = SHARED_EXTRACTORS.entry(self.shared_extractor).info["reduction"]
            if joint != shared:
                raise ConfigError(
                    f"RemoteConfig.joint_extractor: {self.joint_extractor!r} ends at 1/{joint} "
                    f"resolution and cannot be fused with shared_extractor "
                    f"{self.shared_extractor!r} at 1/{shared} (modalities {self.modalities!r}); "
                    "use extractors of one resolution, or modalities 'C' alone"
                )

    @property
    def uses_shared_extractor(self) -> bool:
        """F_S is built (modality S or O)."""
        return "S" in self.modalities or "O" in self.modalities

    @property
    def uses_flow(self) -> bool:
        """The optical-flow modality is on."""
        return "O" in self.modalities

    @property
    def builtin_flow(self) -> bool:
        """The network carries a flow estimator (FastFlowNet or another registered one)."""
        return self.uses_flow and self.flow_source != EXTERNAL_FLOW

    def replace(self, **changes: Any) -> RemoteConfig:
        """A copy with some fields changed (validated like a new config)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (YAML/JSON/checkpoint safe): lists for tuples."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["input_size"] = list(self.input_size)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> RemoteConfig:
        """Config from a dict; missing fields take the defaults, unknown fields are an error.

        ``source`` names where the dict came from, for error messages.
        """
        if not isinstance(data, dict):
            raise ConfigError(
                f"{source}: expected a mapping of config fields, got {type(data).__name__}"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ConfigError(
                f"{source}: unknown config field(s) {unknown}; known fields: {sorted(known)}"
            )
        try:
            return cls(**data)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    def to_yaml(self, path: str | Path) -> None:
        """Write the config as YAML to ``path``."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_yaml(cls, path: str | Path) -> RemoteConfig:
        """Read a config from a YAML file (a mapping of fields; missing ones take defaults)."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read config file: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from None
        return cls.from_dict(data if data is not None else {}, source=str(path))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_size(size: Any) -> tuple[int, int]:
    if not isinstance(size, list | tuple) or len(size) != 2 or not all(_is_int(s) for s in size):
        raise ConfigError(
            f"RemoteConfig.input_size: must be [height, width] in pixels, got {size!r}"
        )
    if any(s < 32 or s % 8 for s in size):
        raise ConfigError(
            f"RemoteConfig.input_size: height and width must be multiples of 8 "
            f"and at least 32, got {list(size)}"
        )
    return int(size[0]), int(size[1])


def _check_modalities(modalities: Any) -> str:
    if (
        not isinstance(modalities, str)
        or not modalities
        or any(m not in MODALITIES for m in modalities)
        or len(set(modalities)) != len(modalities)
    ):
        raise ConfigError(
            f"RemoteConfig.modalities: a non-empty subset of 'S', 'C', 'O' "
            f"without repeats, got {modalities!r}"
        )
    return "".join(m for m in MODALITIES if m in modalities)


def _named_configs() -> dict[str, tuple[str, dict[str, Any]]]:
    named: dict[str, tuple[str, dict[str, Any]]] = {
        "remote": ("REMOTE as in the paper: S + C + O, MambaOut F_S, F_J with MUD, our F_P", {}),
    }
    for count in (1, 2, 3):
        for combo in itertools.combinations(MODALITIES, count):
            mods = "".join(combo)
            named[f"remote-{mods}"] = (
                f"REMOTE with modalities {mods} only (ablation table 1)",
                {"modalities": mods},
            )
    named.update(
        {
            "remote-res": (
                "REMOTE with F_S = ImageNet-style ResNet-18 to layer2 ('Res', ablation table 2)",
                {"shared_extractor": "resnet18"},
            ),
            "remote-plane": (
                "REMOTE with our first reading of MUD (pooled over each view's leading "
                "axis, a 1x3 conv over the plane left; the shipped checkpoint's)",
                {"attention": "plane"},
            ),
            "remote-womud": (
                "REMOTE with F_J without the attention ('w/o MUD', ablation table 2)",
                {"joint_attention": False},
            ),
            "remote-pre": (
                "REMOTE with the Monodepth2/EndoSLAM pose decoder ('Pre', ablation table 2)",
                {"pose_decoder": "pre"},
            ),
            "remote-fc": (
                "REMOTE with a single fully-connected pose decoder ('FC', ablation table 2)",
                {"pose_decoder": "fc"},
            ),
            "remote-g3": (
                "REMOTE whose decoder 7x7 convs use 3 groups (the other reading of the "
                "paper's '3 groups')",
                {"decoder_dwconv_groups": 3},
            ),
            "remote-tvl1": (
                "REMOTE fed an external flow (e.g. the Dual TV-L1 teacher) instead of "
                "the built-in FastFlowNet",
                {"flow_source": "external"},
            ),
        }
    )
    named.update(BASELINES)
    return named


_NAMED = _named_configs()


def config_names() -> list[str]:
    """Names ``get_config`` accepts."""
    return list(_NAMED)


def describe_config(name: str) -> str:
    """One-line description of a named config (what it is and what it follows)."""
    _check_name(name)
    return _NAMED[name][0]


def get_config(name: str = "remote", **overrides: Any) -> RemoteConfig:
    """The named configuration, with optional field overrides (e.g. ``input_size=(240, 320)``)."""
    _check_name(name)
    return RemoteConfig.from_dict(
        {"name": name, **_NAMED[name][1], **overrides}, source=f"config {name!r}"
    )


def resolve_config(spec: str | Path) -> RemoteConfig:
    """A config from a name (``get_config``) or a YAML file path."""
    if isinstance(spec, str) and spec in _NAMED:
        return get_config(spec)
    path = Path(spec)
    if path.is_file():
        return RemoteConfig.from_yaml(path)
    raise ConfigError(f"{spec}: neither a config name ({', '.join(_NAMED)}) nor a YAML file")


def _check_name(name: str) -> None:
    if name not in _NAMED:
        raise ConfigError(f"unknown config name {name!r}; known: {', '.join(_NAMED)}")
