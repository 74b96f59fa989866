"""PCD and PLY bodies are measured against their headers: a file that holds less (or more) than it declares is refused."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import read_cloud, write_cloud
from recognition.errors import CloudError
from vtac.cli import main

PCD_HEADER = (
    "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\nTYPE {types}\nCOUNT {counts}\n"
    "WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
)


def pcd_header(n: int, data: str = "ascii", fields: str = "x y z") -> str:
    k = len(fields.split())
    return PCD_HEADER.format(fields=fields, sizes=" ".join(["4"] * k), types=" ".join(["F"] * k), counts=" ".join(["1"] * k),
                             n=n, data=data)


@pytest.fixture
def points() -> np.ndarray:
    return np.random.default_rng(7).uniform(-0.05, 0.05, (100, 3))


def rows(points: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.6f}" for v in p) + "\n" for p in points)


def test_ascii_pcd_claiming_more_points_than_it_holds(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "short.pcd"
    path.write_text(pcd_header(1000) + rows(points))
    with pytest.raises(CloudError, match="declares 1000 points, the body holds 100") as info:
        read_cloud(path)
    assert str(path) in str(info.value)


def test_ascii_pcd_holding_more_points_than_declared(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "long.pcd"
    path.write_text(pcd_header(50) + rows(points))
    with pytest.raises(CloudError, match="declares 50 points, the body holds more"):
        read_cloud(path)


def test_ascii_pcd_with_extra_fields_keeps_x_y_z(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "rgb.pcd"
    body = "".join(f"{i} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n" for i, p in enumerate(points))
    path.write_text(pcd_header(len(points), fields="intensity x y z") + body)
    np.testing.assert_allclose(read_cloud(path).points, points, atol=1e-6)


@pytest.mark.parametrize(("suffix", "cut"), [(".pcd", 1), (".pcd", 600), (".ply", 1), (".ply", 1000)])
def test_truncated_binary_files(tmp_path: Path, points: np.ndarray, suffix: str, cut: int) -> None:
    path = write_cloud(tmp_path / f"c{suffix}", points)
    data = path.read_bytes()
    path.write_bytes(data[:-cut])
    with pytest.raises(CloudError, match="binary body") as info:
        read_cloud(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_binary_files_with_trailing_bytes(tmp_path: Path, points: np.ndarray, suffix: str) -> None:
    path = write_cloud(tmp_path / f"c{suffix}", points)
    path.write_bytes(path.read_bytes() + b"\0" * 12)
    with pytest.raises(CloudError, match="binary body holds"):
        read_cloud(path)


def test_compressed_pcd_cut_or_lying_about_its_size(tmp_path: Path, points: np.ndarray) -> None:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    path = tmp_path / "c.pcd"
    assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=False, compressed=True)
    np.testing.assert_allclose(read_cloud(path).points, points, atol=1e-6)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CloudError, match="compressed body records"):
        read_cloud(path)
    start = data.index(b"binary_compressed\n") + len(b"binary_compressed\n")
    compressed, uncompressed = struct.unpack("<II", data[start : start + 8])
    path.write_bytes(data[:start] + struct.pack("<II", compressed, uncompressed - 12) + data[start + 8 :])
    with pytest.raises(CloudError, match="decompresses to"):
        read_cloud(path)


def test_ascii_ply_cut_in_the_middle(tmp_path: Path, points: np.ndarray) -> None:
    header = "ply\nformat ascii 1.0\nelement vertex 100\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    path = tmp_path / "c.ply"
    path.write_text(header + rows(points))
    np.testing.assert_allclose(read_cloud(path).points, points, atol=1e-6)
    path.write_text(header + rows(points[:60]))
    with pytest.raises(CloudError, match="declares 100 element entries, the body holds 60"):
        read_cloud(path)


def test_binary_ply_mesh_with_faces_reads_its_vertices(tmp_path: Path) -> None:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(0.02, 0.03, 0.04)
    path = tmp_path / "box.ply"
    assert o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=False)
    loaded = read_cloud(path).points
    assert loaded.shape == (8, 3) and np.allclose(loaded.max(axis=0), [0.02, 0.03, 0.04])
    data = path.read_bytes()
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    path.write_bytes(data[: header_end + 50])  # cut inside the vertices
    with pytest.raises(CloudError, match="cut"):
        read_cloud(path)


@pytest.mark.parametrize(
    ("header", "message"),
    [
        (pcd_header(100).replace("WIDTH 100", "WIDTH 10"), "WIDTH x HEIGHT"),
        (pcd_header(100).replace("POINTS 100", "POINTS -1"), "negative"),
        (pcd_header(100).replace("POINTS 100", "POINTS many"), "not an integer"),
        (pcd_header(100).replace("SIZE 4 4 4", "SIZE 4 4"), "3 FIELDS but 2 SIZE"),
        (pcd_header(100).replace("TYPE F F F", "TYPE F F Q"), "not a valid field"),
        (pcd_header(100).replace("DATA ascii", "DATA zipped"), "is not ascii, binary"),
        (pcd_header(100).replace("DATA ascii\n", ""), "no DATA line"),
    ],
)
def test_malformed_pcd_headers(tmp_path: Path, points: np.ndarray, header: str, message: str) -> None:
    path = tmp_path / "bad.pcd"
    path.write_text(header + rows(points))
    with pytest.raises(CloudError, match=message):
        read_cloud(path)


def test_a_directory_is_not_a_cloud(tmp_path: Path) -> None:
    (tmp_path / "d.pcd").mkdir()
    with pytest.raises(CloudError, match="is a directory"):
        read_cloud(tmp_path / "d.pcd")
    with pytest.raises(CloudError, match="is a directory"):
        read_cloud(tmp_path)


def test_describe_of_a_short_pcd_is_one_line(tmp_path: Path, points: np.ndarray, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "short.pcd"
    path.write_text(pcd_header(1000) + rows(points))
    assert main(["describe", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "1000" in err[0] and "100" in err[0]
