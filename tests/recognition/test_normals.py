from __future__ import annotations

import numpy as np
import pytest

from recognition.normals import NormalError, estimate_normals


def _plane(z: float = 0.5, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    return np.c_[xy, np.full(n, z)]


def _sphere(n: int = 1500) -> np.ndarray:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(n, 3))
    return 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True) + np.array([0.0, 0.0, 0.6])


def test_plane_normals_point_toward_the_viewpoint() -> None:
    normals = estimate_normals(_plane(0.5), radius=0.02, orientation="viewpoint")
    np.testing.assert_allclose(normals, np.tile([0.0, 0.0, -1.0], (400, 1)), atol=1e-9)
    flipped = estimate_normals(_plane(0.5), radius=0.02, orientation="viewpoint", viewpoint=(0, 0, 2.0))
    np.testing.assert_allclose(flipped[:, 2], 1.0, atol=1e-9)


def test_centroid_convention_is_outward_and_frame_independent() -> None:
    sphere = _sphere()
    outward = (sphere - sphere.mean(axis=0)) / 0.05
    normals = estimate_normals(sphere, radius=0.015, orientation="centroid")
    assert (np.einsum("ij,ij->i", normals, outward) > 0.95).all()
    # The same object in another frame (rotated, moved past the viewpoint) keeps its normals.
    angle = 2.5
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1.0]]) @ np.array(
        [[1, 0, 0], [0, -1, 0], [0, 0, -1.0]]
    )
    moved = sphere @ rot.T + np.array([0.3, 0.0, 0.2])
    np.testing.assert_allclose(estimate_normals(moved, 0.015, "centroid"), normals @ rot.T, atol=1e-9)


def test_viewpoint_convention_depends_on_the_frame() -> None:
    # Why the pipelines do not use PCL's convention: the top of an object seen by a camera above
    # it and touched by an arm whose base is below it get opposite normals.
    top = _plane(0.1)
    assert estimate_normals(top, 0.02, "viewpoint")[:, 2].max() < 0  # base frame, origin below: into the object
    assert estimate_normals(top, 0.02, "up")[:, 2].min() > 0


def test_isolated_points_get_nan_normals_like_pcl() -> None:
    cloud = np.vstack([_plane(0.5, 400), [[1.0, 1.0, 1.0], [1.001, 1.0, 1.0]]])
    normals = estimate_normals(cloud, radius=0.02)
    assert np.isnan(normals[-2:]).all()
    assert np.isfinite(normals[:-2]).all()


@pytest.mark.parametrize(("radius", "orientation"), [(0.0, "viewpoint"), (-1.0, "centroid"), (0.01, "sideways")])
def test_bad_arguments_raise(radius: float, orientation: str) -> None:
    with pytest.raises(NormalError):
        estimate_normals(_plane(), radius=radius, orientation=orientation)
