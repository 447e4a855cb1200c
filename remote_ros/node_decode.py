"""The tracker node's image input: which message type it subscribes and how one is decoded.

The executor thread decodes and checks each image message here, so a bad one never displaces a
good frame in the hand-off slot. What the worker keeps of a frame after handing its pixels to
the tracker is its `FrameTag` (no pixels: memory stays bounded by the pairs in flight's
``max_frames`` native frames, `remote_core.pipeline`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from msg_bridge.image import compressed_to_frame, image_to_frame
from msg_bridge.stamp import stamp_to_ns
from remote_core.frames import CropSpec, check_frame


@dataclass(frozen=True)
class FrameTag:
    """What the node needs to publish a frame's answer: no pixels."""

    stamp_ns: int
    frame_id: str
    received_at: float
    """time.monotonic() at receipt, seconds."""


@dataclass(frozen=True)
class DecodedFrame:
    """A decoded image on its way from the executor thread to the worker."""

    rgb: np.ndarray
    """HxWx3 uint8 RGB, checked against the tracker's crop."""
    tag: FrameTag


class ImageDecoder:
    """The image message type of ``image_transport`` (raw: sensor_msgs/Image, compressed:
    CompressedImage) and its decoding into a checked frame."""

    def __init__(self, image_transport: str) -> None:
        compressed = image_transport == "compressed"
        self.compressed = compressed
        self.message_type: type = CompressedImage if compressed else Image
        self._decode: Callable[[object], np.ndarray] = (
            compressed_to_frame if compressed else image_to_frame
        )

    @property
    def type_name(self) -> str:
        """The ROS type name, ``sensor_msgs/msg/Image`` or ``.../CompressedImage``."""
        return f"sensor_msgs/msg/{self.message_type.__name__}"

    def decode(self, msg: Image | CompressedImage, crop: CropSpec | None) -> DecodedFrame:
        """The frame of ``msg``; raises (msg_bridge's ValueErrors, FrameError) for a message
        that is no usable frame."""
        received_at = time.monotonic()
        stamp_ns = stamp_to_ns(msg.header.stamp)
        rgb = self._decode(msg)
        check_frame(rgb, crop)
        return DecodedFrame(rgb, FrameTag(stamp_ns, msg.header.frame_id, received_at))
