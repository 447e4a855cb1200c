"""pose_recorder; recorded bags read back with the independent mcap reader.

The recorder runs as its own process over real DDS (slow set), and in the test process (the
default set's siblings): its `main` in the test's main thread with the talker on its own rclpy
context in a thread, or `PoseRecorder` and `BagPlayer` nodes side by side. No check waits on a
sleep: each waits for a condition, with a deadline that only a failure reaches.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from std_msgs.msg import String

from msg_bridge.bag import open_bag
from remote_ros import bag_player, pose_recorder
from remote_ros.bag_tools import stop_on_signals
from remote_ros.testing.ros_util import JAZZY, finish, ros_node, spin_until, start, write_bag

S = 1_000_000_000
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
WAIT_S = 60.0  # for a condition; never reached unless the test fails
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def pose(i: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "odom"
    msg.header.stamp.sec = i
    msg.pose.position.x = float(i)
    msg.pose.orientation.w = 1.0
    return msg


def bag_pose(x: float):
    """A rosbags PoseStamped at (x, 0, 0), identity orientation."""
    t = JAZZY.types
    return t[POSE_TYPE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="odom"
        ),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )


def read_mcap(bag: Path) -> list[tuple[str, str, int, bytes, object]]:
    """(topic, schema name, log time ns, payload, decoded message) per message, via `mcap`."""
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [
            (channel.topic, schema.name, message.log_time, message.data, decoded)
            for schema, channel, message, decoded in reader.iter_decoded_messages()
        ]


@contextmanager
def talking(work: Callable[[Node, SingleThreadedExecutor], None]) -> Iterator[None]:
    """Run ``work(node, executor)`` in a thread, on a node of its own rclpy context, while the
    block runs; the node lives until the block ends (a best-effort sample still in flight is
    lost when its publisher goes). An error of ``work`` is raised after the block."""
    errors: list[BaseException] = []
    leave = threading.Event()

    def run() -> None:
        with ros_node("talker") as (node, executor):
            try:
                work(node, executor)
            except BaseException as exc:  # re-raised in the test's thread
                errors.append(exc)
            leave.wait(WAIT_S)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        leave.set()
        thread.join(WAIT_S)
    if errors:
        raise errors[0]


def sent_poses() -> list[bytes]:
    # Published pre-serialized: publishing a message object does not zero the CDR alignment
    # padding, so those bytes would differ from serialize_message()'s from run to run.
    return [serialize_message(pose(i)) for i in range(10)]


def publish_when_recorder_is_up(node: Node, executor, sent: list[bytes]) -> None:
    """Once the recorder is on the graph, a best-effort publisher appears (the recorder must
    find it) and sends ``sent`` when matched: ten messages, as deep as the recorder's queue."""
    assert spin_until(executor, lambda: "pose_recorder" in node.get_node_names(), WAIT_S)
    publisher = node.create_publisher(PoseStamped, "/remote_tracker/pose", BEST_EFFORT)
    assert spin_until(executor, lambda: publisher.get_subscription_count() > 0, WAIT_S)
    for payload in sent:
        publisher.publish(payload)


def check_pose_bag(out: Path, sent: list[bytes], before_ns: int, after_ns: int) -> None:
    """The bag at ``out`` holds ``sent`` on /remote_tracker/pose, received in between."""
    records = read_mcap(out)
    assert [r[0] for r in records] == ["/remote_tracker/pose"] * 10
    assert {r[1] for r in records} == {"geometry_msgs/msg/PoseStamped"}
    assert [r[3] for r in records] == [data + bytes(-len(data) % 4) for data in sent]
    assert [r[4].pose.position.x for r in records] == [float(i) for i in range(10)]
    stamps = [r[2] for r in records]
    assert stamps == sorted(stamps) and before_ns <= stamps[0] and stamps[-1] <= after_ns
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 10
    (topic,) = meta["topics_with_message_count"]
    (offered,) = topic["topic_metadata"]["offered_qos_profiles"]
    assert offered["reliability"] == "best_effort" and offered["durability"] == "volatile"
    assert topic["topic_metadata"]["type_description_hash"] == JAZZY.hash_rihs01(
        "geometry_msgs/msg/PoseStamped"
    )
    assert [p.name for p in out.parent.iterdir()] == ["poses"]  # no staging left behind


@pytest.mark.slow  # a recorder process over DDS; in the default set: test_..._in_process below
@pytest.mark.e2e
def test_recorder_records_what_a_publisher_sends(tmp_path: Path) -> None:
    out = tmp_path / "runs" / "poses"
    recorder = start(
        "pose_recorder", "-o", str(out), "--topics", "/remote_tracker/pose", "--count", "10"
    )
    sent = sent_poses()
    with ros_node("talker") as (node, executor):
        before_ns = time.time_ns()
        publish_when_recorder_is_up(node, executor, sent)
        code, log = finish(recorder)
        after_ns = time.time_ns()
    assert code == 0, log
    assert "wrote" in log and "10 messages" in log
    check_pose_bag(out, sent, before_ns, after_ns)


def test_recorder_records_what_a_publisher_sends_in_process(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """The recorder's main in this process (stops at --count; --duration is the deadline)."""
    out = tmp_path / "runs" / "poses"
    sent = sent_poses()
    argv = [pose_recorder.PROG, "-o", str(out), "--topics", "/remote_tracker/pose"]
    before_ns = time.time_ns()
    with talking(lambda node, executor: publish_when_recorder_is_up(node, executor, sent)):
        code = pose_recorder.main([*argv, "--count", "10", "--duration", str(WAIT_S)])
    after_ns = time.time_ns()
    log = capfd.readouterr().err
    assert code == 0, log
    assert "wrote" in log and "10 messages" in log
    check_pose_bag(out, sent, before_ns, after_ns)


@pytest.mark.slow  # recorder processes over DDS; in the default set: the two tests below
@pytest.mark.e2e
def test_sigterm_finalises_and_sigkill_leaves_no_bag(tmp_path: Path) -> None:
    args = ["--topics", "/chatter=std_msgs/msg/String", "--qos", "reliable"]
    finalised = start("pose_recorder", "-o", str(tmp_path / "kept"), *args)
    killed = start("pose_recorder", "-o", str(tmp_path / "killed"), *args)
    with ros_node("talker") as (node, executor):
        publisher = node.create_publisher(String, "/chatter", 10)
        assert spin_until(executor, lambda: publisher.get_subscription_count() >= 2, 30)
        for i in range(5):
            publisher.publish(String(data=f"hello {i}"))
        spin_until(executor, lambda: False, 0.5)
        finalised.send_signal(signal.SIGTERM)
        killed.send_signal(signal.SIGKILL)
        code, log = finish(finalised)
        finish(killed)
    assert code == 0, log
    assert [r[4].data for r in read_mcap(tmp_path / "kept")] == [f"hello {i}" for i in range(5)]
    assert killed.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed").exists()
    (staging,) = tmp_path.glob(".killed.recording-*")
    assert not list(staging.rglob("metadata.yaml"))


def test_sigterm_and_sigint_ask_to_stop() -> None:
    """What SIGTERM does to the recorder: the stop event it spins on is set (the process
    lives on to finalise the bag), and the previous handler is back afterwards."""
    before = signal.getsignal(signal.SIGTERM)
    for sig in (signal.SIGTERM, signal.SIGINT):
        with stop_on_signals() as stop:
            os.kill(os.getpid(), sig)
            assert stop.wait(WAIT_S)
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_finished_recording_is_committed_and_an_unfinished_one_leaves_no_bag(
    tmp_path: Path,
) -> None:
    """Two recorder nodes in this process take the same five reliable messages; one bag is
    committed (what a stop does), the other never is (what SIGKILL leaves): nothing at its
    output, and no metadata.yaml in its staging directory."""
    rclpy.init()
    try:
        request = pose_recorder.TopicRequest.parse("/chatter=std_msgs/msg/String")
        bags = [pose_recorder.StagedBag(tmp_path / name) for name in ("kept", "killed")]
        recorders = [pose_recorder.PoseRecorder([request], bag, qos="reliable") for bag in bags]
        executor = SingleThreadedExecutor()
        for recorder in recorders:
            executor.add_node(recorder)
        node = rclpy.create_node("talker")
        publisher = node.create_publisher(String, "/chatter", RELIABLE)
        assert spin_until(executor, lambda: publisher.get_subscription_count() >= 2, WAIT_S)
        for i in range(5):
            publisher.publish(String(data=f"hello {i}"))
        assert spin_until(executor, lambda: all(r.recorded.total() == 5 for r in recorders), WAIT_S)
        bags[0].commit()
        executor.shutdown()
        for each in (*recorders, node):
            each.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert [r[4].data for r in read_mcap(tmp_path / "kept")] == [f"hello {i}" for i in range(5)]
    assert not (tmp_path / "killed").exists()
    (staging,) = tmp_path.glob(".killed.recording-*")
    assert list(staging.rglob("*.mcap")) and not list(staging.rglob("metadata.yaml"))
    bags[1].abandon()


def test_recorder_refuses_an_existing_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "taken").mkdir()
    argv = [pose_recorder.PROG, "-o", str(tmp_path / "taken"), "--topics", "/a"]
    assert pose_recorder.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("pose_recorder: error: ") and "exists already" in err
    assert list(tmp_path.iterdir()) == [tmp_path / "taken"]


def test_recorder_rejects_a_bad_topic_name(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        pose_recorder.main([pose_recorder.PROG, "-o", "unused", "--topics", "/a b"])
    assert exit_info.value.code == 2
    assert "'/a b'" in capsys.readouterr().err


def _bag_messages() -> list[tuple[str, str, int, object]]:
    """Six frames as the converter writes them: a tiny image and a ground-truth pose each."""
    t = JAZZY.types
    messages = []
    for i in range(6):
        header = t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=5), frame_id="camera"
        )
        width = 1 + i  # 9 to 54 bytes of pixels: payloads of every length modulo 4
        image = t["sensor_msgs/msg/Image"](
            header=header,
            height=3,
            width=width,
            encoding="rgb8",
            is_bigendian=0,
            step=3 * width,
            data=np.arange(i, i + 9 * width, dtype=np.uint8),
        )
        pose = t["geometry_msgs/msg/PoseStamped"](
            header=header,
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.1 * i, y=-0.2, z=1e-3),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.6, w=0.8),
            ),
        )
        stamp_ns = 100 * S + i * S // 10
        messages.append(("/camera/image_raw", "sensor_msgs/msg/Image", stamp_ns, image))
        messages.append(("/ground_truth/pose", POSE_TYPE, stamp_ns + 1, pose))
    return messages


ROUND_TRIP_TOPICS = ["/camera/image_raw", "/ground_truth/pose"]


def round_trip_bag(bag: Path) -> Path:
    """_bag_messages() and one message of a type no installed package defines."""
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, type_name, stamp_ns, msg in _bag_messages():
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, type_name, typestore=JAZZY)
            writer.write(connections[topic], stamp_ns, JAZZY.serialize_cdr(msg, type_name))
        custom = writer.add_connection(
            "/vendor/blob", "vendor_msgs/msg/Blob", msgdef="uint8 v", rihs01="RIHS01_" + "0" * 64
        )
        writer.write(custom, 100 * S, b"\x00\x01\x00\x00\x07")
    return bag


def check_round_trip(bag: Path, out: Path, padded: bool = True) -> None:
    """The recorded bag ``out`` holds the payload bytes of ``bag``'s two topics, in order;
    ``padded``: zero-padded to a multiple of 4 bytes, as Fast DDS hands them over between
    participants (within one, as between two nodes of one context, they come unpadded)."""
    records = read_mcap(out)
    with Reader(bag) as reader:
        sent = {
            t: [(c.msgtype, bytes(d)) for c, _, d in reader.messages() if c.topic == t]
            for t in ROUND_TRIP_TOPICS
        }
    assert {len(data) % 4 for _, data in sent["/camera/image_raw"]} == {0, 1, 2, 3}
    for topic in ROUND_TRIP_TOPICS:
        expected = [
            (msgtype, data + bytes(-len(data) % 4 if padded else 0))
            for msgtype, data in sent[topic]
        ]
        assert [(r[1], r[3]) for r in records if r[0] == topic] == expected
    images = [r[4] for r in records if r[0] == "/camera/image_raw"]
    assert [bytes(m.data) for m in images] == [bytes(range(i, i + 9 * (1 + i))) for i in range(6)]


@pytest.mark.slow  # player and recorder processes over DDS; in the default set: the sibling below
@pytest.mark.e2e
def test_player_to_recorder_round_trip_keeps_payload_bytes(tmp_path: Path) -> None:
    bag = round_trip_bag(tmp_path / "in")
    recorder = start(
        "pose_recorder", "-o", str(tmp_path / "out"), "--topics", *ROUND_TRIP_TOPICS,
        "--count", "12",
    )  # fmt: skip
    player = start(
        "bag_player", str(bag), "--acked", "--wait-for-subscribers", "1", "--wait-timeout", "60"
    )
    player_code, player_log = finish(player, timeout_s=90)
    recorder_code, recorder_log = finish(recorder, timeout_s=30)
    assert player_code == 0, player_log
    assert "skipping /vendor/blob (1 messages): vendor_msgs/msg/Blob" in player_log
    assert recorder_code == 0, recorder_log
    check_round_trip(bag, tmp_path / "out")


def test_player_to_recorder_round_trip_keeps_payload_bytes_in_process(tmp_path: Path) -> None:
    """`BagPlayer` (--acked, in a thread) and `PoseRecorder` (spun here) in this process."""
    bag = round_trip_bag(tmp_path / "in")
    out = tmp_path / "out"
    rclpy.init()
    try:
        requests = [pose_recorder.TopicRequest.parse(t) for t in ROUND_TRIP_TOPICS]
        staged = pose_recorder.StagedBag(out)
        recorder = pose_recorder.PoseRecorder(requests, staged, count=12)
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        stop = threading.Event()
        with closing(open_bag(bag)) as reader:
            topics, warnings = bag_player.select_topics(reader)
            options = bag_player.PlayOptions(acked=True, wait_for_subscribers=1)
            player = bag_player.BagPlayer(topics, options)
            sent: dict = {}

            def play() -> None:
                player.wait_for_subscribers(stop)
                sent.update(player.play(reader, stop))

            thread = threading.Thread(target=play, daemon=True)
            thread.start()
            recorded = spin_until(executor, lambda: recorder.done, WAIT_S)
            stop.set()
            thread.join()
        assert recorded, dict(recorder.recorded)
        staged.commit()
        assert sent == {topic: 6 for topic in ROUND_TRIP_TOPICS}
        blob = "skipping /vendor/blob (1 messages): vendor_msgs/msg/Blob"
        assert [w for w in warnings if w.startswith(blob)] == warnings, warnings
        assert len(warnings) == 1
        executor.shutdown()
        player.destroy_node()
        recorder.destroy_node()
    finally:
        rclpy.try_shutdown()
    check_round_trip(bag, out, padded=False)


@pytest.mark.slow
@pytest.mark.e2e
def test_recorder_carries_on_when_the_player_is_killed_and_restarted(tmp_path: Path) -> None:
    bag = write_bag(
        tmp_path / "in",
        [("/a", POSE_TYPE, 100 * S + i * S // 20, bag_pose(float(i))) for i in range(40)],
    )
    recorder = start(
        "pose_recorder",
        "-o",
        str(tmp_path / "out"),
        "--topics",
        f"/a={POSE_TYPE}",
        "--qos",
        "reliable",
    )
    seen: list[float] = []
    with ros_node("watcher") as (node, executor):
        node.create_subscription(PoseStamped, "/a", lambda m: seen.append(m.pose.position.x), 100)
        wait = ["--wait-for-subscribers", "2", "--wait-timeout", "60"]
        first = start("bag_player", str(bag), *wait)
        assert spin_until(executor, lambda: len(seen) >= 10, 60), seen
        first.send_signal(signal.SIGKILL)
        finish(first)
        killed_after = len(seen)
        second = start("bag_player", str(bag), *wait)
        assert spin_until(executor, lambda: len(seen) >= killed_after + 40, 60)
        code, log = finish(second)
        assert code == 0, log
    recorder.send_signal(signal.SIGINT)
    recorder_code, recorder_log = finish(recorder)
    assert recorder_code == 0, recorder_log
    xs = [r[4].pose.position.x for r in read_mcap(tmp_path / "out")]
    # What the first player delivered before SIGKILL, in order and without a gap, then the whole
    # bag again. The first part is the recorder's own count: a message in flight when the
    # player died may have reached the watcher and not the recorder, or the other way round.
    first_part = len(xs) - 40
    assert first_part >= 1 and xs[:first_part] == [float(i) for i in range(first_part)]
    assert xs[first_part:] == [float(i) for i in range(40)]
    assert seen[: min(killed_after, first_part)] == xs[: min(killed_after, first_part)]
