"""Hand-eye calibration AX = XB for labels in a tool's frame: X = T_tool_cam (camera_to_tool).

``solve_hand_eye`` (remote_core.handeye.solve) fits X and the translation scale from paired
relative motions; ``HandEyeCalibration`` holds the result and ``save_calibration`` /
``load_calibration`` its YAML (remote_core.handeye.calibration). T_world_cam =
T_world_tool @ X everywhere in the project.
"""

from remote_core.handeye.calibration import (
    HandEyeCalibration,
    HandEyeError,
    calibration_from_dict,
    calibration_to_dict,
    camera_to_tool_matrix,
    load_calibration,
    save_calibration,
)
from remote_core.handeye.solve import rotation_vectors, solve_hand_eye, span_pairs

__all__ = [
    "HandEyeCalibration",
    "HandEyeError",
    "calibration_from_dict",
    "calibration_to_dict",
    "camera_to_tool_matrix",
    "load_calibration",
    "rotation_vectors",
    "save_calibration",
    "solve_hand_eye",
    "span_pairs",
]
