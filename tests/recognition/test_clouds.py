from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import CLOUD_SUFFIXES, list_dataset, read_cloud, summarize, write_cloud
from recognition.errors import CloudError, DatasetError


@pytest.fixture
def points() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(scale=0.05, size=(257, 3)) + np.array([0.4, -0.1, 0.02])


@pytest.mark.parametrize("suffix", CLOUD_SUFFIXES)
def test_round_trip_every_format(tmp_path: Path, points: np.ndarray, suffix: str) -> None:
    path = write_cloud(tmp_path / f"cloud{suffix}", points)
    loaded = read_cloud(path)
    assert loaded.n_dropped == 0
    assert loaded.points.shape == points.shape
    # open3d stores PCD coordinates as float32 (about 30 nm at 0.5 m); the others keep >= 9 digits.
    atol = 1e-6 if suffix == ".pcd" else 1e-8
    np.testing.assert_allclose(loaded.points, points, rtol=0, atol=atol)
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


def test_non_finite_points_are_dropped_and_counted(tmp_path: Path, points: np.ndarray) -> None:
    bad = points.copy()
    bad[3, 0] = np.nan
    bad[10, 2] = np.inf
    bad[11, 1] = -np.inf
    loaded = read_cloud(write_cloud(tmp_path / "c.npy", bad))
    assert loaded.n_dropped == 3
    assert len(loaded.points) == len(points) - 3
    assert np.isfinite(loaded.points).all()


@pytest.mark.parametrize("suffix", [".pcd", ".ply", ".xyz"])
def test_nan_only_cloud_is_rejected(tmp_path: Path, suffix: str) -> None:
    path = write_cloud(tmp_path / f"nan{suffix}", np.full((5, 3), np.nan))
    with pytest.raises(CloudError, match="empty cloud"):
        read_cloud(path)


def test_text_comments_and_extra_columns(tmp_path: Path) -> None:
    path = tmp_path / "c.xyz"
    path.write_text("# header\n1 2 3 255\n\n4,5,6\n")
    np.testing.assert_array_equal(read_cloud(path).points, [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("bad.xyz", "1 2\n", "expected 'x y z'"),
        ("bad.txt", "a b c\n", "not a number"),
        ("bad.pcd", "hello world\n", "not a PCD"),
        ("bad.ply", "not a ply\n", "not a PLY"),
        ("empty.xyz", "", "empty cloud"),
        ("bad.npy", "garbage", "not a NumPy"),
        ("cloud.obj", "v 1 2 3\n", "unknown cloud format"),
    ],
)
def test_malformed_files_name_the_file(tmp_path: Path, name: str, content: str, message: str) -> None:
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(CloudError, match=message) as info:
        read_cloud(path)
    assert str(path) in str(info.value)


def test_wrong_shape_npy(tmp_path: Path) -> None:
    path = tmp_path / "c.npy"
    np.save(path, np.zeros((4, 2)))
    with pytest.raises(CloudError, match="shape"):
        read_cloud(path)


def test_summary(tmp_path: Path) -> None:
    pts = np.array([[0, 0, 0], [1, 2, 3], [np.nan, 0, 0]], dtype=float)
    summary = summarize(read_cloud(write_cloud(tmp_path / "c.npy", pts)))
    assert summary.points == 2 and summary.dropped == 1
    assert summary.extent == [1, 2, 3]
    assert summary.centroid == [0.5, 1, 1.5]


def test_dataset_listing_sorted(tmp_path: Path, points: np.ndarray) -> None:
    for label in ("mug", "key"):
        for i in (2, 0, 1):
            write_cloud(tmp_path / label / f"{i:03d}.pcd", points)
    (tmp_path / "mug" / ".hidden").write_text("x")
    pairs = list_dataset(tmp_path)
    assert [label for label, _ in pairs] == ["key"] * 3 + ["mug"] * 3
    assert [p.name for _, p in pairs[:3]] == ["000.pcd", "001.pcd", "002.pcd"]


def test_dataset_errors(tmp_path: Path, points: np.ndarray) -> None:
    with pytest.raises(DatasetError, match="no such"):
        list_dataset(tmp_path / "missing")
    with pytest.raises(DatasetError, match="no label folders"):
        list_dataset(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="empty class folder") as info:
        list_dataset(tmp_path)
    assert "empty" in str(info.value)
    write_cloud(tmp_path / "empty" / "a.xyz", points)
    (tmp_path / "empty" / "notes.md").write_text("x")
    with pytest.raises(DatasetError, match="unknown extension"):
        list_dataset(tmp_path)
