from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import list_dataset, load_points
from vtac.cli import main


def test_capture_writes_the_dataset_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "visual"
    assert main(["capture", "--object", "cup_mat", "--views", "4", "--poses", "2", "--seed", "3", "-o", str(out)]) == 0
    entries = list_dataset(out)
    assert [label for label, _ in entries] == ["cup_mat"] * 4
    assert [p.name for _, p in entries] == ["000.pcd", "001.pcd", "002.pcd", "003.pcd"]
    cloud = load_points(entries[0][1])
    assert len(cloud) > 500 and 0.5 < np.median(cloud[:, 2]) < 1.1  # camera frame: z is depth
    err = capsys.readouterr().err
    assert "wrote 4 clouds" in err


def test_capture_in_base_frame_is_reproducible(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["capture", "--object", "mouse", "--views", "2", "--poses", "1", "--frame", "base", "-o", str(out)]) == 0
    first, again = load_points(a / "mouse" / "000.pcd"), load_points(b / "mouse" / "000.pcd")
    assert np.array_equal(first, again)
    assert first[:, 2].max() == pytest.approx(0.032, abs=0.004)  # the mouse's height above the table


def test_objects_lists_the_seeds_fifteen_and_the_procedural_sets(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["objects", "--json"]) == 0
    every = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    rows = [r for r in every if r["set"] == "seed"]
    assert len(rows) == 15 and {"name", "length_m", "width_m", "height_m"} <= set(rows[0])
    assert [sum(r["set"] == f"shapes-{k}" for r in every) for k in "abcd"] == [12, 12, 12, 12]
    assert {r["name"] for r in rows} >= {"cup_mat", "socket_wrench", "allen_key", "small_tape", "mouse"}
    assert main(["objects"]) == 0
    assert "mouse" in capsys.readouterr().out


def test_bad_input_is_one_line_exit_2(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "vtac", "capture", "--object", "teapot", "-o", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "teapot" in result.stderr
    assert main(["capture", "--views", "1", "--poses", "2", "-o", str(tmp_path)]) == 2


def test_capture_a_user_mesh(tmp_path: Path) -> None:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(80.0, 40.0, 15.0)  # millimetres
    mesh.compute_triangle_normals()
    path = tmp_path / "brick.stl"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    out = tmp_path / "visual"
    assert (
        main(["capture", "--object", str(path), "--mesh-scale", "0.001", "--views", "2", "--frame", "base", "-o", str(out)]) == 0
    )
    cloud = load_points(out / "brick" / "000.pcd")
    top = cloud[cloud[:, 2] > 0.01]
    assert len(top) > 200 and np.median(top[:, 2]) == pytest.approx(0.015, abs=0.0015)  # the brick's top, in metres
    assert cloud[:, 2].max() < 0.022


def test_parallel_capture_writes_the_same_dataset(tmp_path: Path) -> None:
    from drivers.sim.camera import capture_dataset
    from vtac.commands.capture import write_view

    objects = {"spanner": None, "small_tape": None}
    serial = capture_dataset(objects, tmp_path / "serial", write_view, n_views=2, n_poses=1, seed=4)
    parallel = capture_dataset(objects, tmp_path / "parallel", write_view, n_views=2, n_poses=1, seed=4, jobs=2)
    assert serial == parallel == 4
    for label in objects:
        for name in ("000.pcd", "001.pcd"):
            assert np.array_equal(
                load_points(tmp_path / "serial" / label / name), load_points(tmp_path / "parallel" / label / name)
            )


def test_capture_writes_the_table_plane_and_camera_beside_each_cloud(tmp_path: Path) -> None:
    from recognition.geometry import read_geometry

    for frame in ("camera", "base"):
        out = tmp_path / frame
        assert main(["capture", "--object", "shapes-a/tower", "--views", "2", "--poses", "1", "--seed", "2",
                     "--frame", frame, "--elevation", "30", "40", "-o", str(out)]) == 0
        cloud_path = out / "tower" / "000.pcd"
        points = load_points(cloud_path)
        geometry = read_geometry(cloud_path)
        assert geometry is not None and geometry.sensor == "camera" and geometry.frame == frame
        up = np.asarray(geometry.up)
        heights = points @ up + geometry.table_offset
        # The tower is 45 mm tall: the points lie between the table and its top, the top face at 45 mm.
        assert heights.min() > -0.003 and np.percentile(heights, 95) == pytest.approx(0.045, abs=0.003)
        if frame == "base":
            assert np.allclose(up, [0.0, 0.0, 1.0], atol=0.02)  # the simulated table is level
            assert geometry.sensor_position is not None and geometry.sensor_position[2] > 0.2
            pose = np.asarray(geometry.sensor_pose)
            assert np.allclose(pose[:3, 3], geometry.sensor_position) and np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3))
            # the camera looks at the object: its optical axis points from its centre toward the points
            toward = points.mean(axis=0) - pose[:3, 3]
            assert pose[:3, 2] @ toward / np.linalg.norm(toward) > 0.95
        else:
            assert geometry.sensor_position == (0.0, 0.0, 0.0) and np.allclose(geometry.sensor_pose, np.eye(4))


def test_capture_takes_object_sets_and_rig_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["capture", "--object", "set:shapes-b", "--views", "1", "--poses", "1", "-o", str(tmp_path / "b")]) == 0
    assert len(list((tmp_path / "b").iterdir())) == 12
    assert main(["capture", "--object", "set:nosuch", "--views", "1", "--poses", "1", "-o", str(tmp_path / "c")]) == 2
    assert "unknown object set" in capsys.readouterr().err
    assert main(["capture", "--object", "mouse", "--elevation", "80", "20", "-o", str(tmp_path / "d")]) == 2
    assert "elevation" in capsys.readouterr().err


def test_a_noisier_sensor_removes_its_table_and_keeps_thin_objects(tmp_path: Path) -> None:
    """At 1.5x the depth noise, far and low, the table's noise must not be taken for a thin object."""
    from recognition.geometry import read_geometry

    out = tmp_path / "noisy"
    assert main(["capture", "--object", "shapes-a/small_plate", "--views", "4", "--poses", "1", "--seed", "4",
                 "--distance", "0.9", "1.1", "--elevation", "30", "45", "--depth-noise", "1.5", "-o", str(out)]) == 0
    for path in sorted((out / "small_plate").glob("*.pcd")):
        points, geometry = load_points(path), read_geometry(path)
        assert geometry is not None
        heights = points @ np.asarray(geometry.up) + geometry.table_offset
        extent = np.ptp(points @ np.linalg.svd(points - points.mean(axis=0))[2][:2].T, axis=0)
        assert extent.max() < 0.12  # the 80 x 60 mm plate, not a patch of table around it
        assert np.percentile(heights, 95) > 0.0025  # its 4 mm top, not the table's noise


def test_jobs_are_capped_to_the_objects(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import concurrent.futures

    from drivers.sim.camera import capture_dataset
    from vtac.commands.capture import write_view

    pools: list[int | None] = []

    class CountingPool(concurrent.futures.ProcessPoolExecutor):
        def __init__(self, max_workers: int | None = None, **kwargs: object) -> None:
            pools.append(max_workers)
            super().__init__(max_workers, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", CountingPool)
    assert capture_dataset({"spanner": None}, tmp_path / "one", write_view, n_views=1, n_poses=1, jobs=300) == 1
    assert pools == []  # one object: captured in this process
    objects = {"spanner": None, "small_tape": None}
    assert capture_dataset(objects, tmp_path / "two", write_view, n_views=1, n_poses=1, jobs=300) == 2
    assert pools == [2]
