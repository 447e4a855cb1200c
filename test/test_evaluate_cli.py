"""`remote evaluate` end to end: simulate -> convert -> evaluate with a tiny random checkpoint.

The commands run in this process (`remote_ros.cli.main`, output captured); the `remote`
executable itself: test_package_layout.py."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from msg_bridge.bag import read_sequence
from remote_core.evaluate import no_motion, track_sequence
from remote_core.metrics import METRIC_NAMES, STATISTICS
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import save_checkpoint
from remote_core.tracker import Tracker
from remote_core.tum import read_tum


def _remote(*args: str) -> SimpleNamespace:
    """`remote ARGS` in this process: SimpleNamespace(returncode, stdout, stderr); torch's
    thread count, which the commands set, is restored."""
    from remote_ros.cli import main

    threads = torch.get_num_threads()
    stdout, stderr = io.StringIO(), io.StringIO()
    try:
        with redirect_stdout(stdout), redirect_stderr(stderr):
            returncode = main([str(a) for a in args])
    finally:
        torch.set_num_threads(threads)
    return SimpleNamespace(
        returncode=returncode, stdout=stdout.getvalue(), stderr=stderr.getvalue()
    )


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    sim = _remote(
        "simulate",
        "--out",
        str(root / "sim"),
        "--frames",
        "17",
        "--size",
        "64",
        "64",
        "--seed",
        "5",
        "--quiet",
    )
    assert sim.returncode == 0, sim.stderr
    done = _remote("convert", "--format", "simcol", str(root / "sim"), str(root / "bag"), "--quiet")
    assert done.returncode == 0, done.stderr
    return root / "bag"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = build_model(get_config("remote-fc", input_size=(32, 32)))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, model, {"frame_stride": 4})
    return path


def test_evaluate_writes_metrics_tum_plots_and_a_readable_result_bag(bag, checkpoint, tmp_path):
    out = tmp_path / "out"
    done = _remote(
        "evaluate",
        str(bag),
        "--checkpoint",
        str(checkpoint),
        "--out",
        str(out),
        "--json",
        str(tmp_path / "m.json"),
        "--threads",
        "1",
        "--backend",
        "torch",
    )
    assert done.returncode == 0, done.stderr
    assert "ATE (cm)" in done.stdout  # the table in SimCol's native unit

    metrics = json.loads((tmp_path / "m.json").read_text())
    assert metrics == json.loads((out / "metrics.json").read_text())
    for name in METRIC_NAMES:
        assert set(metrics[name]) == set(STATISTICS)
    assert metrics["frames"] == 5 and metrics["pairs"] == 4  # frames 0, 4, 8, 12, 16
    assert metrics["protocol"] == "paper"

    stamps, est = read_tum(out / "estimate.tum")
    gt_stamps, gt = read_tum(out / "ground_truth.tum")
    np.testing.assert_array_equal(stamps, gt_stamps)
    sequence = read_sequence(bag)
    np.testing.assert_array_equal(stamps, sequence.stamps_ns[::4])
    np.testing.assert_allclose(gt, sequence.poses[::4], atol=1e-9)
    np.testing.assert_allclose(est[0], gt[0], atol=1e-9)  # starts at the known initial pose
    ate = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1).mean()
    assert metrics["ATE"]["mean"] == pytest.approx(ate, rel=1e-6)

    run = json.loads((out / "run.json").read_text())
    assert run["frame_stride"] == 4 and run["scored_frames"] == 5
    travelled = np.linalg.norm(gt[:, :3, 3] - gt[0, :3, 3], axis=1).mean()
    assert run["no_motion"]["ATE"]["mean"] == pytest.approx(travelled, rel=1e-6)
    assert "ratio to no motion" in done.stdout
    covariance = metrics["covariance"]  # the fused chain's, per pair and per chained pose
    assert covariance["pairs"] == 4 and covariance["poses"] == 4
    poses = covariance["pose_normalised_error_variance"]
    assert list(poses) == ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert all(v is not None and v > 0 for v in poses.values()), poses
    assert "covariance, 4 poses: mean square of error / std" in done.stdout

    for name in ("trajectory_3d.png", "trajectory_views.png", "errors.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.shape[0] > 100, name

    mcap_files = list((out / "result_bag").glob("*.mcap"))
    assert len(mcap_files) == 1 and (out / "result_bag" / "metadata.yaml").is_file()
    seen: dict[str, list] = {}
    with open(mcap_files[0], "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros_msg in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, []).append((message.log_time, ros_msg))
    assert [t for t, _ in seen["/remote/pose"]] == list(stamps)
    last_path = seen["/remote/path"][-1][1]
    assert len(last_path.poses) == len(stamps)
    position = seen["/remote/pose"][-1][1].pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], est[-1, :3, 3], atol=1e-9)
    assert len(seen["/ground_truth/path"][-1][1].poses) == len(stamps)


@pytest.mark.slow
def test_two_workers_write_the_same_trajectory(bag, checkpoint, tmp_path):
    outs = {}
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        done = _remote(
            "evaluate", str(bag), "--checkpoint", str(checkpoint), "--out", str(out),
            "--threads", "1", "--workers", workers, "--no-bag", "--backend", "torch",
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert "4 pairs in" in done.stderr and f"{workers} worker(s)" in done.stderr
        run = json.loads((out / "run.json").read_text())
        assert run["workers"] == int(workers) and run["pairs_per_s"] > 0
        outs[workers] = read_tum(out / "estimate.tum")
    np.testing.assert_array_equal(outs["1"][0], outs["2"][0])
    np.testing.assert_allclose(outs["1"][1], outs["2"][1], atol=1e-9, rtol=0)
    refused = _remote("evaluate", str(bag), "--checkpoint", str(checkpoint), "--workers", "0")
    assert refused.returncode != 0 and "--workers must be >= 1, got 0" in refused.stderr


def test_offline_tracking_equals_the_tracker_and_no_motion_holds_the_start(bag, checkpoint):
    from remote_core.models.checkpoint import load_checkpoint

    sequence = read_sequence(bag)
    model, _ = load_checkpoint(checkpoint)
    trajectory = track_sequence(Tracker(model, frame_stride=4), sequence)
    tracker = Tracker(model, frame_stride=4, initial_pose=sequence.poses[0])
    direct = [
        a.pose
        for a in tracker.run((sequence.frame(i), int(s)) for i, s in enumerate(sequence.stamps_ns))
    ]
    np.testing.assert_array_equal(trajectory.estimate, np.stack(direct))
    still = no_motion(sequence, 4)
    np.testing.assert_array_equal(still.estimate, np.repeat(sequence.poses[:1], 5, axis=0))
    assert still.metrics()["ATE"]["mean"] > 0


def test_evaluate_reports_a_bad_checkpoint_in_one_line(bag, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    done = _remote("evaluate", str(bag), "--checkpoint", str(bad), "--out", str(tmp_path / "o"))
    assert done.returncode == 2
    assert "bad.pt" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.slow  # three evaluations, 26-33 s: the default set stays under its 4 minutes
def test_evaluate_scores_in_the_tool_frame_of_a_calibration_or_checkpoint(
    bag, checkpoint, tmp_path, capsys
):
    """--calibration FILE (X and translation_scale) > checkpoint metadata camera_to_tool >
    identity: the TUM files hold the labels as read and the camera chain mapped by inv(X),
    starting at the first label, its translations scaled by the calibration's scale."""
    from remote_core.geometry import invert_pose, make_pose, quat_exp, quat_to_rot
    from remote_core.handeye import HandEyeCalibration, save_calibration
    from remote_core.models.checkpoint import load_checkpoint
    from remote_ros.cli import main

    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    X = make_pose(quat_to_rot(quat_exp(axis * np.radians(140.0) / 2)), [0.12, -0.05, 0.06])
    calib = tmp_path / "calib.yaml"
    save_calibration(HandEyeCalibration(X, 0.5, 0.1, 1e-4, 1.5, 40, "test"), calib)
    model, _ = load_checkpoint(checkpoint)
    with_x = tmp_path / "with_x.pt"
    save_checkpoint(with_x, model, {"frame_stride": 4, "camera_to_tool": X.tolist()})

    def evaluate(name: str, ckpt, *flags: str) -> tuple[dict, np.ndarray, np.ndarray]:
        out = tmp_path / name
        args = ["evaluate", str(bag), "--checkpoint", str(ckpt), "--out", str(out), "--no-bag"]
        assert main([*args, "--threads", "1", "--workers", "1", "--backend", "torch", *flags]) == 0
        _, est = read_tum(out / "estimate.tum")
        _, gt = read_tum(out / "ground_truth.tum")
        return json.loads((out / "metrics.json").read_text()), est, gt

    camera_metrics, camera_est, labels = evaluate("camera", checkpoint)
    assert camera_metrics["label_frame"]["source"].startswith("identity")
    tool_metrics, tool_est, tool_gt = evaluate("tool", with_x, "--calibration", str(calib))
    assert tool_metrics["label_frame"]["source"] == f"calibration:{calib}"
    assert tool_metrics["label_frame"]["translation_scale"] == 0.5
    np.testing.assert_allclose(tool_gt, labels, atol=1e-9)  # the labels as read
    np.testing.assert_allclose(tool_est[0], labels[0], atol=1e-9)
    # The same network motions (the camera chain is estimate @ X), translations scaled by 0.5.
    camera_motion = invert_pose(camera_est[0]) @ camera_est
    tool_motion = invert_pose(tool_est[0] @ X) @ tool_est @ X
    np.testing.assert_allclose(tool_motion[:, :3, :3], camera_motion[:, :3, :3], atol=1e-5)
    np.testing.assert_allclose(tool_motion[:, :3, 3], 0.5 * camera_motion[:, :3, 3], atol=1e-6)
    assert tool_metrics["ATE"]["mean"] != pytest.approx(camera_metrics["ATE"]["mean"], rel=1e-3)
    from_ckpt, _, _ = evaluate("ckpt", with_x)
    assert from_ckpt["label_frame"]["source"] == f"checkpoint:{with_x}"
    assert from_ckpt["ROT"]["mean"] == pytest.approx(tool_metrics["ROT"]["mean"], rel=1e-4)
    np.testing.assert_allclose(from_ckpt["label_frame"]["camera_to_tool"], X, atol=1e-12)

    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera_to_tool: {translation: [0, 0, 0]}\n")
    args = ["evaluate", str(bag), "--checkpoint", str(checkpoint), "--out", str(tmp_path / "b")]
    assert main([*args, "--calibration", str(bad), "--threads", "1"]) == 2
    assert f"{bad}: not a camera-to-tool calibration" in capsys.readouterr().err


def test_evaluate_pairs_frames_by_the_keyframe_rule_it_is_given(bag, checkpoint, tmp_path):
    """--keyframe-motion-px / --keyframe-max-span reach the tracker: a motion the simulated
    camera never makes at 32 x 32 puts every keyframe at the latest span, 8 frames."""
    out = tmp_path / "out"
    args = ["--checkpoint", str(checkpoint), "--out", str(out), "--no-bag", "--threads", "1"]
    rule = ["--keyframe-motion-px", "1000", "--keyframe-max-span", "8", "--backend", "torch"]
    done = _remote("evaluate", str(bag), *args, *rule)
    assert done.returncode == 0, done.stderr
    stamps, _est = read_tum(out / "estimate.tum")
    sequence = read_sequence(bag)
    np.testing.assert_array_equal(stamps, sequence.stamps_ns[::8][: len(stamps)])
    assert len(stamps) >= 2
    run = json.loads((out / "run.json").read_text())
    assert (
        "keyframe_motion_px=1000.0 (override), keyframe_max_span=8 (override)"
        in run["tracker_options"]
    )
    from remote_ros.cli import main

    stderr = io.StringIO()
    with pytest.raises(SystemExit) as refused, redirect_stderr(stderr):
        main(["evaluate", str(bag), *args, "--keyframe-motion-px", "-1"])
    assert refused.value.code == 2
    assert "--keyframe-motion-px: must be a number of pixels >= 0, got -1" in stderr.getvalue()
