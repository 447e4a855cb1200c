"""A hostile sensor_msgs/Image stream for tracker_node (test_fuzz_node.py and bench/fuzz_node.py).

`build_plan` interleaves valid frames of a sliding camera (frame_publisher.py) with
malformed and hostile messages. Each `Step` knows what the node must do with it, worked out
here without the node: ``reject`` (the image callback refuses it; counted as ``bad_<Error>``,
the class msg_bridge raises for it) or ``track`` (a decodable frame the worker hands to the
tracker; an offline `Tracker` on the same frames gives the node's answers). Kinds:

- rejected: data shorter than ``step * height``, ``step`` smaller than a row, empty (0x0) and
  zero-height images, unknown and unsupported encodings, float images (32FC1/32FC3) full of NaN,
  absurd sizes (2^32-1 pixels a side) and aspect ratios (10^6 x 1) with too little data, and
  random headers (random encoding, sizes, step and data length); decodable images of a shape no
  camera gives (1x1, 1x3000 and 3000x1: ``ImageGeometryError``);
- tracked: all-black, all-white, uniform grey and uniform red frames, a change of resolution for
  a few frames, duplicate stamps, a stamp going backwards, single stamps far in the future, far
  in the past and with ``nanosec`` beyond a second, and valid frames in every encoding
  msg_bridge reads (bgr8, rgba8, bgra8, mono8, big-endian mono16, padded rows).
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sensor_msgs.msg import Image

from msg_bridge.image import SUPPORTED_ENCODINGS, image_to_frame, rgb_to_image
from msg_bridge.stamp import NS_PER_S, make_header, stamp_to_ns
from msg_bridge.types import rclpy_types
from remote_core.tracker_options import load_tracker
from remote_ros.testing.frame_publisher import synthetic_frame
from remote_ros.testing.node_harness import NodeLink

TYPES = rclpy_types()
FRAME_H, FRAME_W = 72, 96
OTHER_H, OTHER_W = 60, 80
PERIOD_NS = 50_000_000
START_NS = 1_000 * NS_PER_S
FRAME_ID = "camera_optical"
UINT32_MAX = 2**32 - 1
REJECTED_PER_VALID = 24
VALID_PER_ROUND = 5
REJECTED_BURST = 25


@dataclass(frozen=True)
class Step:
    """One message of the plan: its kind, the message, and what the node must do with it."""

    kind: str
    msg: Image
    outcome: str
    """``track`` or the msg_bridge error class the node rejects it with."""

    @property
    def tracked(self) -> bool:
        return self.outcome == "track"


def outcome_of(msg: Image) -> str:
    """What the node's image callback does with ``msg``: ``track`` or the error class name."""
    try:
        image_to_frame(msg)
    except ValueError as exc:
        return type(exc).__name__
    return "track"


def _image(
    stamp_ns: int,
    height: int,
    width: int,
    encoding: str,
    step: int,
    data: bytes,
    bigendian: int = 0,
) -> Image:
    return Image(
        header=make_header(stamp_ns, FRAME_ID, TYPES), height=height, width=width,
        encoding=encoding, is_bigendian=bigendian, step=step, data=data,
    )  # fmt: skip


def _raw_stamp(sec: int, nanosec: int) -> Image:
    msg = rgb_to_image(synthetic_frame(0, FRAME_H, FRAME_W), 0, FRAME_ID, TYPES)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


class _Camera:
    """Valid frames of the sliding camera with a clock; hostile variants around them."""

    def __init__(self, seed: int) -> None:
        self.index = 0
        self.rng = np.random.default_rng(seed)

    def stamp(self) -> int:
        """The stamp of the next frame; advances the clock."""
        stamp = START_NS + self.index * PERIOD_NS
        self.index += 1
        return stamp

    @property
    def last_stamp(self) -> int:
        return START_NS + (self.index - 1) * PERIOD_NS

    def frame(self, height: int = FRAME_H, width: int = FRAME_W) -> np.ndarray:
        return synthetic_frame(self.index, height, width)

    def valid(self, encoding: str = "rgb8") -> Image:
        rgb = self.frame()
        return rgb_to_image(rgb, self.stamp(), FRAME_ID, TYPES, encoding)

    def rejected(self, kind: str) -> Image:
        stamp = self.last_stamp
        rgb_bytes = self.frame().tobytes()
        row = FRAME_W * 3
        nan = np.full(FRAME_H * FRAME_W * 3, np.nan, np.float32).tobytes()
        if kind == "short_data":
            cut = int(self.rng.integers(0, len(rgb_bytes)))
            return _image(stamp, FRAME_H, FRAME_W, "rgb8", row, rgb_bytes[:cut])
        if kind == "step_below_row":
            step = int(self.rng.integers(0, row))
            return _image(stamp, FRAME_H, FRAME_W, "rgb8", step, rgb_bytes)
        if kind == "empty_0x0":
            return _image(stamp, 0, 0, "rgb8", 0, b"")
        if kind == "zero_height":
            return _image(stamp, 0, FRAME_W, "rgb8", row, rgb_bytes)
        if kind == "unknown_encoding":
            name = ["yuv422_weird", "", "rgb8 ", "RGB8", "rgb8\u00e9", "x" * 300][self.index % 6]
            return _image(stamp, FRAME_H, FRAME_W, name, row, rgb_bytes)
        if kind == "float32_nan":
            channels = 1 + 2 * (self.index % 2)  # 32FC1, 32FC3
            data = nan[: FRAME_H * FRAME_W * channels * 4]
            encoding = f"32FC{channels}"
            return _image(stamp, FRAME_H, FRAME_W, encoding, FRAME_W * channels * 4, data)
        if kind == "unsupported_encoding":
            name = ["bayer_rggb8", "16UC1", "yuv422", "nv21", "rgb16", "8UC3"][self.index % 6]
            return _image(stamp, FRAME_H, FRAME_W, name, row, rgb_bytes)
        if kind == "absurd_size":
            return _image(stamp, UINT32_MAX, UINT32_MAX, "rgb8", UINT32_MAX, rgb_bytes)
        if kind == "absurd_aspect":
            return _image(stamp, 1, 10**6, "rgb8", 3 * 10**6, rgb_bytes)
        if kind == "random_header":
            encoding = str(self.rng.choice(SUPPORTED_ENCODINGS))
            height, width = (int(v) for v in self.rng.integers(0, 200, size=2))
            step = int(self.rng.integers(0, 1000))
            payload = self.rng.integers(0, 256, int(self.rng.integers(0, 4000)), np.uint8)
            return _image(
                stamp,
                height,
                width,
                encoding,
                step,
                payload.tobytes(),
                bigendian=int(self.rng.integers(0, 2)),
            )
        raise ValueError(f"unknown rejected kind {kind!r}")


REJECTED_KINDS = (
    "short_data",
    "step_below_row",
    "empty_0x0",
    "zero_height",
    "unknown_encoding",
    "float32_nan",
    "unsupported_encoding",
    "absurd_size",
    "absurd_aspect",
    "random_header",
)
VALID_ENCODINGS = ("bgr8", "rgba8", "bgra8", "mono8", "mono16")


def _hostile_tracked(camera: _Camera) -> Iterator[tuple[str, Image]]:
    """Decodable hostile frames, each followed by valid frames so tracking can resume."""

    def then_valid(count: int = 2) -> Iterator[tuple[str, Image]]:
        for _ in range(count):
            yield "valid", camera.valid()

    flat = (("black", 0), ("white", 255), ("uniform_gray", 128), ("uniform_red", (170, 20, 25)))
    for kind, level in flat:
        rgb = np.full((FRAME_H, FRAME_W, 3), level, np.uint8)
        yield kind, rgb_to_image(rgb, camera.stamp(), FRAME_ID, TYPES)
        yield from then_valid()
    yield "duplicate_stamp", rgb_to_image(camera.frame(), camera.last_stamp, FRAME_ID, TYPES)
    yield from then_valid(1)
    back = camera.last_stamp - 3 * PERIOD_NS
    yield "stamp_backwards", rgb_to_image(camera.frame(), back, FRAME_ID, TYPES)
    yield from then_valid(1)
    future = camera.last_stamp + 3600 * NS_PER_S
    yield "stamp_far_future", rgb_to_image(camera.frame(), future, FRAME_ID, TYPES)
    yield from then_valid(1)
    yield "stamp_far_past", _raw_stamp(-(2**31), 0)
    yield from then_valid(1)
    sec, nanosec = divmod(camera.last_stamp + PERIOD_NS, NS_PER_S)
    yield "nanosec_overflow", _raw_stamp(sec, nanosec + 3 * NS_PER_S)
    yield from then_valid(1)
    for _ in range(3):
        rgb = camera.frame(OTHER_H, OTHER_W)
        yield "resolution_change", rgb_to_image(rgb, camera.stamp(), FRAME_ID, TYPES)
    yield from then_valid(3)
    tiny = camera.rng.integers(0, 256, (1, 1, 3), np.uint8)
    yield "tiny_1x1", rgb_to_image(tiny, camera.stamp(), FRAME_ID, TYPES)
    yield from then_valid()
    for kind, shape in (("wide_1x3000", (1, 3000, 3)), ("tall_3000x1", (3000, 1, 3))):
        noise = camera.rng.integers(0, 256, shape, np.uint8)
        yield kind, rgb_to_image(noise, camera.stamp(), FRAME_ID, TYPES)
        yield from then_valid()
    for encoding in VALID_ENCODINGS:
        yield f"valid_{encoding}", camera.valid(encoding)
    padded = camera.valid()
    row = FRAME_W * 3
    pixels = np.frombuffer(bytes(padded.data), np.uint8).reshape(FRAME_H, row)
    padded.data = np.pad(pixels, ((0, 0), (0, 5))).tobytes()
    padded.step = row + 5
    yield "valid_padded_rows", padded
    big_endian = camera.valid("mono16")
    pixels16 = np.frombuffer(bytes(big_endian.data), "<u2")
    big_endian.data, big_endian.is_bigendian = pixels16.astype(">u2").tobytes(), 1
    yield "valid_mono16_big_endian", big_endian
    yield from then_valid()


def build_plan(rounds: int, seed: int = 0) -> list[Step]:
    """``rounds`` times: VALID_PER_ROUND valid frames, each followed by REJECTED_PER_VALID
    rejected messages (every rejected kind in turn), then the decodable hostile frames with valid
    ones between."""
    camera = _Camera(seed)
    kinds = itertools.cycle(REJECTED_KINDS)
    messages: list[tuple[str, Image]] = [("valid", camera.valid())]
    for _ in range(rounds):
        for _ in range(VALID_PER_ROUND):
            messages.append(("valid", camera.valid()))
            messages += [
                (kind, camera.rejected(kind))
                for kind in itertools.islice(kinds, REJECTED_PER_VALID)
            ]
        messages += list(_hostile_tracked(camera))
    return [Step(kind, msg, outcome_of(msg)) for kind, msg in messages]


def tracked_frames(plan: list[Step]) -> list[tuple[np.ndarray, int]]:
    """(rgb, stamp ns) of the steps the node's worker gets, in order, decoded as the node does."""
    return [(image_to_frame(s.msg), stamp_to_ns(s.msg.header.stamp)) for s in plan if s.tracked]


def rejected_by_class(plan: list[Step]) -> Counter[str]:
    """How many messages of the plan the node must reject, by error class."""
    return Counter(s.outcome for s in plan if not s.tracked)


def sent_by_kind(plan: list[Step]) -> Counter[str]:
    return Counter(s.kind for s in plan)


def offline_answers(checkpoint: Path, plan: list[Step], **options: Any) -> list[Any]:
    """The answer (TrackedPose or None) of an offline Tracker on one torch thread for each
    tracked step of the plan, in order: what the node must answer."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        tracker = load_tracker(checkpoint, **options).tracker
        return [tracker.push(rgb, stamp) for rgb, stamp in tracked_frames(plan)]
    finally:
        torch.set_num_threads(threads)


def run_plan(link: NodeLink, plan: list[Step], answers: list[Any], timeout_s: float = 60.0) -> None:
    """Publish the plan to the node without ever letting it drop a frame: after each tracked
    step wait for its pose (an estimate, by ``answers``) or for the diagnostics to count it as
    processed; rejected steps go out back to back, waiting every ``REJECTED_BURST`` messages
    until all have arrived."""
    tracked = estimates = 0
    for index, step in enumerate(plan):
        link.publish(step.msg)
        if step.tracked:
            answer = answers[tracked]
            tracked += 1
            if answer is not None and answer.is_estimate:
                estimates += 1
                done = lambda n=estimates: len(link.poses.messages) >= n  # noqa: E731
            else:
                done = lambda n=tracked: link.count("processed") + link.count("errors") >= n  # noqa: E731
        elif link.sent % REJECTED_BURST == 0:
            done = lambda n=link.sent: link.count("received") >= n  # noqa: E731
        else:
            continue
        if not link.wait_for(done, timeout_s):
            raise TimeoutError(f"step {index} ({step.kind}): no sign of it after {timeout_s} s")
