"""ROS 2 standard messages of a session, built from plain numpy data and encoded as CDR.

The messages are ``rosbags`` dataclasses of the ROS 2 Humble type store; their schemas are the
ROS 2 message definitions (``ros2msg``) the type store generates, the encoding CDR: the one
pairing that Foxglove's 3D panel, ``ros2 bag play`` and Rerun all read. Nothing here knows of
sessions; :mod:`exploration.viewlog` decides what is sent when.

Frames: ``base`` (robot base), ``flange`` (end effector, ``T_base_ee``), ``skin`` (the skin's
frame, ``T_ee_skin``); metres, newtons, newton metres. Stamps are wall-clock nanoseconds.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache, lru_cache
from typing import Any

import numpy as np

BASE, FLANGE, SKIN = "base", "flange", "skin"

POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32
_UINT32 = 6  # sensor_msgs/PointField.UINT32
_MARKER_SPHERE, _MARKER_ADD = 2, 0  # visualization_msgs/Marker.SPHERE, .ADD


@lru_cache(maxsize=1)
def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@cache
def msgdef(typename: str) -> str:
    """The ROS 2 message definition of ``typename`` with its dependencies, as rosbag2 and MCAP store it."""
    return str(typestore().generate_msgdef(typename, ros_version=2)[0])


def serialize(message: Any, typename: str) -> bytes:
    """CDR (little endian, with its encapsulation header) of one message."""
    return bytes(typestore().serialize_cdr(message, typename))


@dataclass(frozen=True)
class Standard:
    """One standard message: where it goes, its type, the message and its wall-clock log time (ns).

    ``data`` is its CDR when built directly (:func:`force_image_cdr`); ``message`` is then None.
    """

    topic: str
    typename: str
    message: Any
    log_time_ns: int
    data: bytes | None = None

    def cdr(self) -> bytes:
        return self.data if self.data is not None else serialize(self.message, self.typename)


def _types() -> Any:
    return typestore().types


def header(stamp_ns: int, frame_id: str) -> Any:
    t = _types()
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)),
        frame_id=frame_id,
    )


def quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3 x 3 rotation matrix (Shepperd's method: the largest of w, x, y, z first, accurate everywhere).

    Plain arithmetic instead of scipy's Rotation: one call per arm state, where scipy's set-up cost dominates.
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace >= max(m[0, 0], m[1, 1], m[2, 2]):
        w4 = 2.0 * np.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / w4, (m[0, 2] - m[2, 0]) / w4, (m[1, 0] - m[0, 1]) / w4, w4 / 4.0)
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        x4 = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (x4 / 4.0, (m[0, 1] + m[1, 0]) / x4, (m[0, 2] + m[2, 0]) / x4, (m[2, 1] - m[1, 2]) / x4)
    elif m[1, 1] >= m[2, 2]:
        y4 = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / y4, y4 / 4.0, (m[1, 2] + m[2, 1]) / y4, (m[0, 2] - m[2, 0]) / y4)
    else:
        z4 = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = ((m[0, 2] + m[2, 0]) / z4, (m[1, 2] + m[2, 1]) / z4, z4 / 4.0, (m[1, 0] - m[0, 1]) / z4)
    norm = float(np.sqrt(sum(v * v for v in q)))
    x, y, z, w = (float(v) / norm for v in q)
    return (x, y, z, w) if w >= 0 else (-x, -y, -z, -w)


def transform_stamped(T_parent_child: np.ndarray, parent: str, child: str, stamp_ns: int) -> Any:
    t = _types()
    T = np.asarray(T_parent_child, dtype=np.float64)
    x, y, z, w = quaternion(T[:3, :3])
    return t["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_ns, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


def tf_message(transforms: list[Any]) -> Any:
    return _types()["tf2_msgs/msg/TFMessage"](transforms=transforms)


def pose_stamped(T_base_ee: np.ndarray, stamp_ns: int) -> Any:
    t = _types()
    T = np.asarray(T_base_ee, dtype=np.float64)
    x, y, z, w = quaternion(T[:3, :3])
    return t["geometry_msgs/msg/PoseStamped"](
        header=header(stamp_ns, BASE),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


def wrench_stamped(wrench: np.ndarray, stamp_ns: int, frame_id: str = BASE) -> Any:
    """The arm's measured external wrench at the TCP (N, N m), in the frame the arm gives it (base)."""
    t = _types()
    w = np.asarray(wrench, dtype=np.float64).reshape(6)
    vector = t["geometry_msgs/msg/Vector3"]
    return t["geometry_msgs/msg/WrenchStamped"](
        header=header(stamp_ns, frame_id),
        wrench=t["geometry_msgs/msg/Wrench"](
            force=vector(x=float(w[0]), y=float(w[1]), z=float(w[2])), torque=vector(x=float(w[3]), y=float(w[4]), z=float(w[5]))
        ),
    )


def point_cloud2(points: np.ndarray, stamp_ns: int, frame_id: str = BASE, **extra: np.ndarray) -> Any:
    """An unorganised PointCloud2 of float32 x, y, z and one field per ``extra`` (float32, or uint32 for integers).

    float32 as PCL writes PCD files, so a cloud's points read back equal those of its ``cloud.pcd``.
    """
    t = _types()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    names = ["x", "y", "z", *extra]
    integer = [np.issubdtype(np.asarray(v).dtype, np.integer) for v in extra.values()]
    dtypes = [np.float32] * 3 + [np.uint32 if i else np.float32 for i in integer]
    record = np.dtype({"names": names, "formats": dtypes})
    array = np.zeros(len(points), dtype=record)
    array["x"], array["y"], array["z"] = points[:, 0], points[:, 1], points[:, 2]
    for name, values in extra.items():
        array[name] = np.asarray(values).reshape(len(points))
    field = t["sensor_msgs/msg/PointField"]
    offsets = {name: int(spec[1]) for name, spec in (record.fields or {}).items()}
    fields = [
        field(name=name, offset=offsets[name], datatype=_UINT32 if dtype is np.uint32 else _FLOAT32, count=1)
        for name, dtype in zip(names, dtypes, strict=True)
    ]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header(stamp_ns, frame_id),
        height=1,
        width=len(points),
        fields=fields,
        is_bigendian=False,
        point_step=record.itemsize,
        row_step=record.itemsize * len(points),
        data=np.frombuffer(array.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def force_image(norms: np.ndarray, stamp_ns: int, frame_id: str = SKIN) -> Any:
    """The skin's module force norms (N) as a ``32FC1`` image, one pixel per module (row-major, as the modules)."""
    grid = np.ascontiguousarray(np.asarray(norms, dtype="<f4").reshape(6, 6))
    return _types()["sensor_msgs/msg/Image"](
        header=header(stamp_ns, frame_id),
        height=6,
        width=6,
        encoding="32FC1",
        is_bigendian=0,
        step=6 * 4,
        data=np.frombuffer(grid.tobytes(), dtype=np.uint8),
    )


@cache
def _force_image_template() -> tuple[bytes, bytes]:
    """The CDR of a force image around its stamp and pixels: (bytes before the stamp, bytes between stamp and pixels)."""
    empty = serialize(force_image(np.zeros(36), 0), IMAGE)
    # encapsulation header (4 bytes), then the header's stamp (int32 sec, uint32 nanosec), ..., the 36 float32 last
    return empty[:4], empty[12 : len(empty) - 36 * 4]


def force_image_cdr(norms: np.ndarray, stamp_ns: int) -> bytes:
    """:func:`force_image` already serialized: the same bytes, without building the message.

    Every skin frame becomes one image (hundreds a second): a template of the constant fields and the
    stamp and pixels packed into it cost a tenth of building and serializing the message.
    """
    before, between = _force_image_template()
    stamp = struct.pack("<iI", int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000))
    return b"".join((before, stamp, between, np.asarray(norms, dtype="<f4").tobytes()))


def sphere_markers(
    centres: np.ndarray, ids: np.ndarray, namespace: str, rgba: np.ndarray, diameter: float, stamp_ns: int
) -> Any:
    """One sphere marker per centre (base frame, metres); ``rgba`` (N, 4) in 0..1."""
    t = _types()
    marker, color, vector = t["visualization_msgs/msg/Marker"], t["std_msgs/msg/ColorRGBA"], t["geometry_msgs/msg/Vector3"]
    duration = t["builtin_interfaces/msg/Duration"]
    pose, point, quat = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
    markers = []
    for centre, index, c in zip(np.asarray(centres, dtype=np.float64), ids, np.asarray(rgba, dtype=np.float64), strict=True):
        markers.append(
            marker(
                header=header(stamp_ns, BASE),
                ns=namespace,
                id=int(index),
                type=_MARKER_SPHERE,
                action=_MARKER_ADD,
                pose=pose(
                    position=point(x=float(centre[0]), y=float(centre[1]), z=float(centre[2])),
                    orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                ),
                scale=vector(x=diameter, y=diameter, z=diameter),
                color=color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3])),
                lifetime=duration(sec=0, nanosec=0),  # 0: forever
                frame_locked=False,
                points=[],
                colors=[],
                texture_resource="",
                texture=t["sensor_msgs/msg/CompressedImage"](header=header(0, ""), format="", data=np.zeros(0, np.uint8)),
                uv_coordinates=[],
                text="",
                mesh_resource="",
                mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return t["visualization_msgs/msg/MarkerArray"](markers=markers)
