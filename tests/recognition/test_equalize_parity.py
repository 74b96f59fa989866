"""Equalization against PCL's MLS + VoxelGrid output on the golden fixtures (voxel occupancy IoU)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import load_points
from recognition.equalize import equalize

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "pcl"
NAMES = sorted(p.stem for p in FIXTURES.glob("*.npz"))


def _occupied(points: np.ndarray, leaf: float) -> set[tuple[int, int, int]]:
    return set(map(tuple, np.floor(points / leaf).astype(np.int64).tolist()))


@pytest.mark.parametrize("name", NAMES)
def test_voxel_occupancy_matches_pcl(name: str) -> None:
    cloud = load_points(FIXTURES / f"{name}.xyz")
    with np.load(FIXTURES / f"{name}.npz") as golden:
        pcl = golden["equalized"].astype(np.float64)
        params = {k: float(golden[k]) for k in ("search_radius", "upsampling_step", "upsampling_radius", "leaf")}
    ours = equalize(cloud, polynomial_order=2, **params)
    leaf = params["leaf"]
    a, b = _occupied(ours, leaf), _occupied(pcl, leaf)
    iou = len(a & b) / len(a | b)
    assert iou >= 0.9, f"{name}: IoU {iou:.3f} ({len(a)} voxels vs PCL's {len(b)})"
    # Voxel means agree too (PCL's are area-weighted lattice means; so are ours).
    ours_by_voxel = dict(zip(map(tuple, np.floor(ours / leaf).astype(np.int64).tolist()), ours, strict=True))
    pcl_keys = map(tuple, np.floor(pcl / leaf).astype(np.int64).tolist())
    shared = [np.linalg.norm(ours_by_voxel[k] - p) for k, p in zip(pcl_keys, pcl, strict=True) if k in ours_by_voxel]
    assert np.median(shared) < 0.1 * leaf


@pytest.mark.parametrize("name", [n for n in NAMES if n.startswith("tac")])
def test_small_clouds_are_computed_exactly_as_pcl(name: str) -> None:
    # Below the sample budget every point gets its own fit and PCL's own lattice: near-identical output.
    cloud = load_points(FIXTURES / f"{name}.xyz")
    with np.load(FIXTURES / f"{name}.npz") as golden:
        pcl = golden["equalized"].astype(np.float64)
    ours = equalize(cloud, max_samples=10**7)
    a, b = _occupied(ours, 0.005), _occupied(pcl, 0.005)
    assert len(a & b) / len(a | b) >= 0.98
