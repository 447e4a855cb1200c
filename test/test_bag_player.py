"""bag_player over real DDS: a player process, subscribers in the test process."""

from __future__ import annotations

import signal
import threading
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as T
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosgraph_msgs.msg import Clock
from scipy.stats import theilslopes
from std_msgs.msg import String

from msg_bridge.bag import BagError, open_bag
from msg_bridge.bag.qos import playback_qos
from remote_ros import bag_player
from remote_ros.testing.ros_util import JAZZY, finish, ros_node, spin_until, start, write_bag

POSE = "geometry_msgs/msg/PoseStamped"
UNKNOWN_TYPE = "remote_missing_msgs/msg/Blob"
S = 1_000_000_000
BAG_START_NS = 1_700_000_000 * S
BE = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1)


def pose_msg(i: int):
    """A rosbags PoseStamped whose x position and header stamp (s) are ``i``."""
    t = JAZZY.types
    return t[POSE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="odom"
        ),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )


def string_msg(text: str):
    return JAZZY.types["std_msgs/msg/String"](data=text)


def offer(reliability: QosReliability, durability: QosDurability) -> Qos:
    """A publisher offer as `ros2 bag record` stores it (history unknown, durations infinite)."""
    inf = T(9223372036, 854775807)
    return Qos(
        QosHistory.UNKNOWN,
        0,
        reliability,
        durability,
        inf,
        inf,
        QosLiveliness.AUTOMATIC,
        inf,
        False,
    )


def bag_bytes(path: Path, topic: str) -> list[bytes]:
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [bytes(data) for _, _, data in reader.messages(conns)]


def x_of(raw: bytes) -> float:
    return deserialize_message(raw, PoseStamped).pose.position.x


@pytest.mark.slow  # wall-clock timing; the schedule's logic: the fake-clock tests below
def test_player_honours_rate_start_offset_topics_and_qos_override(tmp_path: Path) -> None:
    # /a: 20 poses 100 ms apart (recorded reliable); /b: strings at the same times.
    messages = []
    for i in range(20):
        messages.append(("/a", POSE, BAG_START_NS + i * S // 10, pose_msg(i)))
        messages.append(("/b", "std_msgs/msg/String", BAG_START_NS + i * S // 10, string_msg("b")))
    bag = write_bag(
        tmp_path / "bag",
        messages,
        offers={"/a": [offer(QosReliability.RELIABLE, QosDurability.VOLATILE)]},
    )
    arrivals: list[tuple[float, bytes]] = []  # (publication time in s, payload)
    others: list[bytes] = []
    with ros_node("listener") as (node, executor):
        node.create_subscription(
            PoseStamped,
            "/a",
            lambda raw, info: arrivals.append((info["source_timestamp"] / S, raw)),
            BE,
            raw=True,
        )
        node.create_subscription(String, "/b", others.append, BE, raw=True)
        player = start(
            "bag_player",
            str(bag),
            "--rate",
            "2",
            "--start-offset",
            "0.5",
            "--topics",
            "/a",
            "--qos",
            "best_effort",
            "--wait-for-subscribers",
            "1",
            "--wait-timeout",
            "30",
        )
        assert spin_until(executor, lambda: node.get_publishers_info_by_topic("/a"), 30)
        offered = node.get_publishers_info_by_topic("/a")[0].qos_profile
        spin_until(executor, lambda: player.poll() is not None, 30)
        code, log = finish(player)
        spin_until(executor, lambda: len(arrivals) >= 15, 5)
        spin_until(executor, lambda: False, 0.2)
    assert code == 0, log
    assert offered.reliability == ReliabilityPolicy.BEST_EFFORT
    assert others == []
    expected = bag_bytes(bag, "/a")[5:]  # recorded 0.5 s and later
    assert [raw for _, raw in arrivals] == expected
    bag_s = np.array([x_of(raw) / 10 for _, raw in arrivals])
    wall_s = np.array([t for t, _ in arrivals])
    # Robust line fit (a busy machine may delay a callback or two).
    slope = theilslopes(wall_s, bag_s).slope
    assert slope == pytest.approx(0.5, abs=0.1)  # --rate 2: half the recorded spacing
    residuals = wall_s - slope * bag_s
    assert np.median(np.abs(residuals - np.median(residuals))) < 0.05


class _FakeClock:
    """Monotonic time that moves only when the player waits (``stop.wait``) or a publish
    takes time: the player's schedule, free of the machine's load."""

    def __init__(self) -> None:
        self.now_ns = 7 * S

    def monotonic_ns(self) -> int:
        return self.now_ns

    def monotonic(self) -> float:
        return self.now_ns / S

    # The stop event's side.
    def is_set(self) -> bool:
        return False

    def wait(self, seconds: float | None = None) -> bool:
        self.now_ns += round((seconds or 0.0) * S)
        return False


class _TimedPublisher:
    """A publisher's stand-in that records the clock at each publish; publish number
    ``stall_at`` takes ``stall_ns`` (a busy machine)."""

    def __init__(self, real, clock: _FakeClock, stall_at: int, stall_ns: int) -> None:
        self._real, self._clock = real, clock
        self._stall_at, self._stall_ns = stall_at, stall_ns
        self.times_ns: list[int] = []
        self.payloads: list[bytes] = []

    def publish(self, data: bytes) -> None:
        self.times_ns.append(self._clock.now_ns)
        self.payloads.append(data)
        if len(self.times_ns) == self._stall_at + 1:
            self._clock.now_ns += self._stall_ns

    def __getattr__(self, name: str):
        return getattr(self._real, name)


def _play_at_rate_2_from_half_a_second(
    bag: Path, clock: _FakeClock, stall_at: int = -1, stall_ns: int = 0
) -> tuple[dict, _TimedPublisher, int]:
    """Play /a of ``bag`` with --rate 2 --start-offset 0.5 on ``clock`` (the module's time
    already replaced by it): (messages sent per topic, the timed publisher, the start time)."""
    import rclpy

    rclpy.init()
    try:
        with closing(open_bag(bag)) as reader:
            topics, _ = bag_player.select_topics(reader, ["/a"])
            options = bag_player.PlayOptions(rate=2.0, start_offset_s=0.5, qos="reliable")
            player = bag_player.BagPlayer(topics, options)
            timed = _TimedPublisher(player._topic_publishers["/a"], clock, stall_at, stall_ns)
            player._topic_publishers["/a"] = timed
            began_ns = clock.now_ns
            sent = player.play(reader, clock)
            player.destroy_node()
    finally:
        rclpy.try_shutdown()
    return sent, timed, began_ns


def test_the_player_publishes_at_recorded_time_over_rate_and_a_stall_does_not_shift_the_rest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The schedule behind the DDS test's slope and jitter (slow), on a fake clock: with
    --rate 2 --start-offset 0.5 each message is due (stamp - start) / 2 after the start; a
    publish that stalls 0.3 s makes the messages due meanwhile go at once, and the later ones
    keep their times (the schedule is absolute, so delays never accumulate)."""
    stall_at, stall_ns = 4, 3 * S // 10
    bag = write_bag(tmp_path / "bag", [("/a", POSE, BAG_START_NS + i * S // 10, pose_msg(i))
                                       for i in range(20)])  # fmt: skip
    clock = _FakeClock()
    monkeypatch.setattr(bag_player, "time", clock)
    sent, timed, began_ns = _play_at_rate_2_from_half_a_second(bag, clock, stall_at, stall_ns)
    assert sent == {"/a": 15}
    assert timed.payloads == bag_bytes(bag, "/a")[5:]  # recorded 0.5 s and later
    due_ns = [began_ns + (i * S // 10 - S // 2) // 2 for i in range(5, 20)]
    expected, free_ns = [], 0
    for index, due in enumerate(due_ns):
        expected.append(max(due, free_ns))
        free_ns = expected[-1] + (stall_ns if index == stall_at else 0)
    assert np.abs(np.array(timed.times_ns) - expected).max() <= 1000, (timed.times_ns, expected)
    assert expected[stall_at + 1] > due_ns[stall_at + 1]  # the stall did delay some
    assert expected[-1] == due_ns[-1]  # and the schedule caught up


def test_the_schedule_starts_when_the_reader_hands_over_the_first_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A reader that takes 0.3 s to open its first chunk (a busy machine, a cold cache) delays
    the whole schedule: the first message goes at once and the rest keep the recorded spacing
    over the rate, instead of the first ones bursting out to catch up (the DDS test's slope
    fell to 0.36 that way under load)."""
    slow_open_ns = 3 * S // 10
    bag = write_bag(tmp_path / "bag", [("/a", POSE, BAG_START_NS + i * S // 10, pose_msg(i))
                                       for i in range(20)])  # fmt: skip
    clock = _FakeClock()
    monkeypatch.setattr(bag_player, "time", clock)
    real_read = bag_player.read_messages

    def slow_first_chunk(*args, **kwargs):
        clock.now_ns += slow_open_ns
        yield from real_read(*args, **kwargs)

    monkeypatch.setattr(bag_player, "read_messages", slow_first_chunk)
    sent, timed, began_ns = _play_at_rate_2_from_half_a_second(bag, clock)
    assert sent == {"/a": 15}
    expected = [began_ns + slow_open_ns + (i * S // 10 - S // 2) // 2 for i in range(5, 20)]
    assert np.abs(np.array(timed.times_ns) - expected).max() <= 1000, (timed.times_ns, expected)


def test_acked_mode_never_waits_for_the_clock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--acked plays a 29 s bag without waiting for any message's recorded time: on the fake
    clock all 30 messages go out with no time passing (what makes it faster than recorded)."""
    import rclpy

    bag = write_bag(tmp_path / "bag", [("/a", POSE, BAG_START_NS + i * S, pose_msg(i))
                                       for i in range(30)])  # fmt: skip
    clock = _FakeClock()
    monkeypatch.setattr(bag_player, "time", clock)
    rclpy.init()
    try:
        with closing(open_bag(bag)) as reader:
            topics, _ = bag_player.select_topics(reader)
            player = bag_player.BagPlayer(topics, bag_player.PlayOptions(acked=True))
            timed = _TimedPublisher(player._topic_publishers["/a"], clock, -1, 0)
            player._topic_publishers["/a"] = timed
            began_ns = clock.now_ns
            sent = player.play(reader, clock)
            player.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert sent == {"/a": 30} and timed.payloads == bag_bytes(bag, "/a")
    assert set(timed.times_ns) == {began_ns}


def _looped_bag(path: Path) -> Path:
    """Five poses 50 ms apart on /a, recorded from a reliable, transient-local publisher."""
    return write_bag(
        path,
        [("/a", POSE, BAG_START_NS + i * S // 20, pose_msg(i)) for i in range(5)],
        offers={"/a": [offer(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)]},
    )


def _check_looped(publisher, xs: list[float], clock_ns: list[int]) -> None:
    """The offer on /a is the recorded one, the passes repeat the bag, /clock jumps back."""
    assert publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert publisher.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert xs[:13] == [0.0, 1.0, 2.0, 3.0, 4.0] * 2 + [0.0, 1.0, 2.0]
    clock = np.array(clock_ns) - BAG_START_NS
    assert len(clock) > 10
    assert clock.min() >= 0 and clock.max() <= S // 5  # never past the last message
    assert (np.diff(clock) < 0).sum() >= 2  # time jumps back at each new pass


@pytest.mark.slow  # a player process over DDS; in the default set: test_..._in_process below
@pytest.mark.e2e
def test_player_loops_publishes_clock_offers_recorded_qos_and_stops_on_sigint(
    tmp_path: Path,
) -> None:
    bag = _looped_bag(tmp_path / "bag")
    xs: list[float] = []
    clock_ns: list[int] = []
    with ros_node("listener") as (node, executor):
        node.create_subscription(PoseStamped, "/a", lambda m: xs.append(m.pose.position.x), 100)
        node.create_subscription(
            Clock, "/clock", lambda m: clock_ns.append(m.clock.sec * S + m.clock.nanosec), BE
        )
        player = start(
            "bag_player",
            str(bag),
            "--loop",
            "--clock",
            "100",
            "--wait-for-subscribers",
            "1",
            "--wait-topics",
            "/a",
            "--ros-args",
            "-r",
            "__node:=looper",
        )
        assert spin_until(executor, lambda: len(xs) >= 13, 30), xs
        publisher = node.get_publishers_info_by_topic("/a")[0]
        player.send_signal(signal.SIGINT)
        code, log = finish(player)
    assert code == 0, log
    assert "sent" in log
    assert publisher.node_name == "looper"
    _check_looped(publisher, xs, clock_ns)


def test_player_loops_publishes_clock_offers_recorded_qos_and_stops_in_process(
    tmp_path: Path,
) -> None:
    """The same bag and options, `BagPlayer` playing in a thread of this process until its
    stop event is set (what SIGINT sets in the executable), a listener spun here."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    bag = _looped_bag(tmp_path / "bag")
    xs: list[float] = []
    clock_ns: list[int] = []
    options = bag_player.PlayOptions(
        loop=True, clock_hz=100.0, wait_for_subscribers=1, wait_topics=("/a",)
    )
    rclpy.init()
    try:
        node = rclpy.create_node("listener")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.create_subscription(PoseStamped, "/a", lambda m: xs.append(m.pose.position.x), 100)
        node.create_subscription(
            Clock, "/clock", lambda m: clock_ns.append(m.clock.sec * S + m.clock.nanosec), BE
        )
        stop = threading.Event()
        with closing(open_bag(bag)) as reader:
            topics, _ = bag_player.select_topics(reader)
            player = bag_player.BagPlayer(topics, options)
            sent: dict = {}

            def play() -> None:
                player.wait_for_subscribers(stop)
                sent.update(player.play(reader, stop))

            thread = threading.Thread(target=play, daemon=True)
            thread.start()
            looped = spin_until(executor, lambda: len(xs) >= 13, 30)
            (publisher,) = node.get_publishers_info_by_topic("/a")
            stop.set()
            thread.join(30)
        assert looped, xs
        assert not thread.is_alive() and sent["/a"] >= 13
        player.destroy_node()
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert publisher.node_name == "bag_player"
    _check_looped(publisher, xs, clock_ns)


@pytest.mark.slow  # wall-clock timing; the logic: test_acked_mode_never_waits_for_the_clock
def test_acked_mode_plays_faster_than_recorded_and_loses_nothing(tmp_path: Path) -> None:
    stamps = [BAG_START_NS + i * S for i in range(30)]  # 29 s recorded
    bag = write_bag(tmp_path / "bag", [("/a", POSE, t, pose_msg(i)) for i, t in enumerate(stamps)])
    received: list[bytes] = []
    clock_ns: list[int] = []
    with ros_node("listener") as (node, executor):
        node.create_subscription(PoseStamped, "/a", received.append, KEEP_ALL, raw=True)
        node.create_subscription(
            Clock, "/clock", lambda m: clock_ns.append(m.clock.sec * S + m.clock.nanosec), KEEP_ALL
        )
        began = time.monotonic()
        player = start(
            "bag_player",
            str(bag),
            "--acked",
            "--clock",
            "--wait-for-subscribers",
            "1",
            "--wait-timeout",
            "30",
        )
        code, log = finish(player)
        took = time.monotonic() - began
        spin_until(executor, lambda: len(received) >= 30 and len(clock_ns) >= 30, 5)
    assert code == 0, log
    assert received == bag_bytes(bag, "/a")
    assert clock_ns == stamps  # in acked mode /clock steps to each message's stamp
    assert took < 25, f"acked playback of a 29 s bag took {took:.1f} s"


def _truncated(tmp_path: Path) -> Path:
    bag = write_bag(tmp_path / "cut", [("/a", POSE, BAG_START_NS, pose_msg(0))])
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:-40])
    return bag


@pytest.mark.slow  # a player process; in the default set: test_..._in_process below
def test_truncated_bag_is_one_line_error_not_traceback(tmp_path: Path) -> None:
    code, log = finish(start("bag_player", str(_truncated(tmp_path))), timeout_s=60)
    assert code == 2, log
    assert "Traceback" not in log
    assert log.strip().startswith("bag_player: error:") and "cannot read the bag" in log
    assert len(log.strip().splitlines()) == 1


def test_truncated_bag_is_one_line_error_not_traceback_in_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The player's main in this process: exit status 2 and one line, no exception."""
    assert bag_player.main([bag_player.PROG, str(_truncated(tmp_path))]) == 2
    log = capsys.readouterr().err
    assert log.strip().startswith("bag_player: error:") and "cannot read the bag" in log
    assert len(log.strip().splitlines()) == 1


def _corrupt_summary(tmp_path: Path) -> Path:
    bag = write_bag(tmp_path / "garbled", [("/a", POSE, BAG_START_NS, pose_msg(0))])
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    at = data.rindex(POSE.encode())  # the schema record in the summary section
    data[at] = 0xFF  # no longer UTF-8
    mcap.write_bytes(bytes(data))
    return bag


def _missing_file(tmp_path: Path) -> Path:
    bag = write_bag(tmp_path / "gone", [("/a", POSE, BAG_START_NS, pose_msg(0))])
    next(bag.glob("*.mcap")).unlink()
    return bag


def _no_metadata(tmp_path: Path) -> Path:
    bag = write_bag(tmp_path / "killed", [("/a", POSE, BAG_START_NS, pose_msg(0))])
    (bag / "metadata.yaml").unlink()
    return bag


def _empty(tmp_path: Path) -> Path:
    with Writer(tmp_path / "empty", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/a", POSE, typestore=JAZZY)
    return tmp_path / "empty"


def _unknown_type_only(tmp_path: Path) -> Path:
    with Writer(tmp_path / "custom", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(
            "/custom", UNKNOWN_TYPE, msgdef="uint8 value", rihs01="RIHS01_" + "0" * 64
        )
        writer.write(conn, BAG_START_NS, b"\x00\x01\x00\x00\x07")
    return tmp_path / "custom"


@pytest.mark.parametrize(
    ("make_bag", "extra", "expected"),
    [
        (lambda p: p / "nothing_here", [], "no such bag"),
        (_no_metadata, [], "no metadata.yaml"),
        (_missing_file, [], "database files are missing"),
        (_truncated, [], "cannot read the bag"),
        (_corrupt_summary, [], "cannot read the bag: corrupt file (UnicodeDecodeError"),
        (_empty, [], "holds no messages"),
        (_unknown_type_only, [], "nothing to play: skipping /custom"),
        (
            lambda p: write_bag(p / "b", [("/a", POSE, BAG_START_NS, pose_msg(0))]),
            ["--topics", "/a", "/camera/image_raw"],
            "no topic /camera/image_raw in the bag; it has /a",
        ),
        (
            lambda p: write_bag(
                p / "b", [("/a", POSE, BAG_START_NS + i * S, pose_msg(i)) for i in range(3)]
            ),
            ["--start-offset", "5"],
            "past the bag's end (2 s)",
        ),
    ],
    ids=[
        "missing",
        "no-metadata",
        "missing-file",
        "truncated",
        "corrupt",
        "empty",
        "unknown-type",
        "missing-topic",
        "offset-past-end",
    ],
)
def test_bad_bags_give_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make_bag, extra: list[str], expected: str
) -> None:
    bag = make_bag(tmp_path)
    assert bag_player.main([bag_player.PROG, str(bag), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bag_player: error: ") and str(bag) in err
    assert expected in err


def test_unknown_type_error_says_which_package_is_missing(tmp_path: Path) -> None:
    with Reader(_unknown_type_only(tmp_path)) as reader, pytest.raises(BagError) as info:
        bag_player.select_topics(reader)
    assert "message package 'remote_missing_msgs' is not installed" in str(info.value)


def test_reads_the_layout_ros2_bag_record_writes(tmp_path: Path) -> None:
    # ros2 bag record (Jazzy) names the storage file <bag>_0.mcap and says ros_distro: jazzy.
    bag = write_bag(
        tmp_path / "rosbag2_2026_01_01-00_00_00",
        [("/a", POSE, BAG_START_NS + i * S, pose_msg(i)) for i in range(3)],
        offers={"/a": [offer(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)] * 2},
    )
    (storage,) = bag.glob("*.mcap")
    storage.rename(bag / f"{bag.name}_0.mcap")
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = [f"{bag.name}_0.mcap"]
    info["files"][0]["path"] = f"{bag.name}_0.mcap"
    info["ros_distro"] = "jazzy"
    meta_path.write_text(yaml.safe_dump(meta))
    with closing(open_bag(bag)) as reader:
        (topic,), warnings = bag_player.select_topics(reader)
    assert warnings == []
    assert (topic.name, topic.type_name, topic.message_count) == ("/a", POSE, 3)
    assert playback_qos(topic.offers).durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_executables_resolve_through_the_ament_index() -> None:
    for name, usage in [
        ("bag_player", "usage: bag_player"),
        ("pose_recorder", "usage: pose_recorder"),
    ]:
        code, log = finish(start(name, "--help"), timeout_s=60)  # lib/remote_ros/NAME via the index
        assert code == 0 and usage in log, log
