"""Descriptor cache and parallel descriptor computation."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from recognition.cache import DescriptorCache, cloud_digest, default_cache_dir
from recognition.descriptors import make_descriptor
from recognition.descriptors.base import CloudDescriptor, DescriptorError
from recognition.errors import CacheWarning
from recognition.features import compute_descriptors


class Extents(CloudDescriptor):
    """Sorted standard deviations along the principal axes, scaled: a small real descriptor that counts its calls."""

    name = "extents"
    dim = 3
    calls: ClassVar[int] = 0

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale

    def compute(self, points: np.ndarray) -> np.ndarray:
        type(self).calls += 1
        return self.scale * np.sort(np.linalg.svd(points - points.mean(axis=0), compute_uv=False))[::-1] / np.sqrt(len(points))


class Centroid(CloudDescriptor):
    name = "centroid"
    dim = 3

    def compute(self, points: np.ndarray) -> np.ndarray:
        return points.mean(axis=0)


class GridSnap:
    """A real (if crude) equalizer: snap to a grid and keep one point per cell; counts its calls."""

    calls: ClassVar[int] = 0

    def __init__(self, leaf: float = 0.01) -> None:
        self.leaf = leaf

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {"leaf": self.leaf}

    def transform(self, clouds: list[np.ndarray]) -> list[np.ndarray]:
        type(self).calls += len(clouds)
        return [np.unique(np.round(c / self.leaf), axis=0) * self.leaf for c in clouds]


@pytest.fixture
def clouds() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.normal(scale=(0.05, 0.03, 0.01), size=(300 + 10 * i, 3)) for i in range(6)]


@pytest.fixture(autouse=True)
def _reset_counters() -> None:
    Extents.calls = 0
    GridSnap.calls = 0


def test_cache_root_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "vtac"
    assert DescriptorCache().root == tmp_path / "xdg" / "vtac"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "vtac"


def test_digest_depends_on_content_and_shape() -> None:
    points = np.arange(12, dtype=np.float64).reshape(4, 3)
    moved = points.copy()
    moved[2, 1] += 1e-12
    assert cloud_digest(points) == cloud_digest(points.copy())
    assert cloud_digest(points) != cloud_digest(moved)
    assert cloud_digest(points) != cloud_digest(points.reshape(2, 6))
    assert cloud_digest(points.astype(np.float32)) == cloud_digest(points)  # float32 input is promoted


def test_second_run_reads_the_cache(tmp_path: Path, clouds: list[np.ndarray]) -> None:
    cache = DescriptorCache(tmp_path)
    first = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    assert Extents.calls == len(clouds)
    second = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    assert Extents.calls == len(clouds)
    np.testing.assert_array_equal(first, second)
    # a changed parameter is a new namespace
    scaled = compute_descriptors(clouds, {"extents": Extents(scale=2.0)}, cache=cache)["extents"]
    assert Extents.calls == 2 * len(clouds)
    np.testing.assert_allclose(scaled, 2 * first)
    spaces = sorted(p.name for p in (tmp_path / "descriptors").iterdir())
    assert len(spaces) == 2 and all(s.startswith("extents-") for s in spaces)
    assert all((tmp_path / "descriptors" / s / "params.json").is_file() for s in spaces)


def test_no_cache_recomputes_and_writes_nothing(tmp_path: Path, clouds: list[np.ndarray]) -> None:
    compute_descriptors(clouds, {"extents": Extents()}, cache=None)
    compute_descriptors(clouds, {"extents": Extents()}, cache=None)
    assert Extents.calls == 2 * len(clouds)
    assert not any(tmp_path.iterdir())


def test_corrupt_entry_is_a_miss_and_is_rewritten(tmp_path: Path, clouds: list[np.ndarray]) -> None:
    cache = DescriptorCache(tmp_path)
    expected = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    entries = sorted((tmp_path / "descriptors").rglob("*.npy"))
    assert len(entries) == len(clouds)
    entries[0].write_bytes(b"\x93NUMPY garbage")
    with pytest.warns(CacheWarning, match="poisoned or damaged"):
        again = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    assert Extents.calls == len(clouds) + 1
    np.testing.assert_array_equal(again, expected)


def _entry_of(cache: DescriptorCache, cloud: np.ndarray) -> Path:
    namespace = cache.descriptor_namespace("extents", Extents(), None)
    digest = cloud_digest(cloud)
    return namespace / digest[:2] / f"{digest}.npy"


@pytest.mark.parametrize("poison", ["zeros", "flipped byte", "copied from another cloud", "plain npy"])
def test_a_poisoned_entry_is_detected_recomputed_and_reported(
    tmp_path: Path, clouds: list[np.ndarray], poison: str
) -> None:
    cache = DescriptorCache(tmp_path)
    expected = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    target, other = _entry_of(cache, clouds[2]), _entry_of(cache, clouds[3])
    assert np.array_equal(np.load(target), expected[2])  # still a .npy file that np.load reads
    if poison == "zeros":  # the values replaced, the file otherwise as written
        data = bytearray(target.read_bytes())
        start = len(data) - 76 - 3 * 8
        data[start : start + 24] = bytes(24)
        target.write_bytes(bytes(data))
    elif poison == "flipped byte":
        data = bytearray(target.read_bytes())
        data[len(data) - 76 - 5] ^= 0x01
        target.write_bytes(bytes(data))
    elif poison == "copied from another cloud":
        target.write_bytes(other.read_bytes())
    else:
        np.save(target, np.zeros(3))
    with pytest.warns(CacheWarning, match=rf"{target.name}: .*poisoned or damaged.*recomputed"):
        again = compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"]
    assert Extents.calls == len(clouds) + 1  # only the poisoned entry is recomputed
    np.testing.assert_array_equal(again, expected)
    # ... and rewritten: the next run reads it, verified, without a warning
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        np.testing.assert_array_equal(compute_descriptors(clouds, {"extents": Extents()}, cache=cache)["extents"], expected)
    assert Extents.calls == len(clouds) + 1


def test_each_cloud_is_equalized_once_and_the_equalized_cloud_is_cached(tmp_path: Path, clouds: list[np.ndarray]) -> None:
    cache = DescriptorCache(tmp_path)
    both = compute_descriptors(clouds, {"extents": Extents(), "centroid": Centroid()}, GridSnap(), cache=cache)
    assert GridSnap.calls == len(clouds)
    np.testing.assert_allclose(both["centroid"][0], GridSnap().transform([clouds[0]])[0].mean(axis=0))
    # a descriptor not cached yet reuses the cached equalized clouds
    compute_descriptors(clouds, {"extents": Extents(scale=3.0)}, GridSnap(), cache=cache)
    assert GridSnap.calls == len(clouds) + 1  # +1: the direct call above
    # another equalizer setting is another namespace for both
    compute_descriptors(clouds, {"extents": Extents()}, GridSnap(leaf=0.02), cache=cache)
    assert GridSnap.calls == 2 * len(clouds) + 1


def test_parallel_workers_match_serial(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    clouds = [rng.random((400, 3)) * (0.05, 0.08, 0.1) for _ in range(10)]
    esf = make_descriptor("esf", n_triples=2000)
    serial = compute_descriptors(clouds, {"esf": esf}, workers=1)["esf"]
    parallel = compute_descriptors(clouds, {"esf": esf}, workers=2, cache=DescriptorCache(tmp_path))["esf"]
    np.testing.assert_array_equal(serial, parallel)
    assert len(list((tmp_path / "descriptors").rglob("*.npy"))) == len(clouds)


@pytest.mark.parametrize("workers", [1, 2])
def test_descriptor_errors_name_the_cloud(workers: int) -> None:
    rng = np.random.default_rng(2)
    clouds = [rng.random((200, 3)) for _ in range(9)]
    # 2 um off a 3.5 m line: a shape to recognition.cloud_checks, collinear to ESF's float32 grid (ESF is undefined)
    clouds[5] = np.outer(np.linspace(0.0, 2.0, 50), [1.0, 1.0, 1.0]) + rng.normal(scale=2e-6, size=(50, 3))
    names = [f"dataset/mug/{i:03d}.pcd" for i in range(9)]
    with pytest.raises(DescriptorError, match=r"dataset/mug/005\.pcd"):
        compute_descriptors(clouds, {"esf": make_descriptor("esf", n_triples=500)}, workers=workers, names=names)
