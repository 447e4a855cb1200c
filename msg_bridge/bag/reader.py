"""Read a camera bag back as a SequenceLike (``msg_bridge.bag.sequence_like``) with lazy frames.

``read_sequence(path)`` indexes the bag once (one pass over its image, camera-info and pose
messages; images are not deserialised, only their header stamps read) and then decodes frame i
on demand by seeking to its chunk. It has the attributes of ``remote_core.data.Sequence``
(duck-typed: msg_bridge does not import remote_core): name, len(), frame(i), depth(i), frames(),
stamps_ns, poses, valid, K, native_unit, source_format, conversion, source_path, plus
``custom_data`` and ``image_topic``.

Frames are ordered by header stamp. A frame's pose is the pose-topic message whose header stamp
is nearest to the frame's, if within ``max_pose_offset_ns`` (0: equal stamps, as `remote convert`
writes them); frames without one are invalid (NaN pose).

With ``tf_labels`` (a ``msg_bridge.bag.tf_labels.TfLabels``) the pose topic is not read: the
poses are the robot's TF instead, T_world_cam = T_world_tool(stamp) @ T_tool_cam, from every
/tf and /tf_static message (``msg_bridge.tf_tree``); frames whose stamp lies outside the TF
samples are invalid. Such a bag reports in mm unless its custom data names a unit.

``camera_to_tool``: the camera-to-tool transform X (4x4 float64, metres) its poses were made
with, T_world_cam = T_world_tool @ X: the TF labels' T_tool_cam, else the bag's custom data
``remote.camera_to_tool`` (a 4x4 JSON list, written by `remote convert` when given one), else
None (the poses are the labels as they stand). BagError naming the bag for a malformed one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from msg_bridge.bag.errors import BagError
from msg_bridge.bag.opener import open_bag, read_messages
from msg_bridge.bag.tf_labels import (
    TF_MESSAGE_TYPE,
    TF_NATIVE_UNIT,
    TF_SOURCE_FORMAT,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TfLabels,
)
from msg_bridge.bag.topics import (
    CAMERA_INFO_TOPIC,
    CAMERA_INFO_TYPE,
    COMPRESSED_IMAGE_TOPIC,
    COMPRESSED_IMAGE_TYPE,
    CUSTOM_DATA_PREFIX,
    GROUND_TRUTH_TOPIC,
    IMAGE_TOPIC,
    IMAGE_TYPE,
    POSE_TYPES,
)
from msg_bridge.camera_info import CameraInfoError, camera_info_to_K
from msg_bridge.image import ImageEncodingError, compressed_to_rgb, image_to_rgb
from msg_bridge.pose import PoseMessageError, pose_to_matrix
from msg_bridge.stamp import cdr_header_stamp_ns, stamp_to_ns
from msg_bridge.tf_tree import TfError, TfTree
from msg_bridge.types import rosbags_types

IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)
NATIVE_UNITS = ("mm", "cm", "m")


def _read_custom_data(path: Path) -> dict[str, str]:
    metadata = path / "metadata.yaml"
    if not metadata.is_file():
        return {}
    try:
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        text = metadata.read_text(encoding="utf-8")
        info = yaml.load(text, Loader=loader)["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{metadata}: unreadable bag metadata ({exc})") from exc
    return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}


def _stored_camera_to_tool(path: Path, custom_data: dict[str, str]) -> np.ndarray | None:
    """The custom data's camera_to_tool (4x4 JSON list) as a matrix, None when absent."""
    text = custom_data.get(CUSTOM_DATA_PREFIX + "camera_to_tool")
    if text is None:
        return None
    try:
        matrix = np.asarray(json.loads(text), dtype=np.float64)
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise BagError(
            f"{path}: custom data camera_to_tool is not a 4x4 JSON list ({exc})"
        ) from exc
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise BagError(f"{path}: custom data camera_to_tool is not a finite 4x4 matrix")
    return matrix


class BagSequence:
    """A bag as a Sequence; see the module docstring. Use ``read_sequence`` to open one."""

    def __init__(
        self,
        path: str | Path,
        *,
        image_topic: str | None = None,
        pose_topic: str = GROUND_TRUTH_TOPIC,
        camera_info_topic: str = CAMERA_INFO_TOPIC,
        require_poses: bool = True,
        max_pose_offset_ns: int = 0,
        tf_labels: TfLabels | None = None,
    ) -> None:
        self.path = Path(path)
        self._types = rosbags_types()
        self._reader: Reader | None = None
        self._reader_pid = -1
        try:
            self._ensure_reader()
            self.custom_data = _read_custom_data(self.path) if self.path.is_dir() else {}
            self._index_bag(
                image_topic,
                pose_topic,
                camera_info_topic,
                require_poses,
                max_pose_offset_ns,
                tf_labels,
            )
        except BaseException:
            self.close()
            raise
        self.name = self.custom_data.get(CUSTOM_DATA_PREFIX + "sequence_name", self.path.name)
        default_unit = "m" if tf_labels is None else TF_NATIVE_UNIT
        unit = self.custom_data.get(CUSTOM_DATA_PREFIX + "native_unit", default_unit)
        self.native_unit = unit if unit in NATIVE_UNITS else default_unit
        if tf_labels is None:
            self.source_format = self.custom_data.get(CUSTOM_DATA_PREFIX + "source_format", "bag")
            self.conversion = self.custom_data.get(CUSTOM_DATA_PREFIX + "conversion", "")
            self.camera_to_tool = _stored_camera_to_tool(self.path, self.custom_data)
        else:
            self.source_format = TF_SOURCE_FORMAT
            self.conversion = tf_labels.describe()
            self.camera_to_tool = tf_labels.T_tool_cam.copy()
        self.source_path = self.path

    def _index_bag(
        self,
        image_topic: str | None,
        pose_topic: str,
        camera_info_topic: str,
        require_poses: bool,
        max_pose_offset_ns: int,
        tf_labels: TfLabels | None,
    ) -> None:
        """Choose the topics, scan the bag once, set stamps_ns, poses, valid and K."""
        reader = self._ensure_reader()
        by_topic: dict[str, list[Any]] = {}
        for connection in reader.connections:
            by_topic.setdefault(connection.topic, []).append(connection)
        self.image_topic = self._choose_image_topic(by_topic, image_topic)
        self._image_type = by_topic[self.image_topic][0].msgtype
        if tf_labels is None:
            pose_connections = self._typed(by_topic, pose_topic, POSE_TYPES)
            tf_connections = []
        else:
            pose_connections = []
            tf_connections = self._tf_connections(by_topic)
        if require_poses and tf_labels is None and not pose_connections:
            topics = ", ".join(sorted(by_topic))
            raise BagError(f"{self.path}: missing pose topic {pose_topic} (topics: {topics})")
        info_connections = self._typed(by_topic, camera_info_topic, (CAMERA_INFO_TYPE,))
        tree = TfTree()
        index, K, pose_stamps, pose_values = self._scan(
            reader,
            by_topic[self.image_topic],
            info_connections,
            pose_connections,
            tf_connections,
            tree,
        )
        self._index = index
        self.stamps_ns = np.array([stamp for stamp, _, _ in index], dtype=np.int64)
        if tf_labels is not None:
            self.poses, self.valid = self._tf_poses(tree, tf_labels, require_poses)
        else:
            self.poses, self.valid = self._match_poses(pose_stamps, pose_values, max_pose_offset_ns)
            if require_poses and not self.valid.any():
                raise BagError(f"{self.path}: no message on {pose_topic} matches an image stamp")
        self.K = K

    def _tf_connections(self, by_topic: dict[str, list[Any]]) -> list[Any]:
        """The /tf and /tf_static connections; BagError if the bag has neither."""
        connections = [
            connection
            for topic in (TF_TOPIC, TF_STATIC_TOPIC)
            for connection in self._typed(by_topic, topic, (TF_MESSAGE_TYPE,))
        ]
        if not connections:
            raise BagError(
                f"{self.path}: no {TF_TOPIC} or {TF_STATIC_TOPIC} topic ({TF_MESSAGE_TYPE}) to "
                f"label the frames from (topics: {', '.join(sorted(by_topic))})"
            )
        return connections

    def _tf_poses(
        self, tree: TfTree, labels: TfLabels, require_poses: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """The TF labels at the image stamps; BagError for an unknown frame, or when no image
        has one and ``require_poses``."""
        try:
            poses, valid = labels.label(tree, self.stamps_ns)
        except TfError as exc:
            raise BagError(f"{self.path}: {exc}") from exc
        if require_poses and not valid.any():
            raise BagError(
                f"{self.path}: no image stamp has a TF pose {labels.world_frame} -> "
                f"{labels.tool_frame}: {self._tf_coverage(tree, labels)}"
            )
        return poses, valid

    def _tf_coverage(self, tree: TfTree, labels: TfLabels) -> str:
        """Why no image has a TF pose: unconnected frames, or the /tf edges' time spans."""
        path = tree.path(labels.world_frame, labels.tool_frame)
        if path is None:
            return "the two frames are in unconnected TF trees"
        spans = []
        for child in (*path[0], *path[1]):
            span = tree.edge_span_ns(child)
            if span is not None:
                spans.append(f"{span} ns for {child}")
        images = (int(self.stamps_ns[0]), int(self.stamps_ns[-1]))
        return f"images span {images} ns, {TF_TOPIC} samples {'; '.join(spans)}"

    def _choose_image_topic(self, by_topic: dict[str, list[Any]], requested: str | None) -> str:
        image_topics = sorted(t for t, conns in by_topic.items() if conns[0].msgtype in IMAGE_TYPES)
        if requested is not None:
            if requested not in by_topic:
                raise BagError(
                    f"{self.path}: missing image topic {requested} "
                    f"(topics: {', '.join(sorted(by_topic))})"
                )
            self._typed(by_topic, requested, IMAGE_TYPES)
            return requested
        for default in (IMAGE_TOPIC, COMPRESSED_IMAGE_TOPIC):
            if default in image_topics:
                return default
        if len(image_topics) == 1:
            return image_topics[0]
        if not image_topics:
            raise BagError(
                f"{self.path}: no image topic (sensor_msgs/msg/Image or CompressedImage); "
                f"topics: {', '.join(sorted(by_topic)) or 'none'}"
            )
        raise BagError(
            f"{self.path}: several image topics ({', '.join(image_topics)}); choose image_topic="
        )

    def _typed(
        self, by_topic: dict[str, list[Any]], topic: str, allowed: tuple[str, ...]
    ) -> list[Any]:
        """The connections of ``topic`` (empty if absent); BagError for a type not in allowed."""
        connections = by_topic.get(topic, [])
        for connection in connections:
            if connection.msgtype not in allowed:
                raise BagError(
                    f"{self.path}: topic {topic} has message type {connection.msgtype}, "
                    f"expected {' or '.join(allowed)}"
                )
        return connections

    def _deserialize(self, raw: Any, connection: Any, log_time: int) -> Any:
        try:
            return self._types.typestore.deserialize_cdr(raw, connection.msgtype)
        except Exception as exc:  # rosbags' SerdeError and struct errors on truncated data
            raise BagError(
                f"{self.path}: message on {connection.topic} at {log_time} ns cannot be "
                f"deserialized as {connection.msgtype} ({exc})"
            ) from exc

    def _header_stamp_ns(self, raw: Any, connection: Any, log_time: int) -> int:
        """An image's header stamp without deserialising its pixels (full decode as fallback)."""
        stamp = cdr_header_stamp_ns(raw)
        if stamp is None:
            stamp = stamp_to_ns(self._deserialize(raw, connection, log_time).header.stamp)
        return stamp

    def _scan(
        self,
        reader: Reader,
        image_connections: list[Any],
        info_connections: list[Any],
        pose_connections: list[Any],
        tf_connections: list[Any],
        tree: TfTree,
    ) -> tuple[list[tuple[int, int, int]], np.ndarray | None, list[int], list[np.ndarray]]:
        """One pass: (stamp, log time, ordinal) per image, first K, pose stamps and matrices;
        every TF message goes into ``tree``."""
        image_ids = {id(c) for c in image_connections}
        info_ids = {id(c) for c in info_connections}
        tf_ids = {id(c) for c in tf_connections}
        index: list[tuple[int, int, int]] = []
        same_time: tuple[int | None, int] = (None, 0)
        K: np.ndarray | None = None
        pose_stamps: list[int] = []
        pose_values: list[np.ndarray] = []
        connections = image_connections + info_connections + pose_connections + tf_connections
        for connection, log_time, raw in read_messages(reader, connections):
            if id(connection) in image_ids:
                ordinal = same_time[1] + 1 if same_time[0] == log_time else 0
                same_time = (log_time, ordinal)
                index.append((self._header_stamp_ns(raw, connection, log_time), log_time, ordinal))
                continue
            msg = self._deserialize(raw, connection, log_time)
            if id(connection) in tf_ids:
                try:
                    tree.add_message(msg, static=connection.topic == TF_STATIC_TOPIC)
                except TfError as exc:
                    raise BagError(f"{self.path}: {connection.topic}: {exc}") from exc
                continue
            stamp = stamp_to_ns(msg.header.stamp)
            if id(connection) in info_ids:
                if K is None:
                    try:
                        K = camera_info_to_K(msg)
                    except CameraInfoError as exc:
                        raise BagError(f"{self.path}: {connection.topic}: {exc}") from exc
            else:
                try:
                    pose_values.append(pose_to_matrix(msg))
                except PoseMessageError as exc:
                    raise BagError(f"{self.path}: {connection.topic} at {stamp} ns: {exc}") from exc
                pose_stamps.append(stamp)
        if not index:
            raise BagError(f"{self.path}: no messages on image topic {self.image_topic}")
        index.sort(key=lambda entry: entry[0])
        stamps = np.array([stamp for stamp, _, _ in index])
        duplicated = stamps[1:][np.diff(stamps) == 0]
        if duplicated.size:
            raise BagError(
                f"{self.path}: several images on {self.image_topic} have stamp {duplicated[0]} ns"
            )
        return index, K, pose_stamps, pose_values

    def _match_poses(
        self, pose_stamps: list[int], pose_values: list[np.ndarray], tolerance_ns: int
    ) -> tuple[np.ndarray, np.ndarray]:
        count = self.stamps_ns.shape[0]
        poses = np.full((count, 4, 4), np.nan)
        valid = np.zeros(count, dtype=bool)
        if not pose_stamps:
            return poses, valid
        order = np.argsort(pose_stamps, kind="stable")
        stamps = np.asarray(pose_stamps, dtype=np.int64)[order]
        values = np.asarray(pose_values)[order]
        right = np.clip(np.searchsorted(stamps, self.stamps_ns), 0, len(stamps) - 1)
        left = np.clip(right - 1, 0, len(stamps) - 1)
        nearest = np.where(
            np.abs(stamps[left] - self.stamps_ns) <= np.abs(stamps[right] - self.stamps_ns),
            left,
            right,
        )
        valid = np.abs(stamps[nearest] - self.stamps_ns) <= int(tolerance_ns)
        poses[valid] = values[nearest[valid]]
        return poses, valid

    def _ensure_reader(self) -> Reader:
        """The open reader of this process (reopened after a fork, e.g. in DataLoader workers)."""
        if self._reader is None or self._reader_pid != os.getpid():
            self._reader = open_bag(self.path)
            self._reader_pid = os.getpid()
        return self._reader

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` (negative counts from the end) as a writable C-contiguous HxWx3 RGB array."""
        count = len(self)
        index = int(i) + count if int(i) < 0 else int(i)
        if not 0 <= index < count:
            raise IndexError(f"{self.name}: frame index {i} out of range for {count} frames")
        stamp, log_time, ordinal = self._index[index]
        reader = self._ensure_reader()
        connections = [c for c in reader.connections if c.topic == self.image_topic]
        messages = read_messages(reader, connections, start=log_time, stop=log_time + 1)
        for seen, (connection, _, raw) in enumerate(messages):
            if seen == ordinal:
                msg = self._deserialize(raw, connection, log_time)
                try:
                    if self._image_type == COMPRESSED_IMAGE_TYPE:
                        rgb = compressed_to_rgb(msg)
                    else:
                        rgb = image_to_rgb(msg)
                except ImageEncodingError as exc:
                    raise BagError(f"{self.path}: image at {stamp} ns: {exc}") from exc
                return np.require(rgb, requirements=["C_CONTIGUOUS", "WRITEABLE", "OWNDATA"])
        raise BagError(f"{self.path}: image at {stamp} ns vanished from {self.image_topic}")

    def depth(self, i: int) -> None:
        """Bags carry no depth: always None (the index is still range-checked)."""
        if not -len(self) <= int(i) < len(self):
            raise IndexError(f"{self.name}: frame index {i} out of range for {len(self)} frames")
        return None

    def frames(self) -> Iterator[np.ndarray]:
        """All frames in stamp order, decoded one at a time."""
        for index in range(len(self)):
            yield self.frame(index)

    def close(self) -> None:
        """Close the underlying reader (frame() reopens it if called again)."""
        if self._reader is not None and self._reader_pid == os.getpid():
            self._reader.close()
        self._reader = None

    def __enter__(self) -> BagSequence:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_types"]  # the typestore's generated code does not pickle; rebuilt below
        state["_reader"] = None
        state["_reader_pid"] = -1
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._types = rosbags_types()

    def __repr__(self) -> str:
        return (
            f"BagSequence(path={str(self.path)!r}, frames={len(self)}, "
            f"valid_poses={int(self.valid.sum())}, native_unit={self.native_unit!r})"
        )


def read_sequence(path: str | Path, **options: Any) -> BagSequence:
    """Open the bag at ``path`` as a Sequence-like object (options: see BagSequence)."""
    return BagSequence(path, **options)
