from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition.descriptors import SHOT, DescriptorError, make_descriptor
from recognition.descriptors.shot import enclosing_radius, shot_lrf


def _half_cylinder(n: int = 1500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-np.pi / 2, np.pi / 2, n)
    h = rng.uniform(-0.05, 0.05, n)
    return np.c_[0.03 * np.sin(t), 0.02 * h + h, 0.5 - 0.03 * np.cos(t)] + rng.normal(0, 2e-4, (n, 3))


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_shot_is_unit_norm_and_registered() -> None:
    vector = make_descriptor("shot", normal_radius=0.01).compute(_half_cylinder())
    assert vector.shape == (352,)
    assert np.isclose(np.linalg.norm(vector), 1.0)
    assert (vector >= -1e-12).all()


def test_default_support_encloses_the_cloud() -> None:
    cloud = _half_cylinder()
    radius = enclosing_radius(cloud)
    assert radius >= np.linalg.norm(cloud - cloud.mean(axis=0), axis=1).max()
    np.testing.assert_allclose(SHOT().compute(cloud), SHOT(shot_radius=radius).compute(cloud))
    # A smaller support sees fewer points and changes the descriptor.
    assert not np.allclose(SHOT(shot_radius=0.5 * radius).compute(cloud), SHOT().compute(cloud))


def test_lrf_is_right_handed_and_follows_the_points() -> None:
    cloud = _half_cylinder()
    centre = cloud.mean(axis=0)
    order = np.argsort(np.linalg.norm(cloud - centre, axis=1))
    frame = shot_lrf(centre, cloud[order], enclosing_radius(cloud))
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(frame), 1.0)
    rot = _rotation(3)
    moved = cloud @ rot.T
    frame_moved = shot_lrf(centre @ rot.T, moved[order], enclosing_radius(cloud))
    np.testing.assert_allclose(frame_moved, frame @ rot.T, atol=1e-9)


def test_rotation_invariant_with_a_shape_based_normal_convention() -> None:
    cloud = _half_cylinder()
    rot = _rotation(7)
    moved = cloud @ rot.T + np.array([0.2, -0.4, 1.0])
    shot = SHOT(normal_orientation="centroid")
    np.testing.assert_allclose(shot.compute(moved), shot.compute(cloud), atol=1e-9)
    # PCL's viewpoint convention is not: the same shape in another frame gives another descriptor.
    pcl_like = SHOT(normal_orientation="viewpoint")
    behind = cloud - np.array([0.0, 0.0, 0.55])  # the viewpoint now faces the concave side
    assert np.abs(pcl_like.compute(behind) - pcl_like.compute(cloud)).sum() > 0.1


@pytest.mark.parametrize(
    ("cloud", "params", "message"),
    [
        (np.zeros((0, 3)), {}, "empty"),
        (np.random.default_rng(0).normal(size=(4, 3)), {}, "at least 5"),
        (np.tile([0.1, 0.2, 0.3], (20, 1)), {}, "coincident"),
        (np.outer(np.linspace(0, 1, 30), [1.0, 0.0, 0.5]), {}, "collinear"),
        (np.full((10, 3), np.inf), {}, "non-finite"),
        (np.random.default_rng(0).normal(size=(50, 3)), {"normal_orientation": "inward"}, "orientation"),
        (np.random.default_rng(0).normal(size=(50, 3)), {"shot_radius": -1.0}, "positive"),
        (np.random.default_rng(0).normal(size=(50, 3)), {"shot_radius": 1e-4}, "within the support"),
    ],
)
def test_bad_input_raises(cloud: np.ndarray, params: dict, message: str) -> None:
    with pytest.raises(DescriptorError, match=message):
        SHOT(**params).compute(cloud)


def test_no_finite_normal_is_an_error_not_a_nan_vector() -> None:
    sparse = np.random.default_rng(1).uniform(-1, 1, (30, 3))  # no neighbour within 1 cm
    with pytest.raises(DescriptorError, match="finite normal"):
        SHOT(normal_radius=0.001).compute(sparse)


def test_neighbours_without_a_vote_outside_the_volumes_are_harmless() -> None:
    # A camera view of a box whose LRF puts points in the lowest elevation bin of volume 0: their
    # (zero) elevation vote points one volume below 0. It once made the histogram fail.
    cloud = np.load(Path(__file__).resolve().parents[1] / "fixtures" / "pcl" / "shot_zero_vote_box_view.npy").astype(np.float64)
    vector = SHOT().compute(cloud)
    assert vector.shape == (352,) and np.isfinite(vector).all() and np.isclose(np.linalg.norm(vector), 1.0)
