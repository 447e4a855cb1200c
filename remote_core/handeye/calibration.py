"""The result of a hand-eye calibration, X = T_tool_cam, and its YAML file (``remote calibrate``).

YAML layout: ``camera_to_tool: {translation: [x, y, z], quaternion_wxyz: [w, x, y, z]}``
(metres; T_world_cam = T_world_tool @ X), then ``translation_scale``, the residuals,
``condition``, ``pairs`` and ``source`` (see ``HandEyeCalibration``).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from remote_core.geometry import make_pose, quat_to_rot, rot_to_quat, rotation_angle

Array = NDArray[np.float64]


class HandEyeError(ValueError):
    """The motion cannot determine X (the message says why, with the figures)."""


@dataclass(frozen=True)
class HandEyeCalibration:
    """A solved X = T_tool_cam with the figures that say how well the motion determined it.

    ``camera_to_tool``: 4x4 float64 T_tool_cam (maps camera optical points into the tool
    frame; T_world_cam = T_world_tool @ X), metres.
    ``translation_scale``: label metres per camera-motion metre; multiply the camera's relative
    translations by it (1.0 when not estimated).
    ``rotation_residual_deg``: RMS over pairs of the angle of inv(A X) @ X B's rotation.
    ``translation_residual_m``: RMS over pairs of |t_A - s R_X t_B - (I - R_A) t_X| (label m).
    ``condition``: sqrt(largest / smallest eigenvalue) of the rotation's information matrix
    (the ratio of the extreme singular values of the stacked, noise-weighted cross-product
    matrix of the axis and direction vectors); 1 is ideal, larger is worse, inf undetermined.
    ``pairs``: pairs used (after dropping non-finite ones; outliers are down-weighted, not
    dropped). ``source``: what gave the camera motions, e.g. ``"tracker:<checkpoint>"``.
    ``rotation_std_deg``: 1-sigma of X's rotation about its worst-determined axis (degrees).
    ``lever_axes_estimated``: how many components of t_X the pairs' rotations determined
    (0: t_X is the prior, 3: fully estimated); ``lever_std_m``: 1-sigma of t_X's
    worst-determined estimated component (metres; nan when none was estimated).
    ``lever_held_back``: True when a freely fitted lever took over the tool's translation (the
    scale fell under ``remote_core.handeye.solve.MIN_SCALE_SHARE`` of the travel ratio) and t_X
    was therefore kept at the prior.
    """

    camera_to_tool: Array = field(repr=False)
    translation_scale: float
    rotation_residual_deg: float
    translation_residual_m: float
    condition: float
    pairs: int
    source: str = ""
    rotation_std_deg: float = float("nan")
    lever_axes_estimated: int = 0
    lever_std_m: float = float("nan")
    lever_held_back: bool = False

    def describe(self) -> str:
        """A few lines for a terminal: X, scale, residuals, conditioning and pairs."""
        X = self.camera_to_tool
        q = rot_to_quat(X[:3, :3])
        angle = math.degrees(float(rotation_angle(X[:3, :3])))
        held = (
            "kept at the prior: fitted freely it explained the tool's translation from the "
            "labels' own rotations, leaving the camera's none"
        )
        lever = {
            0: held
            if self.lever_held_back
            else "not observable from these rotations: kept at the prior",
            3: f"estimated (worst 1-sigma {self.lever_std_m * 1e3:.2f} mm)",
        }.get(
            self.lever_axes_estimated,
            f"{self.lever_axes_estimated} of 3 components estimated, the rest kept at the prior "
            f"(worst estimated 1-sigma {self.lever_std_m * 1e3:.2f} mm)",
        )
        return "\n".join(
            [
                f"camera_to_tool (T_tool_cam): translation {np.round(X[:3, 3], 5).tolist()} m, "
                f"quaternion wxyz {np.round(q, 6).tolist()} ({angle:.2f} deg)",
                f"lever t_X: {lever}",
                f"translation_scale: {self.translation_scale:.4g} label m per camera m",
                f"residuals (RMS per pair): rotation {self.rotation_residual_deg:.4f} deg, "
                f"translation {self.translation_residual_m * 1e3:.4f} mm",
                f"condition: {self.condition:.3g} (rotation 1-sigma about the worst axis "
                f"{self.rotation_std_deg:.3g} deg)",
                f"pairs: {self.pairs}"
                + (f", camera motions from {self.source}" if self.source else ""),
            ]
        )


_SCALARS = (
    "translation_scale",
    "rotation_residual_deg",
    "translation_residual_m",
    "condition",
    "rotation_std_deg",
    "lever_std_m",
)


def calibration_to_dict(calibration: HandEyeCalibration) -> dict[str, Any]:
    """Plain-data form (the YAML's): camera_to_tool as translation + quaternion_wxyz."""
    X = calibration.camera_to_tool
    data: dict[str, Any] = {
        "camera_to_tool": {
            "translation": [float(v) for v in X[:3, 3]],
            "quaternion_wxyz": [float(v) for v in rot_to_quat(X[:3, :3])],
        }
    }
    for key in _SCALARS:
        data[key] = float(getattr(calibration, key))
    data["pairs"] = int(calibration.pairs)
    data["lever_axes_estimated"] = int(calibration.lever_axes_estimated)
    data["lever_held_back"] = bool(calibration.lever_held_back)
    data["source"] = str(calibration.source)
    return data


def camera_to_tool_matrix(translation: Sequence[float], quaternion_wxyz: Sequence[float]) -> Array:
    """4x4 T_tool_cam from a translation (m) and a unit quaternion [w, x, y, z]; ValueError
    for wrong counts, non-finite values or a norm off 1 by more than 1e-3."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    q = np.asarray(quaternion_wxyz, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or q.shape != (4,):
        raise ValueError(
            f"expected translation [x, y, z] and quaternion_wxyz [w, x, y, z], "
            f"got {t.size} and {q.size} numbers"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise ValueError("camera_to_tool has non-finite values")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"quaternion_wxyz {q.tolist()} has norm {norm:.6g}, expected 1")
    return make_pose(quat_to_rot(q), t)


def calibration_from_dict(data: Any) -> HandEyeCalibration:
    """Inverse of ``calibration_to_dict``; ValueError naming the first bad or missing key."""
    if not isinstance(data, dict):
        raise ValueError(f"expected a mapping, got {type(data).__name__}")
    ctt = data.get("camera_to_tool")
    if not isinstance(ctt, dict) or "translation" not in ctt or "quaternion_wxyz" not in ctt:
        raise ValueError(
            "camera_to_tool: expected {translation: [x, y, z], quaternion_wxyz: [w, x, y, z]}"
        )
    try:
        X = camera_to_tool_matrix(ctt["translation"], ctt["quaternion_wxyz"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"camera_to_tool: {exc}") from exc
    values: dict[str, Any] = {}
    for key in _SCALARS:
        raw = data.get(key, 1.0 if key == "translation_scale" else float("nan"))
        try:
            values[key] = float(raw)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{key}: expected a number, got {raw!r}") from exc
    if not (math.isfinite(values["translation_scale"]) and values["translation_scale"] > 0):
        raise ValueError(
            "translation_scale: expected a finite positive number, got "
            f"{data.get('translation_scale')!r}"
        )
    try:
        pairs = int(data.get("pairs", 0))
        axes = int(data.get("lever_axes_estimated", 0))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"pairs / lever_axes_estimated: expected integers ({exc})") from exc
    return HandEyeCalibration(
        camera_to_tool=X,
        pairs=pairs,
        lever_axes_estimated=axes,
        lever_held_back=data.get("lever_held_back", False) is True,
        source=str(data.get("source", "")),
        **values,
    )


def save_calibration(calibration: HandEyeCalibration, path: str | os.PathLike[str]) -> None:
    """Write the calibration as YAML at ``path`` atomically (temp file + rename)."""
    import yaml

    path = Path(path)
    text = "# remote calibrate: X = T_tool_cam (T_world_cam = T_world_tool @ X), metres\n"
    text += yaml.safe_dump(calibration_to_dict(calibration), sort_keys=False)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_calibration(path: str | os.PathLike[str]) -> HandEyeCalibration:
    """Read a ``save_calibration`` YAML; ValueError naming the file for anything unreadable."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read calibration ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from exc
    try:
        return calibration_from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{path}: not a camera-to-tool calibration: {exc}") from exc
