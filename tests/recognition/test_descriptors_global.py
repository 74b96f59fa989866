"""CLUE, the concatenation and the global PFH / FPFH / spin image of the seed's comparison set."""

from __future__ import annotations

import numpy as np
import pytest

from recognition.descriptors import CLUE, DESCRIPTORS, ESF, FPFH, PFH, SHOT, Concat, DescriptorError, SpinImage, make_descriptor
from recognition.descriptors.clue import clue_from
from recognition.descriptors.pfh import pair_features


def _box_view(n: int = 1200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, 3, n)
    uv = rng.uniform(-0.04, 0.04, (n, 2))
    pts = np.zeros((n, 3))
    pts[faces == 0] = np.c_[uv[faces == 0], np.full((faces == 0).sum(), -0.04)]
    pts[faces == 1] = np.c_[np.full((faces == 1).sum(), -0.04), uv[faces == 1]]
    pts[faces == 2] = np.c_[uv[faces == 2, 0], np.full((faces == 2).sum(), -0.04), uv[faces == 2, 1]]
    return pts + rng.normal(0, 2e-4, pts.shape) + np.array([0.0, 0.0, 0.6])


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


SEED_SET = {"esf": 640, "shot": 352, "clue": 640, "concat": 992, "pfh": 125, "fpfh": 33, "si": 153}


def test_registry_has_the_seed_comparison_set() -> None:
    # Other modules may register more descriptors; the seed's seven are always there.
    assert set(SEED_SET) <= set(DESCRIPTORS)
    assert {name: DESCRIPTORS[name].dim for name in SEED_SET} == SEED_SET
    cloud = _box_view()
    for name in SEED_SET:
        vector = make_descriptor(name).compute(cloud)
        assert vector.shape == (DESCRIPTORS[name].dim,) and np.isfinite(vector).all(), name


def test_clue_is_sigma1_u1_of_the_centred_columns() -> None:
    rng = np.random.default_rng(0)
    esf = rng.dirichlet(np.ones(640))
    shot = rng.random(352)
    shot /= np.linalg.norm(shot)
    columns = np.c_[esf, np.r_[shot, np.zeros(288)]]
    columns -= columns.mean(axis=0)
    u, s, _ = np.linalg.svd(columns, full_matrices=False)
    published = clue_from(esf, shot, scaling="none", shot_weight=1.0)
    np.testing.assert_allclose(np.abs(published), np.abs(s[0] * u[:, 0]), atol=1e-12)
    assert published @ columns[:, 0] > 0  # the sign convention


def test_clue_scaling_decides_which_descriptor_leads() -> None:
    cloud = _box_view()
    esf = ESF().compute(cloud)
    shot = SHOT().compute(cloud)
    esf_c = esf - esf.mean()
    shot_c = np.r_[shot, np.zeros(288)] - shot.sum() / 640

    def cosine(a: np.ndarray, b: np.ndarray) -> float:
        return float(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b))

    as_published = CLUE(scaling="none", shot_weight=1.0).compute(cloud)
    enriched = CLUE().compute(cloud)
    assert cosine(as_published, shot_c) > 0.99  # unscaled, SHOT dominates: CLUE collapses to SHOT
    assert cosine(enriched, esf_c) > 0.95  # ESF leads ...
    assert cosine(enriched, esf_c) < 0.9999  # ... enriched with SHOT
    np.testing.assert_allclose(enriched, clue_from(esf, shot, "unit", 0.7))
    assert {"scaling", "shot_weight", "seed", "normal_orientation", "shot_radius"} <= set(CLUE().get_params())


def test_concat_is_esf_then_shot() -> None:
    cloud = _box_view()
    vector = Concat(seed=3, normal_radius=0.015).compute(cloud)
    np.testing.assert_array_equal(vector[:640], ESF(seed=3).compute(cloud))
    np.testing.assert_allclose(vector[640:], SHOT(normal_radius=0.015).compute(cloud))


def test_pair_features_follow_pcl() -> None:
    z = np.array([[0.0, 0.0, 1.0]])
    # Parallel normals across a flat step: no angle between them.
    f, valid = pair_features(np.zeros((1, 3)), z, np.array([[1.0, 0.0, 0.0]]), z)
    assert valid.all()
    np.testing.assert_allclose(f, [[0.0, 0.0, 0.0]], atol=1e-12)
    # The second normal is closer to the connecting line, so it becomes the source (PCL's swap):
    # d = -x, u = (x + z)/sqrt2, v = y, w = (z - x)/sqrt2, target z: f1 = pi/4, f2 = 0, f3 = -1/sqrt2.
    tilted = np.array([[1.0, 0.0, 1.0]]) / np.sqrt(2)
    f, valid = pair_features(np.zeros((1, 3)), z, np.array([[1.0, 0.0, 0.0]]), tilted)
    assert valid.all()
    np.testing.assert_allclose(f[0], [np.pi / 4, 0.0, -1 / np.sqrt(2)], atol=1e-12)
    # Coincident points are invalid.
    assert not pair_features(np.zeros((1, 3)), z, np.zeros((1, 3)), z)[1].any()


@pytest.mark.parametrize("cls", [PFH, FPFH, SpinImage])
def test_global_variants_are_rotation_invariant_and_normalised(cls: type) -> None:
    cloud = _box_view()
    moved = cloud @ _rotation(2).T + np.array([0.3, 0.1, -0.2])
    descriptor = cls()
    a, b = descriptor.compute(cloud), descriptor.compute(moved)
    np.testing.assert_allclose(a, b, atol=1e-9)
    if cls is FPFH:
        np.testing.assert_allclose(a.reshape(3, 11).sum(axis=1), 100.0)
    elif cls is PFH:
        assert np.isclose(a.sum(), 100.0)
    else:
        assert np.isclose(a.sum(), 1.0)


def test_global_variants_tell_shapes_apart() -> None:
    box = _box_view()
    rng = np.random.default_rng(4)
    d = rng.normal(size=(1200, 3))
    sphere = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    sphere = sphere[sphere[:, 2] < 0] + np.array([0.0, 0.0, 0.6])
    for cls in (PFH, FPFH, SpinImage):
        same = np.abs(cls().compute(_box_view(seed=5)) - cls().compute(box)).sum()
        other = np.abs(cls().compute(sphere) - cls().compute(box)).sum()
        assert other > 2 * same, cls.__name__


@pytest.mark.parametrize("name", ["clue", "concat", "pfh", "fpfh", "si"])
@pytest.mark.parametrize(
    ("cloud", "message"),
    [
        (np.zeros((0, 3)), "empty"),
        (np.full((20, 3), np.nan), "non-finite"),
        (np.tile([0.1, 0.2, 0.3], (20, 1)), "coincident"),
        (np.outer(np.linspace(0, 0.1, 40), [1.0, 1.0, 0.0]), "collinear"),
    ],
)
def test_bad_input_is_a_typed_error(name: str, cloud: np.ndarray, message: str) -> None:
    with pytest.raises(DescriptorError, match=message):
        make_descriptor(name).compute(cloud)


def test_bad_clue_parameters() -> None:
    with pytest.raises(DescriptorError, match="scaling"):
        CLUE(scaling="zscore").compute(_box_view())
    with pytest.raises(DescriptorError, match="shot_weight"):
        CLUE(shot_weight=0.0).compute(_box_view())
