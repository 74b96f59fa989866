"""Point clouds recorded in ROS bags: ``sensor_msgs/msg/PointCloud2`` from rosbag2 (MCAP or SQLite) and ROS 1 bags.

A lab's RGB-D camera (``/camera/depth/color/points`` of a RealSense, ``/camera/depth/points``
of an Xtion or Kinect) is usually recorded with ``ros2 bag record`` or ``rosbag record``; this
module reads those recordings with the ``rosbags`` library (no ROS installation), using the
message definitions the bag carries (a bag without them is read with the ROS 2 Humble or ROS 1
Noetic types).

A rosbag2 recording is its directory (``metadata.yaml`` beside ``*.mcap`` or ``*.db3``), or one
of its files; a ROS 1 recording is its ``.bag`` file.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import DeviceError

POINT_CLOUD2_TYPES = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")
# sensor_msgs/PointField datatype -> numpy type (the byte order is the message's is_bigendian)
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class BagError(DeviceError):
    """A bag that cannot be read, or lacks what was asked of it (a topic, x/y/z fields)."""


@dataclass(frozen=True)
class BagCloud:
    """One PointCloud2 of a bag: its finite points (metres, the message's frame), frame id and stamp."""

    index: int  # message number on the topic, 0-based
    points: np.ndarray  # (N, 3) float64
    frame_id: str
    stamp_ns: int  # header stamp
    log_time_ns: int  # when the bag recorded it


def _bag_paths(path: Path) -> list[Path]:
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if path.is_file() and path.suffix != ".bag" and (path.parent / "metadata.yaml").is_file():
        return [path.parent]  # a file of a rosbag2 recording: the recording is its directory
    return [path]


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
    reader = AnyReader(_bag_paths(path), default_typestore=get_typestore(store))
    try:
        reader.open()
    except (AnyReaderError, ValueError, KeyError, OSError) as exc:
        raise BagError(f"{path}: not a readable ROS bag ({exc})") from None
    return reader


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic -> message type of every connection in the bag."""
    reader = _open(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def cloud_points(message: Any) -> np.ndarray:
    """The finite x, y, z (float64, metres) of a PointCloud2, whatever its field layout and byte order."""
    fields = {f.name: f for f in message.fields}
    missing = [a for a in "xyz" if a not in fields]
    if missing:
        have = ", ".join(fields) or "none"
        raise BagError(f"PointCloud2 without {'/'.join(missing)} field(s): its fields are {have}")
    order = ">" if message.is_bigendian else "<"
    formats = []
    for axis in "xyz":
        kind = _FIELD_TYPES.get(int(fields[axis].datatype))
        if kind is None or kind[0] != "f":
            raise BagError(f"PointCloud2 field {axis} has datatype {fields[axis].datatype}, not FLOAT32 or FLOAT64")
        formats.append(order + kind)
    n = int(message.width) * int(message.height)
    step, width, row_step = int(message.point_step), int(message.width), int(message.row_step)
    data = np.asarray(message.data, dtype=np.uint8).tobytes()
    if n == 0:
        return np.zeros((0, 3))
    offsets = [int(fields[a].offset) for a in "xyz"]
    end = max(o + np.dtype(f).itemsize for o, f in zip(offsets, formats, strict=True))
    if step < end or len(data) < (n - 1) * step + end:
        raise BagError(f"PointCloud2 of {n} points with point_step {step} holds only {len(data)} bytes")
    record = np.dtype({"names": list("xyz"), "formats": formats, "offsets": offsets, "itemsize": step})
    if message.height > 1 and row_step != step * width:  # rows padded beyond their points: one row at a time
        rows = [np.frombuffer(data[r * row_step : r * row_step + step * width], dtype=record) for r in range(message.height)]
        array = np.concatenate(rows)
    else:
        array = np.frombuffer(data[: n * step], dtype=record)
    points = np.column_stack([array["x"], array["y"], array["z"]]).astype(np.float64)
    return points[np.isfinite(points).all(axis=1)]


def read_bag_clouds(path: str | Path, topic: str) -> Iterator[BagCloud]:
    """Every PointCloud2 on ``topic``, in recording order.

    Raises
    ------
    BagError
        The bag is unreadable, has no ``topic`` (the message lists the topics it has), the topic is not
        PointCloud2, or a message lacks x/y/z (the message names the fields it has).
    """
    path = Path(path)
    reader = _open(path)
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            have = ", ".join(f"{c.topic} ({c.msgtype})" for c in sorted(reader.connections, key=lambda c: c.topic)) or "none"
            raise BagError(f"{path}: no topic {topic}; its topics: {have}")
        kinds = {c.msgtype for c in connections}
        if not kinds <= set(POINT_CLOUD2_TYPES):
            raise BagError(f"{path}: topic {topic} is {', '.join(sorted(kinds))}, not sensor_msgs/msg/PointCloud2")
        for index, (connection, log_time, raw) in enumerate(reader.messages(connections=connections)):
            message: Any = reader.deserialize(raw, connection.msgtype)
            stamp = message.header.stamp
            try:
                points = cloud_points(message)
            except BagError as exc:
                raise BagError(f"{path}: {topic} message {index}: {exc}") from None
            stamp_ns = int(stamp.sec) * 10**9 + int(stamp.nanosec)
            yield BagCloud(index, points, str(message.header.frame_id), stamp_ns, int(log_time))
    finally:
        reader.close()
