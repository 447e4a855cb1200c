"""Faults a user or an attacker can cause: bad checkpoints, damaged bags, interrupted conversions.

- Checkpoints that are truncated, of another architecture or malicious (a pickle that runs code)
  stop tracker_node at start-up with one line naming the file, exit code 1; the code in the
  malicious one never runs (it does run under a plain ``torch.load``, so the test can fail).
  `remote evaluate` refuses the same files with one line. Missing and garbage files:
  test_tracker_node.py.
- Damaged bags (truncated, empty file, no messages, without the camera topics, only unknown
  message types, a corrupt chunk): `remote evaluate` gives one line naming the bag, exit code
  2, never a traceback, and writes no output; bag_player reports the corrupt chunk (its other
  cases: test_bag_player.py). One undecodable image inside a good bag is skipped with a warning,
  as the node skips it.
- `remote convert` killed by SIGINT or SIGKILL from another process in the middle of writing:
  no output that looks complete (the in-process failures, SIGTERM and a SIGKILLed BagWriter:
  test_bag_atomic.py and test_cli_convert.py).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
import rclpy
import torch
from data_fixtures import random_frames, random_poses, write_simcol
from rosbags.rosbag2 import StoragePlugin, Writer

from msg_bridge.bag import BagError, BagWriter, read_sequence
from msg_bridge.image import rgb_to_image
from msg_bridge.pose import matrix_to_pose_stamped
from msg_bridge.types import rosbags_types
from remote_core.models import build_model, get_config
from remote_core.models.checkpoint import FORMAT, load_checkpoint
from remote_core.tracker import Tracker
from remote_core.tum import read_tum
from remote_ros import bag_player, tracker_node
from remote_ros.cli import main as remote_main
from remote_ros.testing.ros_util import JAZZY, finish, start, write_bag

FRAMES = 12
PERIOD = 50_000_000


class _RunsCode:
    """Unpickling this calls os.system: what a malicious checkpoint does."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def good_checkpoint(tiny_checkpoint_file: Path) -> Path:
    return tiny_checkpoint_file


def truncated_checkpoint(tmp: Path, good: Path) -> Path:
    path = tmp / "truncated.pt"
    path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    return path


def foreign_architecture_checkpoint(tmp: Path, good: Path) -> Path:
    """The REMOTE config with the weights of a PoseNet-ResNet18 baseline."""
    path = tmp / "foreign.pt"
    data = torch.load(good, weights_only=True)
    other = build_model(get_config("posenet-resnet18", input_size=(64, 64)))
    data["state_dict"] = other.state_dict()
    torch.save(data, path)
    return path


def malicious_checkpoint(tmp: Path, good: Path) -> tuple[Path, Path]:
    """A checkpoint whose metadata runs ``touch MARKER`` when unpickled; (path, marker)."""
    path, marker = tmp / "malicious.pt", tmp / "code_ran"
    data = torch.load(good, weights_only=True)
    data["metadata"] = {"note": _RunsCode(marker)}
    torch.save(data, path)
    assert data["format"] == FORMAT
    return path, marker


def bad_checkpoints(tmp_path: Path, good_checkpoint: Path) -> tuple[dict[Path, str], Path]:
    """{checkpoint: what its one-line error says} for a truncated, a foreign-architecture and
    a malicious checkpoint, and the marker file the malicious one would create."""
    evil, marker = malicious_checkpoint(tmp_path, good_checkpoint)
    cases = {
        truncated_checkpoint(tmp_path, good_checkpoint): "truncated or not a torch checkpoint",
        foreign_architecture_checkpoint(tmp_path, good_checkpoint): "do not fit architecture",
        evil: "refused: the file asks to call or build",
    }
    return cases, marker


def check_node_refused(path: Path, expected: str, code: int, output: str) -> None:
    """tracker_node stopped on ``path`` with exit status 1 and one error line naming it."""
    assert code == 1, output
    assert "Traceback" not in output
    errors = [line for line in output.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, output
    assert errors[0].startswith(f"tracker_node: error: {path}") and expected in errors[0]


@pytest.mark.slow  # node processes; in the default set: test_..._in_process below
def test_bad_checkpoints_stop_the_node_with_one_line_and_never_run_code(
    tmp_path: Path, good_checkpoint: Path
) -> None:
    cases, marker = bad_checkpoints(tmp_path, good_checkpoint)
    processes = {
        path: start("tracker_node", "--ros-args", "-p", f"checkpoint:={path}") for path in cases
    }  # started together: each pays the start-up (imports) once, in parallel
    for path, expected in cases.items():
        check_node_refused(path, expected, *finish(processes[path], 120.0))
    assert not marker.exists(), "the malicious checkpoint ran code in the node"


def node_main_with_deadline(argv: list[str], deadline_s: float = 60.0) -> int:
    """tracker_node's main in this process. A node that starts (what a refused checkpoint must
    prevent) would spin until a signal: its context is shut down after ``deadline_s``, so that
    main returns 0 and the test fails instead of hanging."""
    timer = threading.Timer(deadline_s, rclpy.try_shutdown)
    timer.start()
    try:
        return tracker_node.main(argv)
    finally:
        timer.cancel()


def test_bad_checkpoints_stop_the_node_with_one_line_and_never_run_code_in_process(
    tmp_path: Path, good_checkpoint: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """The node's main in this process for each bad checkpoint; then `remote evaluate`
    refuses the malicious one the same way, and a plain torch.load shows its payload is live."""
    cases, marker = bad_checkpoints(tmp_path, good_checkpoint)
    for path, expected in cases.items():
        capfd.readouterr()
        code = node_main_with_deadline(["tracker_node", "--ros-args", "-p", f"checkpoint:={path}"])
        captured = capfd.readouterr()
        check_node_refused(path, expected, code, captured.out + captured.err)
    assert not marker.exists(), "the malicious checkpoint ran code in the node"
    (evil,) = [path for path in cases if path.name == "malicious.pt"]

    # remote evaluate refuses it the same way.
    bag = camera_bag(tmp_path / "bag")
    assert (
        remote_main(
            ["evaluate", str(bag), "--checkpoint", str(evil), "--out", str(tmp_path / "out")]
        )
        == 2
    )
    assert not marker.exists() and not (tmp_path / "out").exists()

    # The payload is live: a plain torch.load (weights_only=False) runs it.
    torch.load(evil, weights_only=False)
    assert marker.exists()


def camera_bag(path: Path, frames: int = FRAMES) -> Path:
    """A small valid camera bag (48x64 noise frames, identity-ish poses) as `remote convert`
    writes it."""
    rng = np.random.default_rng(0)
    with BagWriter(path) as bag:
        for i in range(frames):
            stamp = 1_000_000_000 + i * PERIOD
            bag.write_frame(stamp, rng.integers(0, 256, (48, 64, 3), np.uint8))
            pose = np.eye(4)
            pose[0, 3] = 0.001 * i
            bag.write_pose(stamp, pose)
    return path


def _storage(bag: Path) -> Path:
    (mcap,) = bag.glob("*.mcap")
    return mcap


def truncated_bag(tmp: Path) -> Path:
    bag = camera_bag(tmp / "truncated")
    data = _storage(bag).read_bytes()
    _storage(bag).write_bytes(data[: len(data) // 2])
    return bag


def zero_byte_bag(tmp: Path) -> Path:
    bag = camera_bag(tmp / "zero_bytes", frames=2)
    _storage(bag).write_bytes(b"")
    return bag


def corrupt_chunk_bag(tmp: Path) -> Path:
    bag = camera_bag(tmp / "corrupt", frames=40)
    data = bytearray(_storage(bag).read_bytes())
    for at in range(len(data) // 4, len(data) // 2, 7):
        data[at] ^= 0x5A
    _storage(bag).write_bytes(bytes(data))
    return bag


def rosbags_bag(path: Path, topics: list[tuple[str, str, bytes | None]]) -> Path:
    """A bag with one message (raw CDR, or none when None) on each (topic, type) given."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, type_name, raw in topics:
            if type_name in JAZZY.types:
                connection = writer.add_connection(topic, type_name, typestore=JAZZY)
            else:
                connection = writer.add_connection(
                    topic, type_name, msgdef="uint8 value", rihs01="RIHS01_" + "0" * 64
                )
            if raw is not None:
                writer.write(connection, 1_000_000_000, raw)
    return path


def no_messages_bag(tmp: Path) -> Path:
    topics = [
        ("/camera/image_raw", "sensor_msgs/msg/Image", None),
        ("/ground_truth/pose", "geometry_msgs/msg/PoseStamped", None),
    ]
    return rosbags_bag(tmp / "no_messages", topics)


def no_camera_topics_bag(tmp: Path) -> Path:
    raw = JAZZY.serialize_cdr(JAZZY.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
    return rosbags_bag(tmp / "no_camera", [("/chatter", "std_msgs/msg/String", bytes(raw))])


def unknown_types_bag(tmp: Path) -> Path:
    blob = b"\x00\x01\x00\x00\x07"
    return rosbags_bag(tmp / "unknown", [("/blob", "vendor_msgs/msg/Blob", blob)])


def images_without_poses_bag(tmp: Path) -> Path:
    bag = camera_bag(tmp / "source", frames=3)
    sequence = read_sequence(bag)
    with BagWriter(tmp / "no_poses") as out:
        for i in range(len(sequence)):
            out.write_frame(int(sequence.stamps_ns[i]), sequence.frame(i))
    return tmp / "no_poses"


@pytest.mark.parametrize(
    ("make_bag", "expected"),
    [
        (lambda tmp: tmp / "missing", "no such file or directory"),
        (truncated_bag, "cannot read the bag"),
        (zero_byte_bag, "seems to be empty"),
        (corrupt_chunk_bag, "damaged or truncated data"),
        (no_messages_bag, "no messages on image topic /camera/image_raw"),
        (no_camera_topics_bag, "no image topic"),
        (unknown_types_bag, "no image topic"),
        (images_without_poses_bag, "no message on /ground_truth/pose matches an image"),
    ],
    ids=[
        "missing",
        "truncated",
        "zero-bytes",
        "corrupt-chunk",
        "no-messages",
        "no-camera-topics",
        "unknown-types",
        "no-poses",
    ],
)
def test_remote_evaluate_names_a_damaged_bag_in_one_line(
    tmp_path: Path, good_checkpoint: Path, capsys: pytest.CaptureFixture[str], make_bag, expected
) -> None:
    bag = make_bag(tmp_path)
    out = tmp_path / "out"
    code = remote_main(
        [
            "evaluate",
            str(bag),
            "--checkpoint",
            str(good_checkpoint),
            "--out",
            str(out),
            "--no-bag",
            "--backend",
            "torch",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"remote evaluate: error: {bag}"), err
    assert expected in err
    assert not out.exists()


def test_reader_and_player_name_a_corrupt_chunk(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = corrupt_chunk_bag(tmp_path)
    with pytest.raises(BagError, match=r"corrupt: cannot read the bag: damaged or truncated"):
        read_sequence(bag)
    assert bag_player.main([bag_player.PROG, str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        f"bag_player: error: {bag}: cannot read the bag: damaged or truncated data"
    ), err
    assert err.rstrip().endswith("after 0 messages played"), err
    assert "Traceback" not in err


_CONVERT_PAUSED_MID_WRITE = """
import signal, sys, threading
import remote_core.data.simcol as simcol
from remote_ros.cli import main
# A suite started in the background by a non-interactive shell hands its children SIGINT
# ignored, and Python then installs no KeyboardInterrupt handler: restore the terminal's default.
signal.signal(signal.SIGINT, signal.default_int_handler)
read = simcol.read_rgb
def read_and_pause(path):
    if path.name == "FrameBuffer_0004.png":
        print("paused mid-write", flush=True)
        threading.Event().wait(120)
    return read(path)
simcol.read_rgb = read_and_pause
sys.exit(main(["convert", "--format", "simcol", {src!r}, {out!r}, "--quiet"]))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_convert_interrupted_from_outside_leaves_nothing_that_looks_complete(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """`remote convert` is stopped by a signal from another process while frames 0-3 are in
    the bag and frame 4 is being read (the reader is paused there so the moment is certain)."""
    source = write_simcol(tmp_path / "sc", "S1", random_poses(8), random_frames(8, 16, 12))
    out = tmp_path / "out"
    script = textwrap.dedent(_CONVERT_PAUSED_MID_WRITE.format(src=str(source), out=str(out)))
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ,
    )
    try:
        assert proc.stdout.readline().strip() == "paused mid-write", proc.stderr.read()
        staging = [p for p in tmp_path.iterdir() if p.name.startswith(".out.partial-")]
        assert len(staging) == 1 and any(staging[0].iterdir()), "no half-written bag to interrupt"
        proc.send_signal(sig)
        code, output = finish(proc, 60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists()
    with pytest.raises(BagError, match="no such bag"):
        read_sequence(out)
    leftovers = [p for p in tmp_path.iterdir() if p.name != "sc"]
    if sig == signal.SIGINT:
        assert code == 130 and "remote convert: interrupted" in output, output
        assert "Traceback" not in output and leftovers == []
    else:
        assert code == -signal.SIGKILL
        # Only the hidden staging folder can remain, and it is no bag (no metadata.yaml).
        assert all(p.name.startswith(".out.partial-") for p in leftovers)
        assert not any((p / "metadata.yaml").exists() for p in leftovers)


def test_remote_evaluate_skips_an_undecodable_frame_as_the_node_does(
    tmp_path: Path, good_checkpoint: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    types = rosbags_types()
    rng = np.random.default_rng(1)
    messages, readable = [], []
    for i in range(FRAMES):
        stamp = 1_000_000_000 + i * PERIOD
        rgb = rng.integers(0, 256, (48, 64, 3), np.uint8)
        image = rgb_to_image(rgb, stamp, "camera", types)
        if i == 5:  # a float depth image on the colour topic: no RGB decoding for it
            image = dataclasses.replace(image, encoding="32FC1")
        else:
            readable.append((rgb, stamp))
        pose = np.eye(4)
        pose[0, 3] = 0.001 * i
        messages.append(("/camera/image_raw", "sensor_msgs/msg/Image", stamp, image))
        messages.append(
            (
                "/ground_truth/pose",
                "geometry_msgs/msg/PoseStamped",
                stamp,
                matrix_to_pose_stamped(pose, stamp, "world", types),
            )
        )
    bag = write_bag(tmp_path / "bag", messages)
    out = tmp_path / "out"
    code = remote_main(
        [
            "evaluate",
            str(bag),
            "--checkpoint",
            str(good_checkpoint),
            "--out",
            str(out),
            "--no-bag",
            "--frame-stride",
            "2",
            "--backend",
            "torch",
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    assert "1 frame(s) could not be read and were skipped" in err, err
    assert "first: frame 5:" in err and "32FC1" in err, err
    run = json.loads((out / "run.json").read_text())
    assert [frame["index"] for frame in run["unreadable_frames"]] == [5]

    # The poses are those of the tracker fed every frame but the undecodable one.
    model, _ = load_checkpoint(good_checkpoint)
    tracker = Tracker(model, frame_stride=2, initial_pose=np.eye(4))
    expected = [answer.pose for answer in tracker.run(readable) if answer.is_estimate]
    stamps, estimate = read_tum(out / "estimate.tum")
    assert len(estimate) == len(expected) and 5 * PERIOD + 1_000_000_000 not in stamps
    np.testing.assert_allclose(estimate, np.stack(expected), atol=1e-6)
