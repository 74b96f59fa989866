from __future__ import annotations

import numpy as np
import pytest
from sklearn.pipeline import make_pipeline

from recognition.descriptors import ESF
from recognition.equalize import EqualizationError, Equalizer, equalize, voxel_grid
from recognition.errors import RecognitionError


def _noisy_plane(n: int = 600, z: float = 0.3, noise: float = 1e-3, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.04, 0.04, (n, 2))
    return np.c_[xy, z + rng.normal(0, noise, n)]


def _sphere_cap(n: int = 1500, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -0.3]
    return 0.05 * d + np.array([0.0, 0.0, 0.6])


def test_voxel_grid_is_the_mean_per_origin_anchored_voxel() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(0.0012, 0.0213, (500, 3))  # cells floor(p / leaf), not offset by the minimum
    out = voxel_grid(points, 0.005)
    keys = np.floor(points / 0.005).astype(int)
    expected = {tuple(k): points[(keys == k).all(axis=1)].mean(axis=0) for k in np.unique(keys, axis=0)}
    assert len(out) == len(expected)
    for p in out:
        np.testing.assert_allclose(p, expected[tuple(np.floor(p / 0.005).astype(int))], atol=1e-12)


def test_equalize_flattens_noise_onto_the_surface() -> None:
    cloud = _noisy_plane()
    out = equalize(cloud)
    assert np.std(out[:, 2] - 0.3) < 2.5e-4  # the MLS surface, not the 1 mm noise
    assert np.std(voxel_grid(cloud, 0.005)[:, 2] - 0.3) > 4e-4
    # One point per 5 mm voxel over the 8 cm square, grown by the 5 mm upsampling disc.
    assert 0.8 * (0.09 / 0.005) ** 2 < len(out) < 1.2 * (0.09 / 0.005) ** 2


def test_equalize_keeps_curvature_with_the_quadratic_fit() -> None:
    cap = _sphere_cap()
    radius_error = np.abs(np.linalg.norm(equalize(cap) - [0.0, 0.0, 0.6], axis=1) - 0.05)
    flat_error = np.abs(np.linalg.norm(equalize(cap, polynomial_order=1) - [0.0, 0.0, 0.6], axis=1) - 0.05)
    assert np.median(radius_error) < 1e-3
    assert np.median(flat_error) > 2 * np.median(radius_error)


def test_tactile_grid_is_densified_to_the_voxel_grid() -> None:
    pitch = 0.00833
    i, j = np.meshgrid(np.arange(6), np.arange(6))
    grid = np.c_[i.ravel() * pitch, j.ravel() * pitch, np.full(36, 0.1)]
    out = equalize(grid)
    assert len(out) > 3 * len(grid)  # 8 mm spacing filled to 5 mm voxels
    assert np.abs(out[:, 2] - 0.1).max() < 1e-9


def test_equalizer_is_a_list_transformer() -> None:
    clouds = [_noisy_plane(seed=s) for s in range(2)]
    eq = Equalizer(leaf=0.004)
    assert eq.fit(clouds) is eq
    out = eq.transform(clouds)
    assert isinstance(out, list) and len(out) == 2
    np.testing.assert_allclose(out[1], equalize(clouds[1], leaf=0.004))
    assert eq.get_params()["leaf"] == 0.004
    off = Equalizer(enabled=False).transform(clouds)
    np.testing.assert_array_equal(off[0], clouds[0])
    features = make_pipeline(Equalizer(), ESF(seed=0)).fit_transform(clouds)
    assert features.shape == (2, 640)


def test_collinear_input_gives_a_finite_cloud() -> None:
    line = np.outer(np.linspace(0, 0.05, 40), [1.0, 0.5, 0.0]) + [0.0, 0.0, 0.4]
    out = equalize(line)
    assert len(out) > 0 and np.isfinite(out).all()


@pytest.mark.parametrize(
    ("cloud", "params", "message"),
    [
        (np.zeros((0, 3)), {}, "empty"),
        (np.array([[0.0, 0.0, np.nan]] * 5), {}, "non-finite"),
        (np.zeros((4, 2)), {}, "shape"),
        (np.random.default_rng(0).uniform(-1, 1, (5, 3)), {}, "neighbours"),
        (_noisy_plane(50), {"leaf": 0.0}, "leaf"),
        (_noisy_plane(50), {"polynomial_order": 3}, "polynomial_order"),
        (_noisy_plane(50), {"upsampling_step": 0.01}, "upsampling_step"),
    ],
)
def test_bad_input_raises_a_typed_error(cloud: np.ndarray, params: dict, message: str) -> None:
    with pytest.raises(EqualizationError, match=message) as info:
        equalize(cloud, **params)
    assert isinstance(info.value, RecognitionError)


def test_transform_rejects_a_bare_array() -> None:
    with pytest.raises(EqualizationError, match="list of clouds"):
        Equalizer().transform(_noisy_plane())
