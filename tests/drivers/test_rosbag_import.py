"""``vtac import``: PointCloud2 recordings of the simulated RGB-D camera, in rosbag2 (MCAP, SQLite) and ROS 1 bags."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from drivers.camera.base import _cached_pixel_rays
from drivers.sim.camera import SimCamera, handheld_views
from drivers.sim.catalog import builtin_object
from drivers.sim.world import World
from recognition.clouds import load_points
from vtac.cli import main

TOPIC = "/camera/depth/points"
POSE = (0.55, 0.0, 0.4)


@pytest.fixture(scope="module")
def views() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Three organised camera-frame views (H, W, 3) with NaN where the sensor saw nothing, their poses, the object bounds."""
    world = World(table_height=0.0)
    placed = world.add(builtin_object("small_tape"), POSE[:2], POSE[2])
    camera = SimCamera(world)
    low, high = placed.world_bounds()
    target = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, (high[2] - low[2]) / 2])
    out = []
    for T in handheld_views(3, target, seed=4, distance=(0.6, 0.7)):
        frame = camera.render(T, np.random.default_rng(1))
        organised = _cached_pixel_rays(camera.intrinsics) * frame.depth[..., None]  # NaN depth -> NaN points
        out.append((organised, T, np.array([low, high])))
    return out


def _message(store: Any, organised: np.ndarray, index: int, fields: tuple[str, ...] = ("x", "y", "z")) -> Any:
    """An organised PointCloud2 as RGB-D drivers publish it: float32 fields and a padding rgb word (16-byte points)."""
    t = store.types
    height, width, _ = organised.shape
    record = np.dtype({"names": [*fields, "rgb"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12], "itemsize": 16})
    array = np.zeros(height * width, dtype=record)
    for k, name in enumerate(fields):
        array[name] = organised.reshape(-1, 3)[:, k]
    array["rgb"] = 1.0
    stamp = t["builtin_interfaces/msg/Time"](sec=1_700_000_000 + index, nanosec=0)
    header_type = t["std_msgs/msg/Header"]
    if "seq" in header_type.__dataclass_fields__:  # ROS 1
        header = header_type(seq=index, stamp=stamp, frame_id="camera_depth_optical_frame")
    else:
        header = header_type(stamp=stamp, frame_id="camera_depth_optical_frame")
    point_field = t["sensor_msgs/msg/PointField"]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header, height=height, width=width,
        fields=[point_field(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate([*fields, "rgb"])],
        is_bigendian=False, point_step=16, row_step=16 * width,
        data=np.frombuffer(array.tobytes(), dtype=np.uint8), is_dense=False,
    )  # fmt: skip


def write_bag(path: Path, kind: str, clouds: list[np.ndarray], fields: tuple[str, ...] = ("x", "y", "z")) -> Path:
    """A bag of ``kind`` (``mcap``, ``sqlite3``: rosbag2; ``ros1``) with the clouds on TOPIC and a string on /note."""
    msgtype, note_type = "sensor_msgs/msg/PointCloud2", "std_msgs/msg/String"
    if kind == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        bag = path.with_suffix(".bag")
        with Writer1(bag) as writer:
            connection = writer.add_connection(TOPIC, msgtype, typestore=store)
            note = writer.add_connection("/note", note_type, typestore=store)
            writer.write(note, 1, store.serialize_ros1(store.types[note_type](data="cell 1"), note_type))
            for i, cloud in enumerate(clouds):
                writer.write(connection, 10 + i, store.serialize_ros1(_message(store, cloud, i, fields), msgtype))
        return bag
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connection = writer.add_connection(TOPIC, msgtype, typestore=store)
        note = writer.add_connection("/note", note_type, typestore=store)
        writer.write(note, 1, store.serialize_cdr(store.types[note_type](data="cell 1"), note_type))
        for i, cloud in enumerate(clouds):
            writer.write(connection, 10 + i, store.serialize_cdr(_message(store, cloud, i, fields), msgtype))
    return path


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "ros1"])
def test_every_bag_kind_imports_its_clouds_as_recorded(
    kind: str, views: list, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_bag(tmp_path / "bag", kind, [v[0] for v in views])
    label = tmp_path / "dataset" / "small_tape"
    assert main(["import", str(bag), "--topic", TOPIC, "-o", str(label), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["clouds"] == summary["messages"] == len(views)
    for i, (organised, _, _) in enumerate(views):
        expected = organised.reshape(-1, 3)
        expected = expected[np.isfinite(expected).all(axis=1)].astype(np.float32)
        np.testing.assert_array_equal(load_points(label / f"{i:03d}.pcd").astype(np.float32), expected)


def test_a_file_of_a_rosbag2_recording_names_the_recording(views: list, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", "mcap", [views[0][0]])
    (inner,) = bag.glob("*.mcap")
    assert main(["import", str(inner), "--topic", TOPIC, "-o", str(tmp_path / "d" / "tape"), "--every", "1"]) == 0
    assert (tmp_path / "d" / "tape" / "000.pcd").is_file()


def test_segment_removes_the_table_and_keeps_the_object(views: list, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", "mcap", [v[0] for v in views])
    label = tmp_path / "dataset" / "small_tape"
    assert main(["import", str(bag), "--topic", TOPIC, "-o", str(label), "--segment"]) == 0
    for i, (organised, T, (low, high)) in enumerate(views):
        points = load_points(label / f"{i:03d}.pcd")
        raw = np.isfinite(organised.reshape(-1, 3)).all(axis=1).sum()
        assert 100 < len(points) < raw / 2, "most of a view is table"
        base = points @ T[:3, :3].T + T[:3, 3]
        assert np.mean(base[:, 2] > 0.002) > 0.98, "table points removed"
        inside = np.all((base[:, :2] > low[:2] - 0.01) & (base[:, :2] < high[:2] + 0.01), axis=1)
        assert np.mean(inside) > 0.98, "the object's cluster, nothing else"
        sidecar = json.loads((label / f"{i:03d}.json").read_text())
        up = T[:3, :3] @ np.asarray(sidecar["up"])
        assert up[2] > 0.99, "the removed plane is the table, its normal up"


def test_every_and_max_thin_the_recording(views: list, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "bag", "sqlite3", [v[0] for v in views] * 2)
    label = tmp_path / "d" / "tape"
    assert main(["import", str(bag), "--topic", TOPIC, "-o", str(label), "--every", "2", "--max", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["clouds"] == 2
    second = views[2][0].reshape(-1, 3)
    np.testing.assert_array_equal(load_points(label / "001.pcd").astype(np.float32),
                                  second[np.isfinite(second).all(axis=1)].astype(np.float32))  # fmt: skip
    assert sorted(p.name for p in label.iterdir()) == ["000.pcd", "001.pcd"]


def test_bad_input_is_one_line_exit_2_and_writes_nothing(views: list, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "bag", "mcap", [views[0][0]])
    label = tmp_path / "d" / "tape"

    assert main(["import", str(bag), "--topic", "/camera/points", "-o", str(label)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no topic /camera/points" in err
    assert f"{TOPIC} (sensor_msgs/msg/PointCloud2)" in err and "/note (std_msgs/msg/String)" in err

    assert main(["import", str(bag), "--topic", "/note", "-o", str(label)]) == 2
    assert "std_msgs/msg/String, not sensor_msgs/msg/PointCloud2" in capsys.readouterr().err

    no_xyz = write_bag(tmp_path / "noxyz", "ros1", [views[0][0]], fields=("u", "v", "depth"))
    assert main(["import", str(no_xyz), "--topic", TOPIC, "-o", str(label)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "without x/y/z" in err and "its fields are u, v, depth, rgb" in err
    assert not label.exists() or not any(label.iterdir())

    assert main(["import", str(tmp_path / "missing"), "--topic", TOPIC, "-o", str(label)]) == 2
    assert "no such bag" in capsys.readouterr().err

    (tmp_path / "notabag.bag").write_bytes(b"not a bag at all")
    assert main(["import", str(tmp_path / "notabag.bag"), "--topic", TOPIC, "-o", str(label)]) == 2
    assert "not a readable ROS bag" in capsys.readouterr().err

    # A label that holds clouds is refused without --force, and kept as it was.
    assert main(["import", str(bag), "--topic", TOPIC, "-o", str(label)]) == 0
    before = (label / "000.pcd").read_bytes()
    capsys.readouterr()
    assert main(["import", str(bag), "--topic", TOPIC, "-o", str(label), "--segment"]) == 2
    assert "--force" in capsys.readouterr().err and (label / "000.pcd").read_bytes() == before
