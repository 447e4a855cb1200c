"""TrackerOptions: defaults <- checkpoint metadata <- overrides, the "center" crop, and the same
poses from tracker_node over real DDS and from `remote evaluate` for a checkpoint trained on
cropped frames (the node given no crop or stride parameter)."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from msg_bridge.bag import read_sequence
from msg_bridge.bag.convert import write_sequence
from msg_bridge.image import rgb_to_image
from msg_bridge.pose import pose_to_matrix
from msg_bridge.stamp import stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.frames import check_frame, parse_crop_words, prepare_frame, resolve_crop
from remote_core.geometry import pose_to_vec
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import load_checkpoint, save_checkpoint
from remote_core.tracker_options import TrackerOptions, load_tracker
from remote_core.train.sources import simulate_sequence
from remote_core.tum import read_tum
from remote_ros.cli import main
from remote_ros.testing.node_harness import NodeLink, start_tracker_node
from remote_ros.testing.ros_util import ros_node, stop

SIZE = 32


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(get_config("remote-fc", input_size=(SIZE, SIZE))).eval()


def test_merge_order_defaults_then_checkpoint_then_overrides(model) -> None:
    metadata = {"frame_stride": 2, "crop": "center", "jitter": 0.1}
    options = TrackerOptions.resolve(
        metadata, {"frame_stride": 3, "crop": None, "precision": "fp32"}, model=model
    )
    assert (options.frame_stride, options.crop, options.precision) == (3, "center", "fp32")
    assert options.input_size == (SIZE, SIZE) and options.pairing_tolerance == 1.0
    assert dict(options.sources) == {
        "frame_stride": "override", "keyframe_motion_px": "default",
        "keyframe_max_span": "default", "input_size": "model", "crop": "checkpoint",
        "pairing_tolerance": "default", "frame_period_ns": "default",
        "reuse_features": "default", "precision": "override", "backend": "default",
        "threads": "default", "dark_level": "default", "bright_level": "default",
        "min_contrast": "default", "fusion": "default", "image_check": "default",
        "consistency_interval": "default", "motion_prior": "default", "pair_error": "default",
        "covariance_calibration": "default",
    }  # fmt: skip
    line = options.describe()
    for part in (
        "frame_stride=3 (override)",
        "crop=center (checkpoint)",
        f"input_size={SIZE}x{SIZE} (model)",
        "pairing_tolerance=1.0 (default)",
        "precision=fp32 (override)",
        "normalisation=in the network (model)",
    ):
        assert part in line, line
    # A checkpoint trained on whole frames records crop None: that is its value, not "unset".
    whole = TrackerOptions.resolve({"crop": None}, {"frame_stride": None})
    assert whole.crop is None and whole.sources["crop"] == "checkpoint"
    assert whole.frame_stride == 4 and whole.sources["frame_stride"] == "default"
    forced = TrackerOptions.resolve({"crop": [1, 2, 30, 40]}, {"crop": "none"})
    assert forced.crop is None and forced.sources["crop"] == "override"
    assert TrackerOptions.resolve({"crop": [1, 2, 30, 40]}).crop == (1, 2, 30, 40)


@pytest.mark.parametrize(
    ("metadata", "overrides", "message"),
    [
        ({"crop": [1, 2, 3]}, {}, "checkpoint bad.pt metadata crop: expected"),
        ({"crop": "middle"}, {}, "checkpoint bad.pt metadata crop: expected 'center'"),
        ({"crop": [0, 0, 0, 10]}, {}, "checkpoint bad.pt metadata crop: .*width"),
        ({"frame_stride": 0}, {}, "checkpoint bad.pt metadata frame_stride: must be >= 1"),
        ({"frame_stride": "4"}, {}, "checkpoint bad.pt metadata frame_stride: expected an int"),
        ({}, {"pairing_tolerance": -1.0}, "parameter pairing_tolerance: must be >= 0"),
        ({}, {"precision": "fp8"}, "parameter precision: 'fp8' is not one of"),
        ({}, {"dark_level": 0.99}, r"dark_level 0.99 \(override\) must be below bright_level"),
        ({}, {"stride": 2}, r"parameter: unknown tracker options \['stride'\]"),
        (
            {"pair_error": {"rms": [1e-4] * 5, "stride": 4, "pairs": 9}},
            {},
            "checkpoint bad.pt metadata pair_error: checkpoint metadata 'pair_error': "
            "PairError.rms: expected 6 positive numbers",
        ),
        ({"pair_error": {"stride": 4}}, {}, r"metadata pair_error: .*lacks \['rms', 'pairs'\]"),
        (
            {"covariance_calibration": {"scale": [1] * 6, "pairs": 3, "sequences": 1}},
            {},
            r"metadata covariance_calibration: .*lacks \['correlation_frames'\]",
        ),
    ],
)
def test_bad_values_name_the_option_and_its_source(metadata, overrides, message) -> None:
    with pytest.raises(ValueError, match=message):
        TrackerOptions.resolve(metadata, overrides, checkpoint="bad.pt", override_label="parameter")


def test_checkpoint_metadata_reaches_the_tracker(model, tmp_path) -> None:
    path = save_checkpoint(tmp_path / "c.pt", model, {"frame_stride": 2, "crop": "center"})
    tracker = load_tracker(path, precision="fp32").tracker
    assert (tracker.frame_stride, tracker.crop, tracker.precision) == (2, "center", "fp32")
    loaded = load_tracker(path, frame_stride=5, precision="fp32")
    assert loaded.tracker.frame_stride == 5 and loaded.options.sources["crop"] == "checkpoint"
    assert loaded.metadata["crop"] == "center"
    error = {"rms": [1e-4, 1e-4, 2e-4, 5e-3, 3e-3, 3e-3], "stride": 2, "pairs": 40}
    measured = save_checkpoint(tmp_path / "e.pt", model, {"frame_stride": 2, "pair_error": error})
    loaded = load_tracker(measured, precision="fp32")
    assert loaded.options.sources["pair_error"] == "checkpoint"
    floor = loaded.tracker.motion_filter.pair_error
    assert floor is not None and floor.to_metadata()["rms"] == error["rms"]
    calibration = {
        "scale": [0.5, 0.5, 2.0, 2.0, 2.0, 0.5],
        "correlation_frames": [4.0, 8.0, 40.0, 500.0, 40.0, 40.0],
        "pairs": 900,
        "sequences": 96,
    }
    calibrated = save_checkpoint(
        tmp_path / "k.pt", model, {"frame_stride": 2, "covariance_calibration": calibration}
    )
    loaded = load_tracker(calibrated, precision="fp32")
    assert loaded.options.sources["covariance_calibration"] == "checkpoint"
    assert loaded.tracker.motion_filter.variance_scale == tuple(calibration["scale"])
    assert "scale 0.5-2, tau 4-500 frames, 900 pairs" in loaded.options.describe()
    raw = load_tracker(calibrated, precision="fp32", fusion=False)
    assert raw.tracker.motion_filter.variance_scale is None  # fitted on the fused chain
    bad = save_checkpoint(tmp_path / "bad.pt", model, {"crop": [0, 0, 8]})
    with pytest.raises(ValueError, match=f"checkpoint {bad} metadata crop"):
        load_tracker(bad)


def test_an_input_size_override_runs_the_checkpoints_weights_at_that_size(model, tmp_path) -> None:
    """The node's input_height/width and bench --size: the network is rebuilt at the size, with
    the same weights, and tracks (before, every pair failed the network's input check)."""
    path = save_checkpoint(tmp_path / "c.pt", model, {"frame_stride": 1})
    tracker = load_tracker(path, input_size=(48, 40), precision="fp32").tracker
    assert tracker.input_size == (48, 40) and tracker.model.config.input_size == (48, 40)
    assert model.config.input_size == (SIZE, SIZE)  # the loaded model is not changed in place
    rgb = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    answers = [tracker.push(np.roll(rgb, i, axis=1), i * 50_000_000) for i in range(3)]
    assert [a.state.value for a in answers] == ["initialized", "tracking", "tracking"]
    weights = dict(tracker.model.named_parameters())
    for name, value in model.named_parameters():
        torch.testing.assert_close(weights[name], value, atol=1e-3, rtol=0)  # fp16 file


def test_center_crop_is_the_centred_square_of_each_frame() -> None:
    assert resolve_crop("center", 1920, 1080) == (420, 0, 1080, 1080)  # NEPose: x in [420, 1500)
    assert resolve_crop("center", 64, 64) == (0, 0, 64, 64)
    assert resolve_crop("center", 48, 65) == (0, 8, 48, 48)
    rng = np.random.default_rng(1)
    wide = rng.integers(0, 256, size=(108, 192, 3), dtype=np.uint8)
    assert check_frame(wide, "center") == (42, 0, 108, 108)
    np.testing.assert_array_equal(
        prepare_frame(wide, (SIZE, SIZE), "center"), prepare_frame(wide[:, 42:150], (SIZE, SIZE))
    )
    square = wide[:, :108]
    np.testing.assert_array_equal(
        prepare_frame(square, (SIZE, SIZE), "center"), prepare_frame(square, (SIZE, SIZE))
    )
    assert parse_crop_words(["center"]) == "center" and parse_crop_words(["none"]) is None
    assert parse_crop_words(["1", "2", "3", "4"]) == (1, 2, 3, 4)
    with pytest.raises(ValueError, match="four integers"):
        parse_crop_words(["1", "2", "x", "4"])


def pose_rows(poses: np.ndarray) -> np.ndarray:
    """[N, 7] (t, q) with the quaternion sign fixed (qw >= 0), for comparing poses."""
    rows = pose_to_vec(np.asarray(poses))
    rows[:, 3:] *= np.sign(rows[:, 3:4])
    return rows


def _poses_from_the_node(link: NodeLink, seq, want_stamps: np.ndarray) -> list:
    """Publish every frame of ``seq`` to the node, waiting for each keyframe's pose (so none is
    dropped); the pose messages received."""
    types = rclpy_types()
    assert link.wait_ready(), "the node's topics did not match"
    for index, stamp in enumerate(seq.stamps_ns.tolist()):
        link.publish(rgb_to_image(seq.frame(index), stamp, "camera_optical", types))
        if stamp in want_stamps:
            assert link.wait_for(
                lambda stamp=stamp: any(
                    stamp_to_ns(m.header.stamp) == stamp for m in link.poses.messages
                ),
                60.0,
            ), f"no pose for stamp {stamp}"
    return list(link.poses.messages)


@pytest.mark.parametrize(
    "node_runs",
    ["in_process", pytest.param("as_process", marks=[pytest.mark.e2e, pytest.mark.slow])],
)
def test_node_over_dds_equals_remote_evaluate_with_a_cropped_checkpoint(
    tmp_path: Path, capsys, node_runs: str
) -> None:
    """The node (in this process, or its own over DDS: slow) against `remote evaluate`."""
    threads = torch.get_num_threads()
    try:
        run = tmp_path / "run"
        trained = main(
            [
                "train",
                "--data",
                "sim:5:9:colon:96x54",
                "--config",
                "remote-fc",
                "--input-size",
                str(SIZE),
                str(SIZE),
                "--crop",
                "center",
                "--frame-stride",
                "2",
                "--batch-size",
                "4",
                "--steps-per-epoch",
                "2",
                "--epochs",
                "1",
                "--jitter",
                "0",
                "--threads",
                "1",
                "--no-progress",
                "--out",
                str(run),
            ]
        )
        assert trained == 0, capsys.readouterr().err
        checkpoint = run / "last.pt"
        _, metadata = load_checkpoint(checkpoint)
        assert metadata["crop"] == "center" and metadata["frame_stride"] == 2

        bag = tmp_path / "bag"
        write_sequence(simulate_sequence("sim:6:13:colon:96x54"), bag, progress=False)
        evaluated = tmp_path / "evaluate"
        assert (
            main(
                [
                    "evaluate",
                    str(bag),
                    "--checkpoint",
                    str(checkpoint),
                    "--out",
                    str(evaluated),
                    "--precision",
                    "fp32",
                    "--threads",
                    "1",
                    "--no-bag",
                ]
            )
            == 0
        )
        assert "crop=center (checkpoint)" in capsys.readouterr().err
        want_stamps, want_poses = read_tum(evaluated / "estimate.tum")
        seq = read_sequence(bag)
        assert want_stamps.tolist() == seq.stamps_ns[::2].tolist()  # stride 2: frames 0, 2, ...

        # The same frames tracked whole must give other network poses, else the test proves
        # nothing (fusion off: the fused chain shrinks a random network's motion to the prior).
        def raw_poses(crop: str | None) -> list[np.ndarray]:
            raw = load_tracker(
                checkpoint, crop=crop, precision="fp32", initial_pose=seq.poses[0], fusion=False
            ).tracker
            frames = ((seq.frame(i), stamp) for i, stamp in enumerate(seq.stamps_ns.tolist()))
            return [a.pose for a in raw.run(frames) if a.is_estimate]

        assert np.abs(pose_rows(raw_poses("none")) - pose_rows(raw_poses(None))).max() > 1e-4
    finally:
        torch.set_num_threads(threads)

    x, y, z, qw, qx, qy, qz = pose_to_vec(seq.poses[0])
    params = ("precision:=fp32", f"initial_pose:=[{x}, {y}, {z}, {qx}, {qy}, {qz}, {qw}]")
    if node_runs == "in_process":
        from node_in_process import tracker_node_in_process

        with tracker_node_in_process(checkpoint, *params) as (_node, link):
            messages = _poses_from_the_node(link, seq, want_stamps)
    else:
        node = start_tracker_node(checkpoint, *params)
        try:
            with ros_node("options_test") as (test_node, executor):
                messages = _poses_from_the_node(NodeLink(test_node, executor), seq, want_stamps)
        finally:
            code, output = stop(node, signal.SIGINT)
        assert code == 0 and "Traceback" not in output, output
        assert "frame_stride=2 (checkpoint)" in output and "crop=center (checkpoint)" in output

    got_stamps = [stamp_to_ns(m.header.stamp) for m in messages]
    assert got_stamps == want_stamps.tolist()
    got = np.array([pose_to_matrix(m.pose) for m in messages])
    np.testing.assert_allclose(pose_rows(got), pose_rows(want_poses), atol=1e-6)
