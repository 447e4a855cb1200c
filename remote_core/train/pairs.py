"""Training pairs over Sequence-like objects: frame i-k and frame i with their relative pose.

A *Sequence-like* object has ``name``, ``len()``, ``frame(i) -> HxWx3 uint8 RGB``,
``poses -> float64 [N, 4, 4]`` (T_world_cam, metres, optical frame) and ``valid -> bool [N]``
(the contract of ``remote_core.data``; ``msg_bridge.bag.read_sequence`` gives the same shape).

A pair (i-k, i) is used only when the ground truth is valid on both frames. Its target is the
relative pose ``inv(T_{i-k}) @ T_i`` as ``[tx, ty, tz, qw, qx, qy, qz]`` (metres, unit
quaternion with w >= 0), the network's output convention.

Frames go through the tracker's own preprocessing (``remote_core.frames.prepare_frame``:
optional crop, resize to the input size, [0, 1] floats), so training and inference see frames
prepared by one function; then optional colour jitter (``augment.ColorJitter``; the same draw
for both frames of a pair, geometry untouched). Randomness is a pure function of
``(seed, epoch, index)`` so any worker layout, rank count or resume sees the same samples.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import Dataset

from remote_core.frames import CropSpec, prepare_frame
from remote_core.geometry import pose_to_vec, relative_pose, vec_to_pose
from remote_core.train.augment import MIRROR_AXES, ColorJitter, jitter_pair, mirror_pose

#: Flow provider: (sequence index, frame i-k, frame i, prev uint8 RGB, cur uint8 RGB at input size)
#: -> flow HxWx2 float32 in pixels at input size, from frame i-k to frame i.
FlowProvider = Callable[[int, int, int, NDArray[np.uint8], NDArray[np.uint8]], NDArray[np.float32]]


@dataclass(frozen=True)
class PairIndex:
    """One training pair: sequence ``seq`` (index into the list), frames ``prev`` and ``cur``."""

    seq: int
    prev: int
    cur: int


def valid_pairs(
    valid: NDArray[np.bool_], frame_stride: int, step: int = 1
) -> list[tuple[int, int]]:
    """Pairs ``(i - k, i)`` with both ends valid, for ``i = k, k + step, ...`` (k = frame_stride).

    ``step = 1`` gives every overlapping pair (training); ``step = frame_stride`` gives the
    non-overlapping chain the tracker produces (validation).
    """
    if frame_stride < 1:
        raise ValueError(f"frame_stride: expected >= 1, got {frame_stride}")
    if step < 1:
        raise ValueError(f"step: expected >= 1, got {step}")
    valid = np.asarray(valid, dtype=bool)
    k = frame_stride
    return [(i - k, i) for i in range(k, len(valid), step) if valid[i - k] and valid[i]]


class PairDataset(Dataset):
    """Pairs at stride ``k`` over several sequences, as tensors ready for ``PoseNet.forward``.

    Each item is a dict: ``prev``, ``cur`` float32 [3, H, W] RGB in [0, 1]; ``target`` float32 [7]
    relative pose prev -> cur; ``flow`` float32 [2, H, W] pixels (only with ``flow_provider``);
    ``seq``, ``prev_index``, ``cur_index`` int64.

    ``spans``: the pair spacings (frame periods) to sample, e.g. a keyframe rule's
    (`remote_core.keyframes.KeyframeRule.training_spans`); None: ``frame_stride`` alone.

    ``input_size`` is (height, width) as ``RemoteConfig.input_size``; ``crop`` an optional
    (x, y, width, height) box in native pixels cut before resizing (the tracker's convention).
    ``cache_frames`` keeps each preprocessed frame in memory after its first decode (per process;
    worker processes each keep their own). ``mirror`` flips each pair left-right and up-down with
    probability 1/2 each, with the target mirrored to match (``augment.mirror_pose``).
    """

    def __init__(
        self,
        sequences: Sequence,
        frame_stride: int = 4,
        input_size: tuple[int, int] = (224, 224),
        crop: CropSpec | None = None,
        jitter: ColorJitter | None = None,
        seed: int = 0,
        step: int = 1,
        flow_provider: FlowProvider | None = None,
        cache_frames: bool = False,
        mirror: bool = False,
        spans: Sequence[int] | None = None,
    ) -> None:
        self.sequences = list(sequences)
        self.frame_stride = int(frame_stride)
        self.spans = tuple(int(s) for s in spans) if spans else (self.frame_stride,)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.crop = crop
        self.jitter = jitter
        self.seed = int(seed)
        self.epoch = 0
        self.flow_provider = flow_provider
        self.mirror = bool(mirror)
        self._cache: dict[tuple[int, int], NDArray[np.float32]] | None = (
            {} if cache_frames else None
        )
        self.pairs: list[PairIndex] = []
        for s, seq in enumerate(self.sequences):
            poses = np.asarray(seq.poses, dtype=np.float64)
            valid = np.asarray(seq.valid, dtype=bool)
            if poses.shape != (len(seq), 4, 4) or valid.shape != (len(seq),):
                raise ValueError(
                    f"sequence {seq.name!r}: poses {poses.shape} / valid {valid.shape} do not "
                    f"match its {len(seq)} frames"
                )
            for span in self.spans:
                for prev, cur in valid_pairs(valid, span, step):
                    self.pairs.append(PairIndex(s, prev, cur))
        if not self.pairs:
            names = ", ".join(repr(seq.name) for seq in self.sequences) or "no sequences"
            spacing = ", ".join(map(str, self.spans))
            raise ValueError(
                f"no pair at stride {spacing} with valid ground truth on both frames in {names}"
            )

    def __len__(self) -> int:
        return len(self.pairs)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of ``epoch`` (call before iterating a new epoch)."""
        self.epoch = int(epoch)

    def target(self, index: int) -> NDArray[np.float64]:
        """Relative pose vector [7] of pair ``index`` (float64, metres)."""
        pair = self.pairs[index]
        poses = self.sequences[pair.seq].poses
        return pose_to_vec(relative_pose(poses[pair.prev], poses[pair.cur]))

    def frame(self, seq: int, index: int) -> NDArray[np.float32]:
        """Frame ``index`` of sequence ``seq`` as the net sees it: float32 [3, H, W] in [0, 1]."""
        key = (seq, index)
        if self._cache is not None and key in self._cache:
            return self._cache[key]
        image = prepare_frame(self.sequences[seq].frame(index), self.input_size, self.crop)
        if self._cache is not None:
            self._cache[key] = image
        return image

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        pair = self.pairs[index]
        prev = self.frame(pair.seq, pair.prev)
        cur = self.frame(pair.seq, pair.cur)
        flow = None
        if self.flow_provider is not None:
            flow = self.flow_provider(
                pair.seq, pair.prev, pair.cur, _to_uint8(prev), _to_uint8(cur)
            )
        if self.jitter is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            prev_hwc, cur_hwc = jitter_pair(
                prev.transpose(1, 2, 0), cur.transpose(1, 2, 0), self.jitter, rng
            )
            prev, cur = prev_hwc.transpose(2, 0, 1), cur_hwc.transpose(2, 0, 1)
        target = self.target(index)
        if self.mirror:
            draw = np.random.default_rng([self.seed, self.epoch, index, 1]).random(2) < 0.5
            axes = "".join(axis for axis, on in zip(MIRROR_AXES, draw, strict=True) if on)
            if axes:
                prev, cur = _mirror_image(prev, axes), _mirror_image(cur, axes)
                target = pose_to_vec(mirror_pose(vec_to_pose(target), axes))
                if flow is not None:
                    flow = _mirror_flow(flow, axes)
        item = {
            "prev": torch.from_numpy(np.ascontiguousarray(prev)),
            "cur": torch.from_numpy(np.ascontiguousarray(cur)),
            "target": torch.from_numpy(target.astype(np.float32)),
            "seq": torch.tensor(pair.seq),
            "prev_index": torch.tensor(pair.prev),
            "cur_index": torch.tensor(pair.cur),
        }
        if flow is not None:
            item["flow"] = torch.from_numpy(np.ascontiguousarray(flow.transpose(2, 0, 1)))
        return item


def _mirror_image(image: NDArray[np.float32], axes: str) -> NDArray[np.float32]:
    """[3, H, W] flipped left-right ("x") and/or up-down ("y")."""
    if "x" in axes:
        image = image[:, :, ::-1]
    if "y" in axes:
        image = image[:, ::-1, :]
    return image


def _mirror_flow(flow: NDArray[np.float32], axes: str) -> NDArray[np.float32]:
    """HxWx2 flow (pixels) of the mirrored frames: flipped, with u and/or v negated."""
    flow = flow.copy()
    if "x" in axes:
        flow = flow[:, ::-1]
        flow[..., 0] *= -1.0
    if "y" in axes:
        flow = flow[::-1]
        flow[..., 1] *= -1.0
    return flow


def _to_uint8(image: NDArray[np.float32]) -> NDArray[np.uint8]:
    """[3, H, W] floats k/255 back to the exact HxWx3 uint8 frame."""
    return np.ascontiguousarray((image.transpose(1, 2, 0) * 255.0).round().astype(np.uint8))
