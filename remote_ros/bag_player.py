"""bag_player: publish a rosbag2 bag's topics over DDS with their recorded timing.

    bag_player BAG [--rate R] [--start-offset S] [--loop] [--topics T ...] [--acked]
               [--wait-for-subscribers N [--wait-topics T ...] [--wait-timeout S]]
               [--clock [HZ]] [--qos NAME] [--delay S] [--ros-args ...]

The bag (a rosbag2 directory with metadata.yaml and MCAP or SQLite storage, as ``ros2 bag
record`` writes it, or a single .mcap file) is read with rosbags; each message goes out as the
CDR bytes stored in the bag, through a publisher of the type the bag names (no deserialisation;
Fast DDS may pad a payload with zeros to a multiple of 4 bytes on the way). Timing uses the
bag's receive time stamps: a message recorded ``t`` seconds after the start (plus
``--start-offset``) is published ``t / rate`` seconds after playback starts. With ``--acked``
the recorded timing is ignored: each message is published once every matched RELIABLE
subscription has acknowledged the previous one (docs/bag_tools.md says what that does and does
not guarantee). The player exits when the bag is done, unless ``--loop``;
SIGINT or SIGTERM stop it cleanly.

TF: /tf plays like any topic; /tf_static (tf2_msgs/msg/TFMessage) is offered reliable and
transient local, keeping every static message of the bag (at most `MAX_STATIC_TF_KEPT`), as
tf2_ros's static broadcaster latches, so a listener that starts later still gets the static
transforms; with ``--start-offset`` the static messages recorded before the offset go out at
the start of each pass. tf2_msgs must be importable (``make setup`` generates it).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rclpy.validate_full_topic_name import validate_full_topic_name
from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock

from msg_bridge.bag.errors import BagError
from msg_bridge.bag.opener import open_bag, read_messages
from msg_bridge.bag.qos import NAMED_QOS, describe_qos, named_qos, playback_qos
from remote_ros.bag_tools import (
    UnknownMessageTypeError,
    message_class,
    non_negative,
    non_negative_int,
    positive,
    stop_on_signals,
)

PROG = "bag_player"
TF_MESSAGE_TYPE = "tf2_msgs/msg/TFMessage"
MAX_STATIC_TF_KEPT = 1000
"""Most /tf_static messages a late subscriber gets from the player (transient-local history)."""
_NS_PER_S = 1_000_000_000
_POLL_S = 0.05
_BEST_EFFORT_LINGER_S = 0.5


class WaitTimeoutError(TimeoutError):
    """Subscribers the player was told to wait for did not match in time."""


@dataclass(frozen=True)
class PlayOptions:
    """How to play: times in seconds (wall clock), ``rate`` a factor on the recorded timing."""

    rate: float = 1.0
    start_offset_s: float = 0.0
    loop: bool = False
    acked: bool = False
    ack_timeout_s: float = 5.0
    wait_for_subscribers: int = 0
    wait_topics: tuple[str, ...] = ()
    wait_timeout_s: float | None = None
    clock_hz: float = 0.0
    qos: str | None = None
    delay_s: float = 0.0


@dataclass(frozen=True)
class PlayedTopic:
    """A topic of the bag that will be published, with its recorded publishers' QoS offers."""

    name: str
    type_name: str
    msg_class: type
    connections: tuple[Connection, ...]
    offers: tuple[Qos, ...]
    message_count: int

    @property
    def is_static_tf(self) -> bool:
        """A /tf_static topic (any namespace): latched transforms."""
        return self.type_name == TF_MESSAGE_TYPE and self.name.rsplit("/", 1)[-1] == "tf_static"


def static_tf_qos(message_count: int) -> QoSProfile:
    """Reliable, transient local, keeping the bag's ``message_count`` static messages."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, min(message_count, MAX_STATIC_TF_KEPT)),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def select_topics(
    reader: Reader, wanted: Sequence[str] = ()
) -> tuple[list[PlayedTopic], list[str]]:
    """The topics to play (all, or ``wanted``) and warnings for the ones that are skipped.

    A wanted topic that is not in the bag, a bag without messages, or nothing playable left
    raise :class:`BagError`; a topic whose message type is not installed is skipped.
    """
    bag = reader.path
    topics = reader.topics
    if missing := [name for name in wanted if name not in topics]:
        raise BagError(
            f"{bag}: no topic {', '.join(missing)} in the bag; it has {', '.join(sorted(topics))}"
        )
    if reader.message_count == 0:
        raise BagError(f"{bag}: the bag holds no messages")
    played, warnings = [], []
    for name in wanted or sorted(topics):
        info = topics[name]
        try:
            validate_full_topic_name(name)
        except InvalidTopicNameException:
            warnings.append(f"skipping {name!r}: not a valid ROS 2 topic name")
            continue
        if info.msgtype is None:
            types = sorted({c.msgtype for c in info.connections})
            warnings.append(f"skipping {name}: recorded with several types ({', '.join(types)})")
            continue
        try:
            cls = message_class(info.msgtype)
        except UnknownMessageTypeError as exc:
            warnings.append(f"skipping {name} ({info.msgcount} messages): {exc}")
            continue
        offers = tuple(
            qos
            for conn in info.connections
            if isinstance(conn.ext, ConnectionExtRosbag2)
            for qos in conn.ext.offered_qos_profiles
        )
        played.append(
            PlayedTopic(name, info.msgtype, cls, tuple(info.connections), offers, info.msgcount)
        )
    if not played:
        raise BagError(f"{bag}: nothing to play: " + "; ".join(warnings))
    if sum(t.message_count for t in played) == 0:
        raise BagError(f"{bag}: the selected topics hold no messages")
    return played, warnings


class BagPlayer(Node):
    """A node with one publisher per played topic (and optionally /clock) that plays a bag."""

    def __init__(self, topics: Sequence[PlayedTopic], options: PlayOptions) -> None:
        super().__init__("bag_player")
        self._options = options
        self._topic_of: dict[int, str] = {}
        self._topic_publishers: dict[str, Publisher] = {}
        self._static_connections: set[int] = set()
        for topic in topics:
            if options.qos:
                qos = named_qos(options.qos)
            elif topic.is_static_tf:
                qos = static_tf_qos(topic.message_count)
                self._static_connections.update(conn.id for conn in topic.connections)
            else:
                qos = playback_qos(topic.offers)
            if options.acked:
                # Fast DDS acknowledges on heartbeats, every 3 s by default; a writer whose
                # history is full (depth 1 after each message) piggybacks one on the data.
                qos.reliability = ReliabilityPolicy.RELIABLE
                qos.history, qos.depth = HistoryPolicy.KEEP_LAST, 1
            publisher = self.create_publisher(topic.msg_class, topic.name, qos)
            self._topic_publishers[topic.name] = publisher
            self._topic_of.update({conn.id: topic.name for conn in topic.connections})
            self.get_logger().info(
                f"{topic.name} [{topic.type_name}]: {topic.message_count} messages, "
                f"offering {describe_qos(qos)}"
            )
        self._clock_publisher = (
            self.create_publisher(Clock, "/clock", QoSProfile(depth=1))
            if options.clock_hz > 0
            else None
        )
        self._next_clock_ns = 0

    def wait_for_subscribers(self, stop: threading.Event) -> None:
        """Block until every wait topic has enough matched subscriptions (or ``stop``)."""
        needed = self._options.wait_for_subscribers
        topics = self._options.wait_topics or tuple(self._topic_publishers)
        timeout = self._options.wait_timeout_s
        deadline = None if timeout is None else time.monotonic() + timeout
        while not stop.is_set():
            counts = {t: self._topic_publishers[t].get_subscription_count() for t in topics}
            if short := {t: n for t, n in counts.items() if n < needed}:
                if deadline is not None and time.monotonic() > deadline:
                    listed = ", ".join(f"{t} ({n})" for t, n in short.items())
                    raise WaitTimeoutError(
                        f"fewer than {needed} subscribers after {timeout:g} s on {listed}"
                    )
                stop.wait(_POLL_S)
                continue
            self.get_logger().info(f"{needed} subscriber(s) matched on {', '.join(topics)}")
            return

    def play(self, reader: Reader, stop: threading.Event) -> Counter[str]:
        """Play the bag (once, or until ``stop`` with loop); returns messages sent per topic."""
        sent: Counter[str] = Counter()
        start_ns = reader.start_time + round(self._options.start_offset_s * _NS_PER_S)
        connections = [c for c in reader.connections if c.id in self._topic_of]
        passes = 0
        began = time.monotonic()
        while not stop.is_set():
            finished = self._play_pass(reader, connections, start_ns, stop, sent)
            passes += finished
            if not (finished and self._options.loop):
                break
        self._flush(stop)
        self.get_logger().info(
            f"sent {sum(sent.values())} messages in {time.monotonic() - began:.2f} s "
            f"({passes} complete pass(es)): "
            + ", ".join(f"{topic} {count}" for topic, count in sorted(sent.items()))
        )
        return sent

    def _play_pass(
        self,
        reader: Reader,
        connections: list[Connection],
        start_ns: int,
        stop: threading.Event,
        sent: Counter[str],
    ) -> bool:
        """One pass over the bag from ``start_ns``; False when ``stop`` cut it short.

        The schedule starts when the reader hands over the first message (bag time
        ``start_ns`` is then), so the time the reader takes to open its first chunk never
        sends the first messages out in a burst. From there it is absolute: a stall sends the
        messages due meanwhile at once and the later ones keep their times.
        """
        rate = self._options.rate
        self._publish_static_before(reader, start_ns, sent)
        wall_start_ns: int | None = None

        def bag_time_at(wall_ns: int) -> int:
            assert wall_start_ns is not None  # called only once the schedule has started
            return start_ns + round((wall_ns - wall_start_ns) * rate)

        try:
            for conn, stamp_ns, data in read_messages(reader, connections, start=start_ns):
                if wall_start_ns is None:
                    wall_start_ns = time.monotonic_ns()
                if self._options.acked:
                    if stop.is_set():
                        return False
                    if self._clock_publisher is not None:
                        self._publish_clock(stamp_ns)
                        self._wait_for_acks(self._clock_publisher, stop)
                else:
                    due_ns = wall_start_ns + round((stamp_ns - start_ns) / rate)
                    if not self._wait_until(due_ns, stamp_ns, bag_time_at, stop):
                        return False
                topic = self._topic_of[conn.id]
                self._topic_publishers[topic].publish(bytes(data))
                sent[topic] += 1
                if self._options.acked:
                    self._wait_for_acks(self._topic_publishers[topic], stop)
        except BagError as exc:
            raise BagError(f"{exc}, after {sum(sent.values())} messages played") from None
        return True

    def _publish_static_before(self, reader: Reader, start_ns: int, sent: Counter[str]) -> None:
        """Static transforms recorded before ``start_ns`` (--start-offset): out at once."""
        if not self._static_connections or start_ns <= reader.start_time:
            return
        connections = [c for c in reader.connections if c.id in self._static_connections]
        for conn, _stamp_ns, data in read_messages(reader, connections, stop=start_ns):
            topic = self._topic_of[conn.id]
            self._topic_publishers[topic].publish(bytes(data))
            sent[topic] += 1

    def _wait_until(
        self,
        due_ns: int,
        stamp_ns: int,
        bag_time_at: Callable[[int], int],
        stop: threading.Event,
    ) -> bool:
        """Sleep until the monotonic time ``due_ns`` of the message recorded at ``stamp_ns``.

        Meanwhile /clock carries the playback time, never past that message's time (when the
        player runs late, the clock waits for the message).
        """
        while True:
            now = time.monotonic_ns()
            if self._clock_publisher is not None and now >= self._next_clock_ns:
                self._publish_clock(min(bag_time_at(now), stamp_ns))
                self._next_clock_ns = now + round(_NS_PER_S / self._options.clock_hz)
            if now >= due_ns:
                return not stop.is_set()
            wake = due_ns if self._clock_publisher is None else min(due_ns, self._next_clock_ns)
            if stop.wait(max(wake - now, 0) / _NS_PER_S):
                return False

    def _publish_clock(self, stamp_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, _NS_PER_S)
        assert self._clock_publisher is not None  # only called with a clock publisher
        self._clock_publisher.publish(msg)

    def _wait_for_acks(self, publisher: Publisher, stop: threading.Event) -> None:
        """Wait (at most ack_timeout) until reliable subscribers acknowledged all messages."""
        deadline = time.monotonic() + self._options.ack_timeout_s
        while not publisher.wait_for_all_acked(Duration(seconds=_POLL_S)):
            if stop.is_set():
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    f"{publisher.topic_name}: not acknowledged within "
                    f"{self._options.ack_timeout_s:g} s; going on",
                    throttle_duration_sec=5.0,
                )
                return

    def _flush(self, stop: threading.Event) -> None:
        """Let the last messages leave before the publishers go away.

        Reliable publishers wait for acknowledgements; best-effort ones cannot know, and a
        sample still queued when its publisher is destroyed is lost, so they linger briefly.
        """
        for publisher in self._topic_publishers.values():
            self._wait_for_acks(publisher, stop)
        if any(
            p.qos_profile.reliability != ReliabilityPolicy.RELIABLE
            for p in self._topic_publishers.values()
        ):
            stop.wait(_BEST_EFFORT_LINGER_S)


def build_parser() -> argparse.ArgumentParser:
    """The command line (ROS arguments after --ros-args are removed before parsing)."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Publish a rosbag2 bag's topics with their recorded timing "
        "(docs/bag_tools.md).",
    )
    parser.add_argument("bag", type=Path, help="rosbag2 bag directory (or a single .mcap file)")
    parser.add_argument("--rate", type=positive, default=1.0, help="timing factor (default 1)")
    parser.add_argument(
        "--start-offset",
        type=non_negative,
        default=0.0,
        metavar="S",
        help="start S seconds after the bag's first message",
    )
    parser.add_argument("--loop", action="store_true", help="play again and again until stopped")
    parser.add_argument("--topics", nargs="+", default=[], metavar="T", help="play only these")
    parser.add_argument(
        "--acked",
        action="store_true",
        help="ignore the recorded timing: publish each message once every matched reliable "
        "subscription acknowledged the previous one (publishes reliable)",
    )
    parser.add_argument(
        "--ack-timeout",
        type=positive,
        default=5.0,
        metavar="S",
        help="longest wait for acknowledgements before going on (default 5 s)",
    )
    parser.add_argument(
        "--wait-for-subscribers",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="before playing, wait until each wait topic has N matched subscriptions",
    )
    parser.add_argument(
        "--wait-topics",
        nargs="+",
        default=[],
        metavar="T",
        help="the topics --wait-for-subscribers looks at (default: every played topic)",
    )
    parser.add_argument(
        "--wait-timeout",
        type=positive,
        default=None,
        metavar="S",
        help="give up (exit 2) if subscribers did not match within S seconds (default: wait)",
    )
    parser.add_argument(
        "--clock",
        type=positive,
        nargs="?",
        const=40.0,
        default=0.0,
        metavar="HZ",
        help="publish the playback time on /clock at HZ (40 when given without a value)",
    )
    parser.add_argument(
        "--qos",
        choices=NAMED_QOS,
        default=None,
        help="offer this QoS on every topic instead of the one recorded in the bag",
    )
    parser.add_argument(
        "--delay",
        type=non_negative,
        default=0.0,
        metavar="S",
        help="sleep S seconds after creating the publishers, before playing",
    )
    return parser


def _options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> PlayOptions:
    if args.acked and args.qos == "best_effort":
        parser.error("--acked publishes reliable; it cannot be combined with --qos best_effort")
    return PlayOptions(
        rate=args.rate,
        start_offset_s=args.start_offset,
        loop=args.loop,
        acked=args.acked,
        ack_timeout_s=args.ack_timeout,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_topics=tuple(args.wait_topics),
        wait_timeout_s=args.wait_timeout,
        clock_hz=args.clock,
        qos=args.qos,
        delay_s=args.delay,
    )


def _play(bag: Path, wanted: Sequence[str], options: PlayOptions, args: list[str]) -> None:
    with stop_on_signals() as stop, closing(open_bag(bag)) as reader:
        topics, warnings = select_topics(reader, wanted)
        played = {t.name for t in topics}
        if unplayed := [t for t in options.wait_topics if t not in played]:
            raise BagError(f"{bag}: --wait-topics {', '.join(unplayed)} not played")
        first_ns = reader.start_time + round(options.start_offset_s * _NS_PER_S)
        if first_ns >= reader.end_time:
            raise BagError(
                f"{bag}: --start-offset {options.start_offset_s:g} s is past the bag's end "
                f"({reader.duration / _NS_PER_S:g} s)"
            )
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = BagPlayer(topics, options)
            for warning in warnings:
                node.get_logger().warning(warning)
            if options.wait_for_subscribers:
                node.wait_for_subscribers(stop)
            if options.delay_s:
                stop.wait(options.delay_s)
            node.play(reader, stop)
            node.destroy_node()
        finally:
            rclpy.try_shutdown()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run remote_ros bag_player``; ``args`` is a full argv."""
    argv = list(sys.argv if args is None else args)
    parser = build_parser()
    parsed = parser.parse_args(remove_ros_args(args=argv)[1:])
    options = _options(parser, parsed)
    try:
        _play(parsed.bag, parsed.topics, options, argv)
    except (BagError, WaitTimeoutError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
