"""`remote finetune`: argument errors, the labels -> camera split, the priors, the provenance
(fast), and one end-to-end run on a tiny simulated bag (slow)."""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from data_fixtures import random_frames

from remote_core.evaluate import Trajectory
from remote_core.geometry import make_pose, quat_to_rot
from remote_core.models.checkpoint import load_checkpoint
from remote_core.motion_prior import fit_motion_prior
from remote_core.train.finetune import (
    REQUIRED_PROVENANCE,
    complete_metadata,
    constant_velocity,
    finetune_provenance,
    prior_comparison,
    split_recording,
)
from remote_core.train.sources import InMemorySequence
from remote_ros.cli import main
from remote_ros.testing.ros_util import run_executable


def _X() -> np.ndarray:
    angle = np.radians(140.0)
    axis = np.array([0.0, 0.6, 0.8])
    quat = np.array([np.cos(angle / 2), *(np.sin(angle / 2) * axis)])
    return make_pose(quat_to_rot(quat), [0.01, -0.02, 0.15])


def _constant_motion(count: int, step: np.ndarray) -> np.ndarray:
    poses = [np.eye(4)]
    for _ in range(count - 1):
        poses.append(poses[-1] @ step)
    return np.array(poses)


STEP = make_pose(quat_to_rot(np.array([np.cos(0.002), 0.0, np.sin(0.002), 0.0])), [0, 0, 5e-4])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--time-limit", "0"], "--time-limit: must be > 0"),
        (["--val-fraction", "1.5"], "--val-fraction: must be below 1"),
        (["--batch-size", "x"], "--batch-size: expected a number"),
    ],
)
def test_bad_arguments_name_the_flag(capsys, tmp_path: Path, extra: list[str], message: str):
    with pytest.raises(SystemExit) as exited:
        main(["finetune", str(tmp_path), "--out", str(tmp_path / "o.pt"), *extra])
    assert exited.value.code == 2 and message in capsys.readouterr().err


def test_missing_inputs_are_one_line_errors(capsys, tmp_path: Path) -> None:
    assert main(["finetune", str(tmp_path / "nope"), "--out", str(tmp_path / "o.pt")]) == 2
    assert "nope: no such file or directory" in capsys.readouterr().err
    out = tmp_path / "no_folder" / "o.pt"
    assert main(["finetune", str(tmp_path), "--out", str(out)]) == 2
    assert "the output's folder" in capsys.readouterr().err and not out.exists()


def test_a_part_shorter_than_the_keyframe_rules_latest_keyframe_is_refused(
    capsys, tmp_path: Path
) -> None:
    """With a keyframe rule the tracker may wait ``--keyframe-max-span`` frames for a pair: a
    40-frame recording's 8-frame validation tail has no pair 16 frames apart, which is said
    (with the way out) before any training; the fixed stride has pairs there."""
    from msg_bridge.bag import write_sequence
    from remote_core.models import build_model, get_config
    from remote_core.models.checkpoint import save_checkpoint
    from remote_core.train.finetune import LabelledSpan
    from remote_core.train.sources import simulate_sequence

    torch.manual_seed(0)
    base = tmp_path / "tiny.pt"
    save_checkpoint(
        base,
        build_model(get_config("remote-fc", input_size=(32, 32))),
        {"frame_stride": 4, "keyframe_motion_px": 1.5, "keyframe_max_span": 16},
    )
    sim = simulate_sequence("sim:5:40:nasal:48x40")
    bag = tmp_path / "labelled"
    write_sequence(LabelledSpan(sim, 0, len(sim), sim.poses, sim.valid, "rec"), bag, progress=False)
    out = tmp_path / "ft.pt"
    argv = ["finetune", str(bag), "--out", str(out), "--checkpoint", str(base), "--no-progress"]
    assert main([*argv, "--calibration", str(_identity_calibration(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert "val part (frames 32-39 of 40" in err and "16 frames apart" in err, err
    assert "--keyframe-max-span" in err and not out.exists()


def _identity_calibration(folder: Path) -> Path:
    from remote_core.handeye.calibration import HandEyeCalibration, save_calibration

    path = folder / "identity.yaml"
    save_calibration(HandEyeCalibration(np.eye(4), 1.0, 0.0, 0.0, 1.0, 1, source="test"), path)
    return path


def test_split_converts_the_labels_and_keeps_the_tail_apart() -> None:
    camera = _constant_motion(20, STEP)
    X = _X()
    tool = camera @ np.linalg.inv(X)
    seq = InMemorySequence(
        name="rec",
        frames=random_frames(20, 8, 8),
        stamps_ns=np.arange(20) * 33_000_000,
        poses=tool,
    )
    train, val = split_recording(seq, X, 0.2, 3)
    assert (len(train), len(val)) == (16, 4) and train.name == "rec:train"
    np.testing.assert_allclose(train.poses, camera[:16], atol=1e-12)
    np.testing.assert_allclose(val.poses, camera[16:], atol=1e-12)
    np.testing.assert_array_equal(val.frame(0), seq.frame(16))
    with pytest.raises(ValueError, match=r"rec: its val part \(frames 16-19 of 20"):
        split_recording(seq, X, 0.2, 4)


def test_constant_velocity_is_exact_on_constant_motion_and_ratios_follow() -> None:
    poses = _constant_motion(9, STEP)
    indices = np.arange(0, 9, 2)
    prior = fit_motion_prior(np.repeat((STEP @ STEP)[None], 5, axis=0), stride=2)
    trajectory = Trajectory(
        name="t",
        indices=indices,
        stamps_ns=indices * 33_000_000,
        estimate=np.repeat(poses[:1], len(indices), axis=0),
        ground_truth=poses[indices],
    )
    np.testing.assert_allclose(
        constant_velocity(trajectory, prior).estimate, poses[indices], atol=1e-12
    )
    slide = make_pose(np.eye(3), [1e-4, 0.0, 5e-4])
    straight = _constant_motion(9, slide)
    per_frame = fit_motion_prior(np.repeat(slide[None], 5, axis=0), stride=1)
    moved = constant_velocity(replace(trajectory, ground_truth=straight[indices]), per_frame)
    np.testing.assert_allclose(moved.estimate, straight[indices], atol=1e-12)
    comparison = prior_comparison(trajectory, prior)
    assert comparison["ratios"]["no_motion"]["ATE_m"] == pytest.approx(1.0)
    assert comparison["constant_velocity"]["ATE_m"] < 1e-9
    assert comparison["ratios"]["constant_velocity"]["RTE_m"] > 1e3


def test_provenance_is_complete_or_says_what_is_missing() -> None:
    fields = {key: 1 for key in REQUIRED_PROVENANCE}
    assert finetune_provenance(**fields) == fields
    with pytest.raises(ValueError, match="missing base_sha256"):
        finetune_provenance(**{k: v for k, v in fields.items() if k != "base_sha256"})
    metadata = {"camera_to_tool": np.eye(4).tolist(), "motion_prior": {"pairs": 3}}
    assert complete_metadata({**metadata, "finetune": fields}) == []
    lacking = complete_metadata({"camera_to_tool": [[1, 0], [0, 1]], "finetune": {"recording": 1}})
    assert lacking[:3] == ["camera_to_tool", "motion_prior", "finetune.base_checkpoint"]


@pytest.mark.slow
def test_finetune_end_to_end_lowers_validation_error_and_writes_full_metadata(
    tmp_path: Path,
) -> None:
    """About a minute: a tiny base checkpoint, a 48-frame simulated bag with marker-frame
    labels (X of 140 deg, 15 cm lever), a keyframe rule given on the command line; validation
    ATE falls, the metadata is complete and carries the rule."""
    from msg_bridge.bag import write_sequence
    from remote_core.models import build_model, get_config
    from remote_core.models.checkpoint import save_checkpoint
    from remote_core.train.finetune import LabelledSpan
    from remote_core.train.sources import simulate_sequence

    torch.manual_seed(0)
    base = tmp_path / "tiny.pt"
    save_checkpoint(
        base,
        build_model(get_config("remote-fc", input_size=(32, 32))),
        {"frame_stride": 2, "crop": "center"},
    )
    sim = simulate_sequence("sim:5:48:nasal:48x40")
    tool = sim.poses @ np.linalg.inv(_X())
    bag = tmp_path / "labelled"
    write_sequence(LabelledSpan(sim, 0, len(sim), tool, sim.valid, "rec"), bag, progress=False)
    out = tmp_path / "ft.pt"
    done: subprocess.CompletedProcess[str] = run_executable(
        "remote",
        "finetune",
        str(bag),
        "--out",
        str(out),
        "--checkpoint",
        str(base),
        "--time-limit",
        "1",
        "--keyframe-motion-px",
        "1",
        "--keyframe-max-span",
        "6",
        "--lr",
        "1e-3",
        "--threads",
        "1",
        "--no-progress",
        timeout_s=300,
    )
    assert done.returncode == 0, done.stderr
    assert "x no motion" in done.stdout and "x constant velocity" in done.stdout
    _model, metadata = load_checkpoint(out)
    assert complete_metadata(metadata) == []
    record = metadata["finetune"]
    before = record["validation"]["before"]["model"]["ATE_m"]
    after = record["validation"]["after"]["model"]["ATE_m"]
    assert after < before and record["best_epoch"] >= 1
    assert record["base_checkpoint"] == str(base) and len(record["base_sha256"]) == 64
    assert (record["train_frames"], record["val_frames"]) == (38, 10)
    # The keyframe rule given: trained at its spacings, stored for the tracker.
    assert (metadata["keyframe_motion_px"], metadata["keyframe_max_span"]) == (1.0, 6)
    assert record["settings"]["training_spans"] == [2, 4, 6]
    assert metadata["motion_prior"]["pairs"] > 0 and metadata["init"] == str(base)
    assert (tmp_path / "ft.run" / "log.csv").is_file()
    assert not (tmp_path / "ft.run" / "last.pt").exists()
