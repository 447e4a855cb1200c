"""The int8 accuracy gate: calibration frames and the held-out check of an ONNX Runtime build.

Both run on domain-randomised simulator sequences (`remote_core.sim.randomised_config`: the
realistic camera, with its circular field-of-view mask, barrel distortion, white balance, blur,
noise and JPEG), nasal and colon, at seeds no training, validation, calibration or scoring run
of the shipped checkpoint used (bench/train_shipped.sh and docs/results.md list those: 3100-3112,
3200-3202, 3300-3310, 3400-3415, 5000-5911, 6000-6921):

* calibration (`CALIBRATION_SEQUENCES`, ``calibration_frames`` keyframes each): what the
  quantiser's min/max activation ranges are measured on;
* check (`CHECK_SEQUENCES`, `CHECK_KEYFRAMES` keyframes each, other seeds): what
  `accuracy_cost` chains the build and fp32 torch over, from the true first pose.

Keyframes are ``frame_stride`` frames apart (the tracker's pairs), rendered at 5/4 of the
network input (the training data's 160 px for a 128 px input) and preprocessed as the tracker
does; a rectangular crop is rendered as its own view (the simulated camera shows what the crop
keeps), a centred one is applied.

The gate (`refusals`) bounds the build's deviation from fp32 torch both ways, not only the
change of its error: pooled over every frame of the check sequences,

* translation: the RMSE between the two chained trajectories' positions, at most
  `MAX_TRANSLATION_DEVIATION` of fp32's own ATE;
* rotation: the RMS angle between the two trajectories' orientations, at most
  `MAX_ROTATION_DEVIATION` of fp32's own RMS rotation error against the ground truth;
* ATE: at most `MAX_ATE_COST` above fp32's.

A build that moves the trajectory by more than that is refused even where it happens to lower
the ATE. The figures, the limits and the refusals are the build's accuracy report (kept with a
cached build, shown by ``remote bench``). `GATE_RECIPE` is part of the build cache's key.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from remote_core.frames import CENTER_CROP, CropSpec, prepare_frame
from remote_core.geometry import vec_to_pose

if TYPE_CHECKING:
    from remote_core.models.remote import PoseNet

#: (scene, seed) of the calibration sequences: nasal (the checkpoint's target) and colon.
CALIBRATION_SEQUENCES: tuple[tuple[str, int], ...] = (("nasal", 4700), ("nasal", 4701),
                                                      ("colon", 4710))  # fmt: skip
#: (scene, seed) of the check sequences, other seeds than the calibration's.
CHECK_SEQUENCES: tuple[tuple[str, int], ...] = (
    ("nasal", 4800),
    ("nasal", 4801),
    ("colon", 4810),
    ("colon", 4811),
)
#: Keyframes per check sequence (one less pair).
CHECK_KEYFRAMES = 16
#: Largest relative increase of ATE over fp32 torch's. Not the main bound (the deviation bounds
#: below are, and they bound the ATE both ways): the ATE moves by a few per cent with the
#: calibration frames alone, 2 % refused the shipped checkpoint's real build.
MAX_ATE_COST = 0.05
#: Largest translation RMSE between the build's and fp32 torch's trajectories, as a fraction
#: of fp32 torch's ATE.
MAX_TRANSLATION_DEVIATION = 0.15
#: Largest RMS angle between the build's and fp32 torch's orientations, as a fraction of fp32
#: torch's RMS rotation error.
MAX_ROTATION_DEVIATION = 0.10
GATE_VERSION = 2
"""Changes whenever what the gate measures or accepts changes (1: ATE only, plain colon)."""
GATE_RECIPE: dict[str, Any] = {
    "version": GATE_VERSION,
    "calibration": [list(s) for s in CALIBRATION_SEQUENCES],
    "check": [list(s) for s in CHECK_SEQUENCES],
    "check_keyframes": CHECK_KEYFRAMES,
    "limits": [MAX_ATE_COST, MAX_TRANSLATION_DEVIATION, MAX_ROTATION_DEVIATION],
}
"""What the gate is made of, for the build cache's key."""


class PairNetwork(Protocol):
    """What the gate runs: relative pose prev -> cur [1, 7] and cur's cache for the next pair
    (a PoseNet, or the network a backend built from one)."""

    def predict_pair(self, prev: Tensor, cur: Tensor, prev_cache: Any = None) -> tuple[Tensor, Any]:
        """Relative pose prev -> cur [1, 7] and ``cur``'s cache."""
        ...


def render_size(input_size: tuple[int, int], crop: CropSpec | None) -> tuple[int, int]:
    """(width, height) in pixels the gate's sequences are rendered at (module doc): 5/4 of the
    network input ``input_size`` (height, width) on each side, multiples of 8; the width follows
    a rectangular ``crop``'s aspect ratio."""
    height = 8 * math.ceil(1.25 * input_size[0] / 8)
    width = 8 * math.ceil(1.25 * input_size[1] / 8)
    if crop is not None and not isinstance(crop, str):
        width = 8 * max(1, round(height * crop[2] / crop[3] / 8))
    return width, height


@functools.lru_cache(maxsize=16)
def _rendered(
    scene: str, seed: int, count: int, stride: int, size: tuple[int, int]
) -> tuple[tuple[NDArray[np.uint8], ...], NDArray[np.float64]]:
    """Keyframes (RGB) and their T_world_cam [N, 4, 4] of one randomised sequence; kept, as
    a build calibrates and checks more than once on the same frames."""
    from remote_core.sim import Simulation, randomised_config

    simulation = Simulation(randomised_config(scene, seed, (count - 1) * stride + 1, size))
    frames = [simulation.frame(i) for i in range(0, len(simulation), stride)]
    return tuple(f.rgb for f in frames), np.stack([f.pose for f in frames])


def sim_keyframes(
    scene: str,
    seed: int,
    count: int,
    stride: int,
    input_size: tuple[int, int],
    crop: CropSpec | None,
) -> tuple[list[Tensor], NDArray[np.float64]]:
    """``count`` keyframes ``stride`` frames apart of the randomised ``scene`` sequence of
    ``seed`` as network inputs [1, 3, H, W] (module doc) and their T_world_cam [N, 4, 4]
    (metres)."""
    if count < 2 or stride < 1:
        raise ValueError(f"gate sequences need >= 2 keyframes >= 1 frame apart, got {count}, "
                         f"{stride}")  # fmt: skip
    rgbs, poses = _rendered(scene, seed, count, stride, render_size(input_size, crop))
    applied = crop if crop in (None, CENTER_CROP) else None
    tensors = [torch.from_numpy(prepare_frame(rgb, input_size, applied))[None] for rgb in rgbs]
    return tensors, poses


def calibration_sequences(
    input_size: tuple[int, int], frame_stride: int, crop: CropSpec | None, keyframes: int
) -> list[list[Tensor]]:
    """The calibration keyframes, one list per `CALIBRATION_SEQUENCES` entry (their pairs are
    the pair head's calibration feeds)."""
    return [
        sim_keyframes(scene, seed, keyframes, frame_stride, input_size, crop)[0]
        for scene, seed in CALIBRATION_SEQUENCES
    ]


def chain(
    net: PairNetwork, frames: list[Tensor], start: NDArray[np.float64]
) -> NDArray[np.float64]:
    """T_world_cam [N, 4, 4] chained from ``net``'s relative poses over consecutive frames
    with feature reuse, from ``start``."""
    poses = [start]
    cache: Any = None  # the network's own frame cache, opaque here
    with torch.inference_mode():
        for prev, cur in itertools.pairwise(frames):
            vector, cache = net.predict_pair(prev, cur, cache)
            poses.append(poses[-1] @ vec_to_pose(vector[0].to(torch.float64).numpy()))
    return np.stack(poses)


def _angles_deg(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angle between the orientations of poses ``a`` and ``b`` [N, 4, 4], degrees."""
    relative = np.einsum("nji,njk->nik", a[:, :3, :3], b[:, :3, :3])
    cosine = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return np.degrees(np.arccos(cosine))


def _ratio(value: float, scale: float) -> float:
    """``value / scale``; 0 for 0 / 0, infinite for a deviation from an exact reference."""
    if scale > 0:
        return value / scale
    return 0.0 if value == 0 else math.inf


def accuracy_cost(
    net: PairNetwork,
    reference: PoseNet,
    frame_stride: int = 4,
    crop: CropSpec | None = None,
    keyframes: int | None = None,
) -> dict[str, Any]:
    """``net``'s deviation from fp32 torch ``reference`` (a PoseNet) and both errors on the
    `CHECK_SEQUENCES` (``keyframes`` each, None: `CHECK_KEYFRAMES`; ``frame_stride`` apart),
    with the gate's verdict.

    Figures pooled over every frame: ``vs_fp32_translation_rmse_mm`` (positions of the two
    trajectories, millimetres) and ``vs_fp32_translation_of_ate`` (that over ``ate_fp32_mm``),
    ``vs_fp32_translation_of_path`` (that over the mean true path length ``path_mm``),
    ``vs_fp32_rotation_rmse_deg`` / ``vs_fp32_rotation_max_deg`` (angle between the two
    orientations, degrees) and ``vs_fp32_rotation_of_error`` (the RMS over ``rot_fp32_deg``,
    fp32's RMS angle to the ground truth); ``ate_fp32_mm`` / ``ate_mm`` (ATE RMSE of each
    against the ground truth) and ``ate_cost`` (``ate_mm / ate_fp32_mm - 1``); ``pairs``,
    ``sequences`` (per sequence: scene, seed and its own figures), ``limits`` and
    ``refusals`` (`refusals`; empty: passed).
    """
    reference = reference.to("cpu").eval()
    size = reference.config.input_size
    keyframes = CHECK_KEYFRAMES if keyframes is None else keyframes
    sums = dict.fromkeys(("dev", "ref", "net", "rot_dev", "rot_ref", "path"), 0.0)
    max_angle, count, per_sequence = 0.0, 0, []
    for scene, seed in CHECK_SEQUENCES:
        frames, truth = sim_keyframes(scene, seed, keyframes, frame_stride, size, crop)
        ours, theirs = chain(net, frames, truth[0]), chain(reference, frames, truth[0])
        dev = np.sum((ours[:, :3, 3] - theirs[:, :3, 3]) ** 2, axis=1)
        ref = np.sum((theirs[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1)
        err = np.sum((ours[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1)
        rot_dev, rot_ref = _angles_deg(ours, theirs), _angles_deg(theirs, truth)
        path = float(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum())
        for key, values in (("dev", dev), ("ref", ref), ("net", err), ("rot_dev", rot_dev**2),
                            ("rot_ref", rot_ref**2)):  # fmt: skip
            sums[key] += float(np.sum(values))
        sums["path"] += path
        max_angle = max(max_angle, float(rot_dev.max()))
        count += len(frames)
        per_sequence.append(
            {
                "scene": scene,
                "seed": seed,
                "path_mm": round(1e3 * path, 3),
                "ate_fp32_mm": round(1e3 * float(np.sqrt(ref.mean())), 4),
                "ate_mm": round(1e3 * float(np.sqrt(err.mean())), 4),
                "vs_fp32_translation_rmse_mm": round(1e3 * float(np.sqrt(dev.mean())), 4),
                "vs_fp32_rotation_rmse_deg": round(float(np.sqrt(np.mean(rot_dev**2))), 4),
            }
        )
    rms = {key: float(np.sqrt(value / count)) for key, value in sums.items() if key != "path"}
    path_mm = 1e3 * sums["path"] / len(CHECK_SEQUENCES)
    figures: dict[str, Any] = {
        "vs_fp32_translation_rmse_mm": round(1e3 * rms["dev"], 4),
        "vs_fp32_translation_of_ate": round(_ratio(rms["dev"], rms["ref"]), 5),
        "vs_fp32_translation_of_path": round(_ratio(1e3 * rms["dev"], path_mm), 5),
        "vs_fp32_rotation_rmse_deg": round(rms["rot_dev"], 4),
        "vs_fp32_rotation_max_deg": round(max_angle, 4),
        "vs_fp32_rotation_of_error": round(_ratio(rms["rot_dev"], rms["rot_ref"]), 5),
        "rot_fp32_deg": round(rms["rot_ref"], 4),
        "ate_fp32_mm": round(1e3 * rms["ref"], 4),
        "ate_mm": round(1e3 * rms["net"], 4),
        "ate_cost": round(_ratio(rms["net"], rms["ref"]) - 1.0, 5) if rms["ref"] > 0 else 0.0,
        "path_mm": round(path_mm, 3),
        "pairs": count - len(CHECK_SEQUENCES),
        "frame_stride": frame_stride,
        "sequences": per_sequence,
        "limits": {
            "ate_cost": MAX_ATE_COST,
            "vs_fp32_translation_of_ate": MAX_TRANSLATION_DEVIATION,
            "vs_fp32_rotation_of_error": MAX_ROTATION_DEVIATION,
        },
    }
    figures["refusals"] = refusals(figures)
    return figures


def refusals(figures: dict[str, Any]) -> list[str]:
    """Why the build with these `accuracy_cost` figures is refused, one sentence per bound it
    breaks (module doc); empty when it passes. Non-finite figures break every bound."""
    reasons = []
    ate_cost = figures["ate_cost"]
    if not ate_cost <= MAX_ATE_COST:
        reasons.append(
            f"ATE {figures['ate_mm']:.3f} mm is {100 * ate_cost:+.1f}% against fp32 torch's "
            f"{figures['ate_fp32_mm']:.3f} mm (limit +{100 * MAX_ATE_COST:.0f}%)"
        )
    translation = figures["vs_fp32_translation_of_ate"]
    if not translation <= MAX_TRANSLATION_DEVIATION:
        reasons.append(
            f"trajectory {figures['vs_fp32_translation_rmse_mm']:.3f} mm RMSE from fp32 "
            f"torch's, {translation:.3f} of its ATE (limit {MAX_TRANSLATION_DEVIATION})"
        )
    rotation = figures["vs_fp32_rotation_of_error"]
    if not rotation <= MAX_ROTATION_DEVIATION:
        reasons.append(
            f"orientation {figures['vs_fp32_rotation_rmse_deg']:.3f} deg RMS from fp32 "
            f"torch's, {rotation:.3f} of its rotation error (limit {MAX_ROTATION_DEVIATION})"
        )
    return reasons
