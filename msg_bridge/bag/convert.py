"""Write a SequenceLike (remote_core.data readers, or a BagSequence) into a camera bag."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msg_bridge.bag.errors import BagError
from msg_bridge.bag.sequence_like import SequenceLike
from msg_bridge.bag.topics import CAMERA_FRAME, CUSTOM_DATA_PREFIX, WORLD_FRAME
from msg_bridge.bag.writer import BagWriter

FORMAT_VERSION = "1"


@dataclass(frozen=True)
class BagSummary:
    """What ``write_sequence`` wrote: the bag, frame and pose counts, bytes and seconds taken."""

    path: Path
    frames: int
    poses: int
    size_bytes: int
    seconds: float
    skipped: tuple[tuple[int, str], ...] = field(default=())
    """(frame index in the source, the reason) for each frame left out as unreadable."""

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def _custom_data(seq: SequenceLike, compressed: bool, image_format: str) -> dict[str, str]:
    transport = f"compressed {image_format}" if compressed else "raw rgb8"
    camera_to_tool = getattr(seq, "camera_to_tool", None)
    extra = {}
    if camera_to_tool is not None:
        # X = T_tool_cam the poses were made with (T_world_cam = T_world_tool @ X).
        matrix = np.asarray(camera_to_tool, dtype=np.float64).tolist()
        extra["camera_to_tool"] = json.dumps(matrix)
    return extra | {
        "format_version": FORMAT_VERSION,
        "source_format": str(getattr(seq, "source_format", "unknown")),
        "source_path": str(getattr(seq, "source_path", "") or ""),
        "sequence_name": str(seq.name),
        "native_unit": str(seq.native_unit),
        "conversion": str(getattr(seq, "conversion", "")),
        "pose_convention": (
            "PoseStamped = T_world_camera in metres, right-handed, camera optical frame "
            "(z forward, x right, y down)"
        ),
        "camera_frame": CAMERA_FRAME,
        "world_frame": WORLD_FRAME,
        "image_transport": transport,
        "frames": str(len(seq)),
        "valid_poses": str(int(seq.valid.sum())),
    }


def write_sequence(
    seq: SequenceLike,
    out: str | Path,
    *,
    compressed: bool = False,
    image_format: str = "jpeg",
    jpeg_quality: int = 95,
    zstd: bool = False,
    force: bool = False,
    progress: bool = True,
    skip_errors: tuple[type[Exception], ...] = (),
    on_skip: Callable[[int, Exception], None] | None = None,
) -> BagSummary:
    """Convert every frame of ``seq`` into the bag ``out`` (atomically; see BagWriter).

    ``seq`` is a SequenceLike (``source_format``, ``source_path`` and ``conversion``, if it has
    them, go into the bag's custom data, keys prefixed "remote."). One PoseStamped per valid
    pose, stamped like its image. A tqdm bar (frames/s) on stderr unless ``progress`` is False.

    A frame whose ``seq.frame(i)`` raises one of ``skip_errors`` (an empty or undecodable file)
    is left out with its pose; ``on_skip(i, error)`` is called for it, and the bag's custom data
    records the skips: ``remote.skipped_frames`` (their count) and ``remote.skipped_frame_list``
    (JSON: ``[{"index": i, "stamp_ns": t, "reason": "..."}]``). Any other error, or every frame
    skipped, aborts the bag (nothing is left at ``out``).
    """
    out = Path(out)
    started = time.perf_counter()
    writer = BagWriter(
        out,
        compressed=compressed,
        image_format=image_format,
        jpeg_quality=jpeg_quality,
        zstd=zstd,
        force=force,
    )
    with (
        writer as bag,
        tqdm(total=len(seq), unit="frame", desc=f"convert {seq.name}", disable=not progress) as bar,
    ):
        for key, value in _custom_data(seq, compressed, image_format).items():
            bag.set_custom_data(CUSTOM_DATA_PREFIX + key, value)
        skipped: list[tuple[int, str]] = []
        for index in range(len(seq)):
            stamp = int(seq.stamps_ns[index])
            try:
                rgb = seq.frame(index)
            except skip_errors as exc:
                skipped.append((index, str(exc)))
                if on_skip is not None:
                    on_skip(index, exc)
                bar.update(1)
                continue
            bag.write_frame(stamp, rgb, seq.K)
            if seq.valid[index]:
                bag.write_pose(stamp, seq.poses[index])
            bar.update(1)
        if writer.frames_written == 0:
            raise BagError(f"{out}: every one of the {len(seq)} frames of {seq.name} is unreadable")
        skip_list = [
            {"index": i, "stamp_ns": int(seq.stamps_ns[i]), "reason": reason}
            for i, reason in skipped
        ]
        bag.set_custom_data(CUSTOM_DATA_PREFIX + "frames", str(writer.frames_written))
        bag.set_custom_data(CUSTOM_DATA_PREFIX + "valid_poses", str(writer.poses_written))
        bag.set_custom_data(CUSTOM_DATA_PREFIX + "skipped_frames", str(len(skipped)))
        bag.set_custom_data(CUSTOM_DATA_PREFIX + "skipped_frame_list", json.dumps(skip_list))
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    return BagSummary(
        path=out,
        frames=writer.frames_written,
        poses=writer.poses_written,
        size_bytes=size,
        seconds=time.perf_counter() - started,
        skipped=tuple(skipped),
    )
