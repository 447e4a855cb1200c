"""What the bag player and the pose recorder share: errors, message classes, QoS, signals, options.

QoS profiles come in two forms here: rosbags' ``Qos`` (a bag's ``offered_qos_profiles``, metadata
version 9) and rclpy's ``QoSProfile`` (publishers, subscriptions, endpoints on the graph). The
choices follow rosbag2 in Jazzy (``rosbag2_storage/qos.cpp``), so this player offers what
``ros2 bag play`` offers and this recorder requests what ``ros2 bag record`` requests:

- playing (:func:`playback_qos`): when every recorded offer agrees on the policies that decide
  compatibility (reliability, durability, deadline, liveliness and its lease duration), that
  profile with history keep-last 10; otherwise (or with no recorded offer) reliable, volatile,
  keep-last 10;
- recording (:func:`recording_qos`): reliable if every publisher offers reliable, else best
  effort; transient-local if every publisher offers it, else volatile; keep-last 10.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from enum import IntEnum
from typing import TypeVar

from rclpy.duration import Duration, Infinite
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.type_support import check_is_valid_msg_type
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

PolicyT = TypeVar("PolicyT", bound=IntEnum)

DEFAULT_DEPTH = 10
NAMED_QOS = ("reliable", "best_effort", "transient_local")

_NS_PER_S = 1_000_000_000
# Durations that mean "infinite" in bags: RMW_DURATION_INFINITE, and the values Foxy-era
# Fast DDS, Cyclone DDS and Connext wrote before it existed (rosbag2 reads all as infinite).
_INFINITE_TIMES = {
    (Infinite.nanoseconds // _NS_PER_S, Infinite.nanoseconds % _NS_PER_S),
    (0x7FFFFFFF, 0xFFFFFFFF),
    (0x7FFFFFFF, 0x7FFFFFFF),
}


class BagError(ValueError):
    """A bag, topic or output a user named cannot be used; the message says which and why."""


class UnknownMessageTypeError(LookupError):
    """A message type name that no installed ROS 2 message package provides."""


def message_class(type_name: str) -> type:
    """The rclpy message class for a type name such as ``sensor_msgs/msg/Image``.

    The class comes from ``importlib.import_module("<package>.msg")``, as rosidl_runtime_py
    resolves it. Raises :class:`UnknownMessageTypeError` naming the type and the reason.
    """
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(p.isidentifier() for p in parts[::2]):
        raise UnknownMessageTypeError(f"{type_name!r} is not a message type name (pkg/msg/Type)")
    package, _, name = parts
    try:
        module = importlib.import_module(f"{package}.msg")
    except ImportError:
        raise UnknownMessageTypeError(
            f"{type_name}: message package {package!r} is not installed"
        ) from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type):
        raise UnknownMessageTypeError(f"{type_name}: package {package!r} has no message {name!r}")
    try:
        check_is_valid_msg_type(cls)
    except (RuntimeError, ImportError) as exc:
        raise UnknownMessageTypeError(f"{type_name}: not a usable message type ({exc})") from None
    return cls


def _duration_from_bag(time: QosTime) -> Duration:
    if (time.sec, time.nsec) in _INFINITE_TIMES:
        return Infinite
    return Duration(nanoseconds=time.sec * _NS_PER_S + time.nsec)


def _duration_to_bag(duration: Duration) -> QosTime:
    sec, nsec = divmod(duration.nanoseconds, _NS_PER_S)
    return QosTime(sec, nsec)


def _policy(enum: type[PolicyT], name: str) -> PolicyT:
    """The member of an rclpy policy enum with this name; SYSTEM_DEFAULT for unknown names."""
    member = enum.__members__.get(name)
    return enum.SYSTEM_DEFAULT if member is None or name == "UNKNOWN" else member


def qos_from_bag(qos: Qos) -> QoSProfile:
    """The rclpy profile for a recorded offer (history keep-last 10; unknown policies: default)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=DEFAULT_DEPTH,
        reliability=_policy(ReliabilityPolicy, qos.reliability.name),
        durability=_policy(DurabilityPolicy, qos.durability.name),
        deadline=_duration_from_bag(qos.deadline),
        lifespan=_duration_from_bag(qos.lifespan),
        liveliness=_policy(LivelinessPolicy, qos.liveliness.name),
        liveliness_lease_duration=_duration_from_bag(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


def qos_to_bag(profile: QoSProfile) -> Qos:
    """A profile (e.g. a publisher's offer from the graph) as a bag's offered QoS entry."""
    return Qos(
        history=QosHistory[profile.history.name],
        depth=profile.depth,
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        deadline=_duration_to_bag(profile.deadline),
        lifespan=_duration_to_bag(profile.lifespan),
        liveliness=QosLiveliness[profile.liveliness.name],
        liveliness_lease_duration=_duration_to_bag(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def named_qos(name: str) -> QoSProfile:
    """The profile for a ``--qos`` name: reliable, best_effort or transient_local (reliable)."""
    if name not in NAMED_QOS:
        raise ValueError(f"unknown QoS name {name!r}; choose one of {', '.join(NAMED_QOS)}")
    best_effort = name == "best_effort"
    latched = name == "transient_local"
    return QoSProfile(
        depth=DEFAULT_DEPTH,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _compatibility_key(qos: Qos) -> tuple:
    return (
        qos.reliability,
        qos.durability,
        qos.deadline,
        qos.liveliness,
        qos.liveliness_lease_duration,
    )


def playback_qos(offers: Sequence[Qos]) -> QoSProfile:
    """What a player offers on a topic whose recorded publishers offered ``offers``."""
    if offers and len({_compatibility_key(q) for q in offers}) == 1:
        return qos_from_bag(offers[0])
    return QoSProfile(depth=DEFAULT_DEPTH)


def recording_qos(offers: Sequence[QoSProfile]) -> QoSProfile:
    """What a recorder requests on a topic whose publishers now offer ``offers``."""
    reliable = bool(offers) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offers)
    latched = bool(offers) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offers)
    return QoSProfile(
        depth=DEFAULT_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def describe_qos(profile: QoSProfile) -> str:
    """A short text for logs, e.g. ``reliable/volatile/keep_last 10``."""
    history = profile.history.name.lower()
    if profile.history == HistoryPolicy.KEEP_LAST:
        history += f" {profile.depth}"
    return f"{profile.reliability.name.lower()}/{profile.durability.name.lower()}/{history}"


def positive(text: str) -> float:
    """argparse type: a number > 0."""
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def non_negative(text: str) -> float:
    """argparse type: a number >= 0."""
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets while the block runs (main thread only).

    Use with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)`` so that a signal
    asks the tool to finish (finalise a bag, report) instead of tearing the context down.
    The previous handlers are restored on exit.
    """
    stop = threading.Event()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda _signum, _frame: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
