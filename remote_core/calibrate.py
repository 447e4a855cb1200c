"""Calibrate X = T_tool_cam from one labelled recording with the tracker's own motion estimates.

``calibrate_sequence`` runs the tracker (the node's, `remote_core.evaluate.track_sequence`, built
with ``HAND_EYE_TRACKER_OPTIONS``: the fixed stride, the network's own motion) over a labelled
sequence whose poses are a tool's (``remote_core.data.tool_frame.label_poses``: a
converted sequence's X is taken out first), collects its keyframe pairs, chains each unbroken
run of pairs into camera poses at the keyframes and pairs those with the labels at the same
keyframes over several spans (``remote_core.handeye.span_pairs``: longer spans rotate more,
which determines the lever and the scale), then solves AX = XB
(``remote_core.handeye.solve_hand_eye``). The camera motions' translation unit is the
tracker's, so ``translation_scale`` is label metres per tracker metre.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from remote_core.data.tool_frame import label_poses
from remote_core.evaluate import Trajectory, track_sequence
from remote_core.geometry import chain_poses
from remote_core.handeye import HandEyeCalibration, HandEyeError, solve_hand_eye, span_pairs
from remote_core.handeye.solve import MAX_ROTATION_STD_DEG
from remote_core.tracker import Tracker

DEFAULT_SPANS = (1, 4, 16)
"""Spans, in keyframe pairs, of the hand-eye pairs (see ``span_pairs``)."""

HAND_EYE_TRACKER_OPTIONS = {"keyframe_motion_px": 0.0, "fusion": False}
"""The tracker options (`remote_core.tracker_options.TrackerOptions` fields) the hand-eye's
camera motions come from, whatever the checkpoint's: the fixed stride (the spans count
keyframes, and it gives the most pairs) and the network's own motion rather than the chain fused
with a motion prior, which pulls every pair toward the prior (its rotation toward the anchor
within a few pairs) and so biases B. On bench/finetune_domain_shift.py's shifted case (seed
7101, 320 frames) the fused motions put X 12.1 deg and 118 mm off the true one, the network's
own 9.0 deg and 20 mm (docs/training.md)."""


class _LabelsAsPoses:
    """``seq`` with ``poses`` = its labels (the tracker's start pose is a label; only relative
    motions are used)."""

    def __init__(self, seq: Any) -> None:
        self._seq = seq
        self.poses = label_poses(seq)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._seq, name)

    def __len__(self) -> int:
        return len(self._seq)


def keyframe_runs(trajectory: Trajectory) -> list[tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """The tracker's keyframe pairs as unbroken runs: (keyframe indices [n + 1], camera poses
    [n + 1, 4, 4] chained from the identity) for each run of pairs whose anchor is the previous
    pair's frame (a re-anchor or a lost frame starts a new run)."""
    runs: list[tuple[list[int], list[NDArray[np.float64]]]] = []
    for a, b, rel in trajectory.relative_estimates:
        if runs and runs[-1][0][-1] == a:
            runs[-1][0].append(b)
            runs[-1][1].append(np.asarray(rel, dtype=np.float64))
        else:
            runs.append(([a, b], [np.asarray(rel, dtype=np.float64)]))
    return [
        (np.asarray(keys, dtype=np.int64), chain_poses(np.eye(4), np.asarray(rels)))
        for keys, rels in runs
    ]


def hand_eye_pairs(
    trajectory: Trajectory, labels: ArrayLike, spans: Sequence[int] = DEFAULT_SPANS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """(A, B, independent) over every keyframe run of ``trajectory`` against the
    tool ``labels`` [N, 4, 4] (NaN where not valid: those pairs are dropped by the solver)."""
    labels = np.asarray(labels, dtype=np.float64)
    A_all, B_all, independent = [], [], []
    for keys, camera in keyframe_runs(trajectory):
        A, B, mask = span_pairs(labels[keys], camera, spans)
        A_all.append(A)
        B_all.append(B)
        independent.append(mask)
    if not A_all:
        return np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), np.zeros(0, bool)
    return np.concatenate(A_all), np.concatenate(B_all), np.concatenate(independent)


def calibrate_sequence(
    sequence: Any,
    tracker: Tracker,
    *,
    spans: Sequence[int] = DEFAULT_SPANS,
    estimate_scale: bool = True,
    lever_prior: ArrayLike | None = None,
    max_rotation_std_deg: float = MAX_ROTATION_STD_DEG,
    source: str = "tracker",
    unreadable: tuple[type[Exception], ...] = (),
    workers: int = 1,
) -> HandEyeCalibration:
    """Track ``sequence`` (labels = a tool's poses) and solve X (module docstring).

    Raises HandEyeError when the tracker gave too few pairs or the motion does not determine X
    (the rotation's 1-sigma above ``max_rotation_std_deg``; inf accepts any, the result keeps
    the figures), EvaluationError when the sequence has no valid label.
    """
    labelled = _LabelsAsPoses(sequence)
    trajectory = track_sequence(tracker, labelled, unreadable=unreadable, workers=workers)
    A, B, independent = hand_eye_pairs(trajectory, labelled.poses, spans)
    valid = np.isfinite(A).all(axis=(1, 2))
    if not valid.any():
        raise HandEyeError(
            f"{getattr(sequence, 'name', 'sequence')}: the tracker gave "
            f"{len(trajectory.relative_estimates)} keyframe pair(s) with valid labels at both "
            "ends; hand-eye needs at least 3"
        )
    return solve_hand_eye(
        A,
        B,
        estimate_scale=estimate_scale,
        lever_prior=lever_prior,
        max_rotation_std_deg=max_rotation_std_deg,
        source=source,
        independent=independent,
    )
