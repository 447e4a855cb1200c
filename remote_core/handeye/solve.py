"""Hand-eye calibration AX = XB: the camera-to-tool transform X = T_tool_cam from paired motions.

A_i = inv(T_world_tool_a) @ T_world_tool_b is a labelled relative motion of the tool (an
optical tracker's marker, a robot's flange), B_i the same interval's relative motion of the
camera (the tracker's prediction, camera optical frame), and T_world_cam = T_world_tool @ X
for every frame, so A_i X = X B_i. Split into rotation and translation, with the camera's
translation in its own unit (``s`` label metres per camera metre):

    R_A R_X = R_X R_B                      ->  w_A = R_X w_B   (rotation vectors, radians)
    t_A = s R_X t_B + (I - R_A) t_X

A hand-held endoscope rotates a few degrees in all while it advances along its viewing axis
(NOTES §6): the rotation axes alone (Tsai, Park, Daniilidis) leave X ill-conditioned, and the
translations carry most of the rotation. ``solve_hand_eye`` therefore fits R_X to both vector
sets at once (a weighted Wahba/Kabsch problem, each set normalised by its own residual noise,
never below the labels' noise floor), alternating with a linear least-squares fit of (s, t_X),
with Huber weights per pair against the noisy per-pair motion estimates. The components of t_X
that the pairs' rotations cannot determine keep the prior (zero unless given), and the result
says how many were estimated. When the rotation itself is undetermined (one translation
direction and too little rotation: the rotation about that direction is free) it raises
HandEyeError with the figures.

Units: metres, radians inside; the result's residuals in degrees and metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.geometry import make_pose, quat_log, relative_pose, rot_to_quat, rotation_angle
from remote_core.handeye.calibration import HandEyeCalibration, HandEyeError

Array = NDArray[np.float64]

MIN_PAIRS = 3
"""Fewest usable pairs ``solve_hand_eye`` accepts."""

ROTATION_NOISE_FLOOR_DEG = 0.05
"""Least per-pair rotation noise assumed (degrees): an optical tracker's marker fit (RMS about
0.1 mm) on a 10-20 cm lever moves the tool's orientation by about 0.04 deg per pose."""

TRANSLATION_NOISE_FLOOR_M = 1.4e-4
"""Least per-pair translation noise assumed (label metres): 0.1 mm per pose, two poses a pair."""

MAX_ROTATION_STD_DEG = 3.0
"""Refuse when the rotation of X about its worst-determined axis has a larger 1-sigma (deg)."""

MAX_LEVER_STD_M = 0.01
"""A component of t_X is estimated only where its 1-sigma is below this (metres)."""

HUBER_K = 3.0
"""Huber threshold on a pair's normalised residual (norm of a 3-vector / noise per axis)."""

MIN_SCALE_SHARE = 0.1
"""Least scale s, as a share of the travel ratio (the tool's summed translation over the
camera's), that a fit with an estimated lever may end at. Below it the lever has taken over the
tool's translation from the labels' own rotations: under a steady turn (I - R_A) t_X is a
near-constant vector, like a steady advance, so it explains the labels without the camera. The
fit is then redone with the lever at its prior (``lever_held_back``). Measured figures are in
docs/training.md ("Hand-eye lever guard"): where the tracker has no rotation signal the held fit
turned X errors of 84 and 177 deg into 16 and 24; where its rotations are good it lifts a scale
near zero to a quarter of the truth and moves X by a few degrees either way (once 10 deg worse),
which is why the share is 0.1 and not larger."""

_CHI3_MEDIAN = 1.5382
"""Median of the norm of a 3-vector of unit normal components (sqrt of chi2(3)'s median)."""


def rotation_vectors(R: ArrayLike) -> Array:
    """Rotation vectors [..., 3] (axis * angle, radians) of rotation matrices [..., 3, 3]."""
    return 2.0 * quat_log(rot_to_quat(R))


def _skew(v: Array) -> Array:
    """Cross-product matrices [..., 3, 3] of vectors [..., 3]."""
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def _wahba(a: Array, b: Array, w: Array) -> Array:
    """Rotation R minimising sum w_i |a_i - R b_i|^2 (Kabsch via SVD, det +1)."""
    H = np.einsum("n,ni,nj->ij", w, a, b)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def _huber(normalised: Array) -> Array:
    """Huber IRLS weights of normalised residual norms."""
    return np.minimum(1.0, HUBER_K / np.maximum(normalised, 1e-12))


def _noise(residuals: Array, weights: Array, floor: float) -> float:
    """Per-axis noise of 3-vector residuals [N, 3] (median-based among the pairs that carry
    weight), never below ``floor``."""
    norms = np.linalg.norm(residuals, axis=1)[weights > 0.5]
    if norms.size == 0:
        norms = np.linalg.norm(residuals, axis=1)
    return max(floor, float(np.median(norms)) / _CHI3_MEDIAN)


def _as_motions(motions: ArrayLike, name: str) -> Array:
    arr = np.asarray(motions, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected relative motions of shape (N, 4, 4), got {arr.shape}")
    return arr


@dataclass(frozen=True)
class _Fit:
    """One alternation's result (`_alternate`): X's rotation, the scale, the lever and its
    estimated components, and the noise and Huber weights of the last iteration."""

    R_X: Array
    scale: float
    t_X: Array
    basis: Array
    lever_std: float
    sigma_w: float
    sigma_t: float
    weight_w: Array
    weight_t: Array


def _alternate(
    A: Array,
    B: Array,
    prior: Array,
    independent_share: float,
    estimate_scale: bool,
    travel_ratio: float,
    rot_floor: float,
    translation_noise_floor_m: float,
    max_lever_std_m: float,
    iterations: int,
) -> _Fit:
    """Alternate the weighted Wahba fit of R_X with the least squares of (s, t_X), Huber
    weights and noise re-estimated each round, from R_X = I, s = ``travel_ratio`` (or 1 when
    not estimated) and t_X = ``prior`` (module docstring)."""
    n = len(A)
    R_A, t_A = A[:, :3, :3], A[:, :3, 3]
    t_B = B[:, :3, 3]
    w_A, w_B = rotation_vectors(R_A), rotation_vectors(B[:, :3, :3])
    lever_J = np.eye(3) - R_A  # t_A = s R_X t_B + lever_J t_X
    sigma_w = max(rot_floor, float(np.median(np.linalg.norm(w_A, axis=1))))
    sigma_t = max(translation_noise_floor_m, float(np.median(np.linalg.norm(t_A, axis=1))))
    scale = travel_ratio if estimate_scale else 1.0
    t_X = prior.copy()
    weight_w = np.ones(n)
    weight_t = np.ones(n)
    R_X = np.eye(3)
    basis = np.zeros((3, 0))
    lever_std = float("nan")
    for _ in range(iterations):
        previous = (R_X.copy(), scale, t_X.copy())
        a = np.concatenate([w_A / sigma_w, (t_A - lever_J @ t_X) / sigma_t])
        b = np.concatenate([w_B / sigma_w, scale * t_B / sigma_t])
        R_X = _wahba(a, b, np.concatenate([weight_w, weight_t]))
        scale, t_X, basis, lever_std = _fit_scale_lever(
            t_A,
            R_X @ t_B[..., None],
            lever_J,
            weight_t / sigma_t**2,
            independent_share * weight_t / sigma_t**2,
            prior,
            estimate_scale,
            scale,
            max_lever_std_m,
        )
        r_w = w_A - w_B @ R_X.T
        r_t = t_A - scale * (t_B @ R_X.T) - lever_J @ t_X
        sigma_w = _noise(r_w, weight_w, rot_floor)
        sigma_t = _noise(r_t, weight_t, translation_noise_floor_m)
        weight_w = _huber(np.linalg.norm(r_w, axis=1) / sigma_w)
        weight_t = _huber(np.linalg.norm(r_t, axis=1) / sigma_t)
        change = (
            float(rotation_angle(previous[0].T @ R_X))
            + abs(scale - previous[1]) / max(abs(scale), 1e-12)
            + float(np.linalg.norm(t_X - previous[2]))
        )
        if change < 1e-10:
            break
    return _Fit(R_X, scale, t_X, basis, lever_std, sigma_w, sigma_t, weight_w, weight_t)


def solve_hand_eye(
    tool_motions: ArrayLike,
    camera_motions: ArrayLike,
    *,
    estimate_scale: bool = True,
    lever_prior: ArrayLike | None = None,
    source: str = "",
    rotation_noise_floor_deg: float = ROTATION_NOISE_FLOOR_DEG,
    translation_noise_floor_m: float = TRANSLATION_NOISE_FLOOR_M,
    max_rotation_std_deg: float = MAX_ROTATION_STD_DEG,
    max_lever_std_m: float = MAX_LEVER_STD_M,
    independent: ArrayLike | None = None,
    iterations: int = 50,
) -> HandEyeCalibration:
    """Solve A_i X = X B_i for X = T_tool_cam (see the module docstring).

    ``tool_motions`` [N, 4, 4]: A_i = inv(T_tool_a) @ T_tool_b from the labels, metres;
    ``camera_motions`` [N, 4, 4]: B_i, the same intervals' camera motions (optical frame, the
    camera's own translation unit). ``estimate_scale``: fit s (label m per camera m), else s = 1.
    ``lever_prior`` [3]: t_X (metres) kept where the rotations cannot determine it (default 0).
    ``independent`` [N] bool: the pairs whose errors are independent (disjoint intervals, e.g.
    ``span_pairs``' shortest span; None: all). Every pair enters the fit; the rotation's
    1-sigma, the conditioning and the refusal use the independent pairs' information only,
    since chained spans share errors (and a tracker's bias) that would otherwise count many
    times; the lever's 1-sigma uses every pair's information scaled by the independent share.
    Pairs with a non-finite motion are dropped.
    When the fit with an estimated lever ends with the scale under ``MIN_SCALE_SHARE`` of the
    travel ratio, it is redone with the lever at ``lever_prior`` (``lever_held_back`` True).
    Raises HandEyeError (fewer than MIN_PAIRS usable pairs, no translation, or X's rotation
    1-sigma above ``max_rotation_std_deg``) and ValueError for wrong shapes.
    """
    A = _as_motions(tool_motions, "tool_motions")
    B = _as_motions(camera_motions, "camera_motions")
    if len(A) != len(B):
        raise ValueError(f"tool_motions has {len(A)} pairs, camera_motions {len(B)}")
    mask = np.ones(len(A), bool) if independent is None else np.asarray(independent, bool)
    if mask.shape != (len(A),):
        raise ValueError(f"independent: expected {len(A)} flags, got shape {mask.shape}")
    finite = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    A, B, mask = A[finite], B[finite], mask[finite]
    n = len(A)
    if n < MIN_PAIRS:
        raise HandEyeError(
            f"hand-eye needs at least {MIN_PAIRS} pairs with finite motions, got {n}"
        )
    if not mask.any():
        raise HandEyeError("hand-eye: none of the independent pairs has finite motions")
    # The lever is determined by the labels' rotations over every span; its 1-sigma counts the
    # pairs' information at the share of independent ones.
    independent_share = float(mask.mean())
    prior = np.zeros(3) if lever_prior is None else np.asarray(lever_prior, dtype=np.float64)
    if prior.shape != (3,) or not np.all(np.isfinite(prior)):
        raise ValueError(f"lever_prior: expected 3 finite numbers, got {prior.tolist()}")
    R_A, t_A = A[:, :3, :3], A[:, :3, 3]
    R_B, t_B = B[:, :3, :3], B[:, :3, 3]
    w_A, w_B = rotation_vectors(R_A), rotation_vectors(R_B)
    lever_J = np.eye(3) - R_A  # t_A = s R_X t_B + lever_J t_X
    camera_travel = float(np.linalg.norm(t_B, axis=1).sum())
    tool_travel = float(np.linalg.norm(t_A, axis=1).sum())
    if camera_travel <= 0 or tool_travel <= 0:
        raise HandEyeError(
            "hand-eye: no translation in the "
            + ("camera" if camera_travel <= 0 else "tool")
            + " motions, so neither the scale nor the rotation about the rotation axis is "
            "determined"
        )
    rot_floor = math.radians(rotation_noise_floor_deg)
    travel_ratio = tool_travel / camera_travel

    def fit_with(lever_limit_m: float) -> _Fit:
        return _alternate(
            A,
            B,
            prior,
            independent_share,
            estimate_scale,
            travel_ratio,
            rot_floor,
            translation_noise_floor_m,
            lever_limit_m,
            iterations,
        )

    fit = fit_with(max_lever_std_m)
    # An estimated lever that leaves the camera's translation almost no part (MIN_SCALE_SHARE)
    lever_held_back = (
        estimate_scale and fit.basis.shape[1] > 0 and fit.scale < MIN_SCALE_SHARE * travel_ratio
    )
    if lever_held_back:
        fit = fit_with(0.0)
    R_X, scale, t_X, basis, lever_std = fit.R_X, fit.scale, fit.t_X, fit.basis, fit.lever_std
    sigma_w, sigma_t, weight_w, weight_t = fit.sigma_w, fit.sigma_t, fit.weight_w, fit.weight_t
    # Information about a small rotation d of X (R_X -> exp(d) R_X): sum w [c]_x^T [c]_x over
    # the camera vectors c mapped into the tool frame, each normalised by its noise.
    c = np.concatenate([w_B @ R_X.T / sigma_w, scale * (t_B @ R_X.T) / sigma_t])
    cw = np.concatenate([weight_w * mask, weight_t * mask])
    S = _skew(c)
    info = np.einsum("n,nji,njk->ik", cw, S, S)
    eig = np.clip(np.linalg.eigvalsh(info), 0.0, None)
    condition = math.sqrt(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
    rotation_std_deg = math.degrees(1.0 / math.sqrt(eig[0])) if eig[0] > 0 else math.inf
    # Over the independent pairs: their intervals tile the recording once.
    total_rotation_deg = math.degrees(float(np.linalg.norm(w_A[mask], axis=1).sum()))
    if rotation_std_deg > max_rotation_std_deg:
        direction_spread = _direction_spread_deg(t_A[mask])
        raise HandEyeError(
            f"hand-eye: the motion does not determine X's rotation: its 1-sigma about the "
            f"worst axis is {rotation_std_deg:.3g} deg (limit {max_rotation_std_deg:g}), "
            f"condition {condition:.3g}; the labels rotate {total_rotation_deg:.2f} deg in all "
            f"over {int(mask.sum())} independent pairs and their translation directions "
            f"spread {direction_spread:.2f} deg (RMS from the mean); record motion that turns "
            "the scope or moves it along more than one direction"
        )
    residual_rot = rotation_angle(np.swapaxes(R_A @ R_X, -1, -2) @ (R_X @ R_B))
    r_t = t_A - scale * (t_B @ R_X.T) - lever_J @ t_X
    return HandEyeCalibration(
        camera_to_tool=make_pose(R_X, t_X),
        translation_scale=float(scale),
        rotation_residual_deg=math.degrees(float(np.sqrt(np.mean(residual_rot**2)))),
        translation_residual_m=float(np.sqrt(np.mean(np.sum(r_t**2, axis=1)))),
        condition=float(condition),
        pairs=n,
        source=source,
        rotation_std_deg=float(rotation_std_deg),
        lever_axes_estimated=int(basis.shape[1]),
        lever_std_m=lever_std,
        lever_held_back=bool(lever_held_back),
    )


def span_pairs(
    tool_poses: ArrayLike, camera_poses: ArrayLike, spans: Sequence[int] = (1, 4, 16)
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Hand-eye pairs over several spans of one sequence's keyframes.

    ``tool_poses`` [N, 4, 4]: the labels T_world_tool at N keyframes; ``camera_poses``
    [N, 4, 4]: the camera's poses at the same keyframes in any fixed world frame (e.g. the
    tracker's chained relative motions from the identity). For each span m, every keyframe i
    with i + m < N gives A = inv(tool_i) @ tool_{i+m} and B = inv(cam_i) @ cam_{i+m}: longer
    spans rotate more, which is what determines the lever t_X and, through it, the scale.
    Returns (A [M, 4, 4], B [M, 4, 4], independent [M]): the shortest span's pairs, disjoint
    consecutive intervals, are the independent ones (``solve_hand_eye``'s ``independent``).
    """
    tool = _as_motions(tool_poses, "tool_poses")
    camera = _as_motions(camera_poses, "camera_poses")
    if len(tool) != len(camera):
        raise ValueError(f"tool_poses has {len(tool)} keyframes, camera_poses {len(camera)}")
    if any(int(m) < 1 for m in spans):
        raise ValueError(f"spans: expected positive integers, got {list(spans)}")
    A, B, independent = [], [], []
    shortest = min(int(m) for m in spans) if len(spans) else 1
    for m in sorted({int(m) for m in spans}):
        start = np.arange(len(tool) - m)
        if start.size == 0:
            continue
        A.append(relative_pose(tool[start], tool[start + m]))
        B.append(relative_pose(camera[start], camera[start + m]))
        independent.append(np.full(start.size, m == shortest))
    if not A:
        return np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), np.zeros(0, bool)
    return np.concatenate(A), np.concatenate(B), np.concatenate(independent)


def _fit_scale_lever(
    t_A: Array,
    rotated_t_B: Array,
    lever_J: Array,
    weights: Array,
    info_weights: Array,
    prior: Array,
    estimate_scale: bool,
    scale: float,
    max_lever_std_m: float,
) -> tuple[float, Array, Array, float]:
    """Weighted least squares of t_A = s (R_X t_B) + lever_J t_X for s (if estimated) and the
    components of t_X the rotations determine (1-sigma below ``max_lever_std_m``), the rest at
    ``prior``; the 1-sigma from ``info_weights`` (the independent pairs'). Returns (s, t_X,
    basis [3, k] of the estimated components, worst 1-sigma)."""
    info = np.einsum("n,nji,njk->ik", info_weights, lever_J, lever_J)
    eigval, eigvec = np.linalg.eigh(info)
    with np.errstate(divide="ignore"):
        std = np.where(eigval > 0, 1.0 / np.sqrt(np.maximum(eigval, 1e-300)), np.inf)
    basis = eigvec[:, std < max_lever_std_m]
    columns = [lever_J @ basis]
    if estimate_scale:
        columns.insert(0, rotated_t_B)
    design = np.concatenate(columns, axis=2)  # [N, 3, unknowns]
    target = t_A - lever_J @ prior
    if not estimate_scale:
        target = target - scale * rotated_t_B[..., 0]
    if design.shape[2] == 0:
        return scale, prior.copy(), basis, float("nan")
    root = np.sqrt(weights)[:, None, None]
    M = (design * root).reshape(-1, design.shape[2])
    y = (target[..., None] * root).reshape(-1)
    solution = np.linalg.lstsq(M, y, rcond=None)[0]
    if estimate_scale:
        scale, solution = float(solution[0]), solution[1:]
    worst = float(std[std < max_lever_std_m].max()) if basis.shape[1] else float("nan")
    return scale, prior + basis @ solution, basis, worst


def _direction_spread_deg(t: Array) -> float:
    """RMS angle (degrees) of the translation directions from their mean direction."""
    norms = np.linalg.norm(t, axis=1)
    units = t[norms > 0] / norms[norms > 0, None]
    mean = units.mean(axis=0)
    mean /= max(np.linalg.norm(mean), 1e-12)
    angles = np.arccos(np.clip(units @ mean, -1.0, 1.0))
    return math.degrees(float(np.sqrt(np.mean(angles**2))))
