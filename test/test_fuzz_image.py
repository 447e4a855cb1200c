"""Property-based fuzz of the image decoding on the node's path (msg_bridge.image -> tracker).

For any sensor_msgs/Image a DDS peer can send (every field at any value its type allows, data of
any length) and any CompressedImage bytes, decoding either gives an HxWx3 uint8 frame of the
header's size, which the tracker's preprocessing turns into a finite network input in [0, 1], or
raises one of msg_bridge's ImageEncodingError kinds: never another exception, never a crash.
"""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CompressedImage, Image

from msg_bridge.image import (
    SUPPORTED_ENCODINGS,
    ImageEncodingError,
    ImageSizeError,
    TruncatedImageError,
    UndecodableImageError,
    UnsupportedEncodingError,
    compressed_to_rgb,
    image_to_rgb,
)
from remote_core.tracker import prepare_frame

UINT32 = st.integers(0, 2**32 - 1)
SMALL = st.integers(0, 40)
ENCODINGS = st.one_of(
    st.sampled_from(SUPPORTED_ENCODINGS),
    st.sampled_from(["32FC1", "32FC3", "16UC1", "bayer_rggb8", "yuv422", "RGB8", ""]),
    st.text(max_size=20),
)
COMPRESSED_FORMATS = ["jpeg", "png", "rgb8; jpeg compressed bgr8", "", "16UC1; compressedDepth"]
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _check_decoded(rgb: np.ndarray, height: int, width: int) -> None:
    assert rgb.dtype == np.uint8 and rgb.shape == (height, width, 3)
    image = prepare_frame(rgb, (16, 16))
    assert image.shape == (3, 16, 16) and np.all(np.isfinite(image))
    assert image.min() >= 0.0 and image.max() <= 1.0


@FUZZ
@given(
    height=st.one_of(SMALL, UINT32),
    width=st.one_of(SMALL, UINT32),
    step=st.one_of(st.integers(0, 200), UINT32),
    encoding=ENCODINGS,
    bigendian=st.integers(0, 255),
    data=st.binary(max_size=5000),
)
def test_any_image_message_decodes_to_its_size_or_raises_an_encoding_error(
    height: int, width: int, step: int, encoding: str, bigendian: int, data: bytes
) -> None:
    msg = Image(height=height, width=width, step=step, encoding=encoding,
                is_bigendian=bigendian, data=data)  # fmt: skip
    try:
        rgb = image_to_rgb(msg)
    except (UnsupportedEncodingError, ImageSizeError, TruncatedImageError):
        return
    _check_decoded(rgb, height, width)


@FUZZ
@given(
    height=st.integers(1, 12),
    width=st.integers(1, 12),
    padding=st.integers(0, 7),
    encoding=st.sampled_from(SUPPORTED_ENCODINGS),
    bigendian=st.integers(0, 1),
    seed=st.integers(0, 2**32 - 1),
)
def test_consistent_messages_with_padded_rows_always_decode(
    height: int, width: int, padding: int, encoding: str, bigendian: int, seed: int
) -> None:
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "mono16": 2}[encoding]
    step = width * channels + padding
    data = np.random.default_rng(seed).integers(0, 256, step * height, np.uint8).tobytes()
    msg = Image(height=height, width=width, step=step, encoding=encoding,
                is_bigendian=bigendian, data=data)  # fmt: skip
    _check_decoded(image_to_rgb(msg), height, width)


def _mutated(valid: bytes, flips: list[tuple[int, int]], cut: int) -> bytes:
    data = bytearray(valid[: max(cut, 0)] if cut < len(valid) else valid)
    for position, value in flips:
        if data:
            data[position % len(data)] = value
    return bytes(data)


_VALID = {
    ext: cv2.imencode(ext, np.random.default_rng(0).integers(0, 256, (9, 13, 3), np.uint8))[1]
    .tobytes()
    for ext in (".jpg", ".png")
}


@FUZZ
@given(
    ext=st.sampled_from(sorted(_VALID)),
    flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=8),
    cut=st.integers(0, 2000),
    fmt=st.sampled_from(COMPRESSED_FORMATS),
)
def test_damaged_compressed_images_decode_or_raise_an_encoding_error(
    ext: str, flips: list[tuple[int, int]], cut: int, fmt: str
) -> None:
    msg = CompressedImage(format=fmt, data=_mutated(_VALID[ext], flips, cut))
    try:
        rgb = compressed_to_rgb(msg)
    except (UndecodableImageError, UnsupportedEncodingError):
        return
    except ImageSizeError as exc:  # a flipped header byte can declare a huge image
        assert "declares" in str(exc)
        return
    assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8
    _check_decoded(rgb, rgb.shape[0], rgb.shape[1])


def test_every_kind_is_an_image_encoding_error() -> None:
    kinds = (UnsupportedEncodingError, ImageSizeError, TruncatedImageError, UndecodableImageError)
    assert all(issubclass(kind, ImageEncodingError) for kind in kinds)
