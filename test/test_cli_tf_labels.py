"""The TF-label flags of `remote train`, `evaluate` and `convert --format bag-tf` on a robot's bag.

In-process (``remote_ros.cli.main``) to spare a torch start-up per case. The converted bag is
read back with the `mcap` packages, which share no code with msg_bridge.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation
from tf_bag_fixtures import (
    CAMERA_TO_TIP,
    VALID_FRAMES,
    camera_to_tip_matrix,
    image_stamps,
    world_tip,
    write_robot_bag,
)

TF_FLAGS = [
    "--tf-world",
    "world",
    "--tf-tool",
    "tip",
    "--camera-to-tool",
    *(repr(v) for v in CAMERA_TO_TIP),
]
TINY = [
    "--config",
    "remote-fc",
    "--input-size",
    "32",
    "32",
    "--batch-size",
    "4",
    "--steps-per-epoch",
    "2",
    "--epochs",
    "1",
    "--threads",
    "1",
    "--no-progress",
]


@pytest.fixture(autouse=True)
def restore_threads():
    """`remote train --threads 1` sets torch's thread count; put it back afterwards."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def robot_bag(tmp_path_factory):
    return write_robot_bag(tmp_path_factory.mktemp("tf_cli") / "robot_bag")


def test_convert_bag_tf_writes_the_tf_poses_as_ground_truth(tmp_path, remote, robot_bag):
    out = tmp_path / "labelled"
    done = remote("convert", robot_bag, out, "--format", "bag-tf", *TF_FLAGS, "--quiet")
    assert done.returncode == 0, done.stderr
    assert f"{len(image_stamps())} frames, {len(VALID_FRAMES)} poses" in done.stdout

    poses = {}
    (mcap,) = out.glob("*.mcap")
    with mcap.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/ground_truth/pose"]):
            assert channel.topic == "/ground_truth/pose" and msg.header.frame_id == "world"
            p, q = msg.pose.position, msg.pose.orientation
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            T[:3, 3] = [p.x, p.y, p.z]
            poses[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = T
    stamps = image_stamps()
    assert sorted(poses) == [int(stamps[i]) for i in VALID_FRAMES]
    for stamp, T in poses.items():
        np.testing.assert_allclose(
            T, world_tip(stamp, stamp, stamp) @ camera_to_tip_matrix(), atol=1e-9
        )
    custom = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"][
        "custom_data"
    ]
    assert custom["remote.native_unit"] == "mm"
    assert custom["remote.source_format"] == "bag-tf"


def test_train_and_evaluate_on_the_robot_bag_use_its_tf_labels(tmp_path, remote, robot_bag):
    out = tmp_path / "run"
    done = remote(
        "train", "--data", robot_bag, *TF_FLAGS, *TINY, "--frame-stride", "2", "--out", out
    )
    assert done.returncode == 0, done.stderr
    # Frames 2..9 have TF labels: pairs (i - 2, i) for i = 4..9.
    assert "6 training pairs from 1 sequence(s)" in done.stderr

    evaluated = tmp_path / "evaluate"
    done = remote(
        "evaluate",
        robot_bag,
        "--checkpoint",
        out / "last.pt",
        *TF_FLAGS,
        "--out",
        evaluated,
        "--no-bag",
        "--threads",
        "1",
    )
    assert done.returncode == 0, done.stderr
    assert "ATE (mm)" in done.stdout
    rows = np.loadtxt(evaluated / "ground_truth.tum")
    first = int(image_stamps()[VALID_FRAMES[0]])
    assert rows[0, 0] == pytest.approx(first / 1e9, abs=1e-6)
    # The TUM files are in the labels' frame: the robot's tool, not the camera.
    expected = world_tip(first, first, first)
    np.testing.assert_allclose(rows[0, 1:4], expected[:3, 3], atol=1e-9)
    estimate = np.loadtxt(evaluated / "estimate.tum")
    np.testing.assert_allclose(estimate[0], rows[0], atol=1e-12)
    label_frame = json.loads((evaluated / "metrics.json").read_text())["label_frame"]
    assert label_frame["source"] == "--camera-to-tool"
    np.testing.assert_allclose(label_frame["camera_to_tool"], camera_to_tip_matrix(), atol=1e-12)


@pytest.mark.parametrize(
    ("command", "flags", "message"),
    [
        ("train", ["--tf-world", "world"], "missing --tf-tool, --camera-to-tool"),
        (
            "train",
            [*TF_FLAGS[:4], "--camera-to-tool", "0", "0", "0", "nan", "0", "0", "1"],
            "--camera-to-tool: camera-to-tool extrinsic: non-finite values",
        ),
        ("train", [*TF_FLAGS, "--tf-tolerance-ms", "-1"], "--tf-tolerance-ms must be >= 0"),
        ("train", [*TF_FLAGS[:3], "tool9", *TF_FLAGS[4:]], "'tool9' is not in the TF tree"),
        ("convert", [], "--format bag-tf needs --tf-world, --tf-tool and --camera-to-tool"),
    ],
)
def test_bad_tf_flags_are_one_line_errors(tmp_path, remote, robot_bag, command, flags, message):
    if command == "train":
        args = ["train", "--data", robot_bag, *flags, *TINY, "--out", tmp_path / "o"]
    else:
        args = ["convert", robot_bag, tmp_path / "o", "--format", "bag-tf", *flags]
    done = remote(*args)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
