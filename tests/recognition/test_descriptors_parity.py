"""Parity with PCL on committed golden outputs (tests/fixtures/make_pcl_goldens.py made them with pclref)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import load_points
from recognition.descriptors import ESF, SHOT

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "pcl"
NAMES = sorted(p.stem for p in FIXTURES.glob("*.npz"))


def _golden(name: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    with np.load(FIXTURES / f"{name}.npz") as data:
        golden = {key: data[key] for key in data.files}
    return load_points(FIXTURES / f"{name}.xyz"), golden


def test_fixture_set_is_varied() -> None:
    sizes = {name: len(_golden(name)[0]) for name in NAMES}
    assert len(sizes) >= 12
    assert sum(1 for n, s in sizes.items() if n.startswith("cam") and 1000 <= s <= 6000) >= 5
    assert sum(1 for n, s in sizes.items() if n.startswith("tac") and 30 <= s <= 400) >= 5


def test_esf_distance_to_pcl_is_within_pcl_run_to_run_noise() -> None:
    ratios = {}
    for name in NAMES:
        cloud, golden = _golden(name)
        baseline = np.abs(golden["esf_a"] - golden["esf_b"]).sum()
        assert baseline > 0, f"{name}: PCL's two runs are identical (same second?)"
        ours = ESF(seed=0).compute(cloud)
        ours_to_pcl = 0.5 * (np.abs(ours - golden["esf_a"]).sum() + np.abs(ours - golden["esf_b"]).sum())
        ratios[name] = ours_to_pcl / baseline
    assert np.median(list(ratios.values())) <= 1.5, ratios
    assert max(ratios.values()) <= 3.0, ratios


@pytest.mark.parametrize("name", NAMES)
def test_esf_histogram_blocks_match_pcl(name: str) -> None:
    # Finer than the L1 test: the mass of each of the ten histograms (A3/D3/D2 x IN/OUT/MIXED, ratio).
    cloud, golden = _golden(name)
    ours = ESF(seed=1).compute(cloud).reshape(10, 64).sum(axis=1)
    pcl = 0.5 * (golden["esf_a"] + golden["esf_b"]).reshape(10, 64).sum(axis=1)
    spread = np.abs(golden["esf_a"] - golden["esf_b"]).reshape(10, 64).sum(axis=1)
    np.testing.assert_array_less(np.abs(ours - pcl), 3 * spread + 0.01)


@pytest.mark.parametrize("name", NAMES)
def test_shot_with_pcl_conventions_matches_pcl(name: str) -> None:
    cloud, golden = _golden(name)
    pcl = golden["shot"].astype(np.float64)
    if not np.isfinite(pcl).all():
        pytest.skip("PCL's SHOT is not finite on this cloud")
    shot = SHOT(
        shot_radius=float(golden["shot_radius"]),
        normal_radius=float(golden["normal_radius"]),
        normal_orientation="viewpoint",
        viewpoint=(0.0, 0.0, 0.0),
    )
    ours = shot.compute(cloud)
    cosine = ours @ pcl / (np.linalg.norm(ours) * np.linalg.norm(pcl))
    assert cosine >= 0.99, cosine
