"""rosbag2 MCAP camera bags: atomic writing (BagWriter, write_sequence) and reading back as a
Sequence (read_sequence). Topics, frame ids and QoS: ``msg_bridge.bag.topics`` and bags/README.md.
"""

from msg_bridge.bag.convert import BagSummary, write_sequence
from msg_bridge.bag.errors import BagError, BagExistsError
from msg_bridge.bag.reader import BagSequence, read_sequence
from msg_bridge.bag.topics import (
    CAMERA_FRAME,
    CAMERA_INFO_TOPIC,
    COMPRESSED_IMAGE_TOPIC,
    GROUND_TRUTH_TOPIC,
    IMAGE_TOPIC,
    WORLD_FRAME,
)
from msg_bridge.bag.writer import BagWriter

__all__ = [
    "CAMERA_FRAME",
    "CAMERA_INFO_TOPIC",
    "COMPRESSED_IMAGE_TOPIC",
    "GROUND_TRUTH_TOPIC",
    "IMAGE_TOPIC",
    "WORLD_FRAME",
    "BagError",
    "BagExistsError",
    "BagSequence",
    "BagSummary",
    "BagWriter",
    "read_sequence",
    "write_sequence",
]
