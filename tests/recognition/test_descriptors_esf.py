from __future__ import annotations

import numpy as np
import pytest

from recognition.descriptors import DESCRIPTORS, DescriptorError, make_descriptor
from recognition.descriptors.esf import ESF, grid_cells, occupancy_grid, walk_lines
from recognition.errors import RecognitionError


def _half_cylinder(n: int = 1500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-np.pi / 2, np.pi / 2, n)
    h = rng.uniform(-0.05, 0.05, n)
    return np.c_[0.03 * np.sin(t), h, 0.5 - 0.03 * np.cos(t)] + rng.normal(0, 3e-4, (n, 3))


def _pcl_lci(lut: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple[int, int]:
    """PCL's integer line walk, step by step, as the oracle for the vectorised walk."""
    delta = end - start
    inc = np.where(delta < 0, -1, 1)
    mag = np.abs(delta)
    l, m, n = mag
    if l >= m and l >= n:
        drive, a1, a2 = 0, 1, 2
    elif m >= l and m >= n:
        drive, a1, a2 = 1, 0, 2
    else:
        drive, a1, a2 = 2, 1, 0
    act = start.copy()
    e1, e2 = 2 * mag[a1] - mag[drive], 2 * mag[a2] - mag[drive]
    count = inside = 0
    for _ in range(1, mag[drive]):
        count += 1
        inside += int(lut[act[0] * 4096 + act[1] * 64 + act[2]])
        if e1 > 0:
            act[a1] += inc[a1]
            e1 -= 2 * mag[drive]
        if e2 > 0:
            act[a2] += inc[a2]
            e2 -= 2 * mag[drive]
        e1 += 2 * mag[a1]
        e2 += 2 * mag[a2]
        act[drive] += inc[drive]
    count += 1
    inside += int(lut[act[0] * 4096 + act[1] * 64 + act[2]])
    return inside, count


def test_registry_builds_esf() -> None:
    esf = make_descriptor("esf", seed=4)
    assert isinstance(esf, ESF) and esf.get_params()["seed"] == 4
    assert DESCRIPTORS["esf"].dim == 640
    with pytest.raises(DescriptorError, match="unknown descriptor"):
        make_descriptor("nope")
    with pytest.raises(DescriptorError, match="bad parameters"):
        make_descriptor("esf", colour=1)


def test_cell_rule_is_pcls() -> None:
    values = np.array([-32.0, -0.5, -1e-9, 0.0, 0.2, 1.0, 31.9, 32.0])
    # v < 0: floor(v) + 32; v >= 0: ceil(v) + 31 (so 0.0 maps to 31 and 0.2 to 32).
    np.testing.assert_array_equal(grid_cells(values), [0, 31, 31, 31, 32, 32, 63, 63])


def test_vectorised_walk_matches_pcl_loop() -> None:
    rng = np.random.default_rng(5)
    cells = rng.integers(0, 64, size=(400, 3)).astype(np.int32)
    lut = occupancy_grid(cells[:200])
    starts, ends = cells[200:300], cells[300:400]
    # Include degenerate lines: identical cells and single-axis moves.
    starts = np.vstack([starts, [[10, 10, 10], [10, 10, 10], [0, 63, 5]]]).astype(np.int32)
    ends = np.vstack([ends, [[10, 10, 10], [11, 10, 10], [63, 0, 5]]]).astype(np.int32)
    occupied, visited = walk_lines(lut, starts, ends)
    for i in range(len(starts)):
        assert (occupied[i], visited[i]) == _pcl_lci(lut, starts[i], ends[i])


def test_esf_is_a_seeded_distribution() -> None:
    cloud = _half_cylinder()
    first = ESF(seed=1).compute(cloud)
    again = ESF(seed=1).compute(cloud)
    other = ESF(seed=2).compute(cloud)
    assert first.shape == (640,)
    assert np.isclose(first.sum(), 1.0) and (first >= 0).all()
    np.testing.assert_array_equal(first, again)
    assert 0 < np.abs(first - other).sum() < 0.2  # sampling noise only


def test_esf_is_invariant_to_translation_and_scale() -> None:
    cloud = _half_cylinder()
    moved = (cloud - cloud.mean(axis=0)) * 3.0 + np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(ESF(seed=3).compute(cloud), ESF(seed=3).compute(moved), atol=1e-9)


def test_transform_stacks_clouds() -> None:
    clouds = [_half_cylinder(300, seed=s) for s in range(3)]
    matrix = ESF().fit(clouds).transform(clouds)
    assert matrix.shape == (3, 640)
    np.testing.assert_array_equal(matrix[1], ESF().compute(clouds[1]))


@pytest.mark.parametrize(
    ("cloud", "message"),
    [
        (np.zeros((0, 3)), "empty"),
        (np.zeros((2, 3)) + [0, 0, 1.0], "at least 3"),
        (np.tile([0.1, 0.2, 0.3], (50, 1)), "coincident"),
        (np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 0.5]), "collinear"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, np.nan], [1, 1, 0.0]]), "non-finite"),
        (np.zeros((5, 2)), "shape"),
    ],
)
def test_bad_clouds_raise_typed_errors(cloud: np.ndarray, message: str) -> None:
    with pytest.raises(DescriptorError, match=message) as info:
        ESF().compute(cloud)
    assert isinstance(info.value, RecognitionError)


def test_nearly_collinear_cloud_is_rejected() -> None:
    # Thinner than float32 grid coordinates can resolve: PCL would bin rounding noise.
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 0.1, 200)
    cloud = np.c_[t, 2 * t, np.zeros_like(t)] + rng.normal(0, 1e-9, (200, 3))
    with pytest.raises(DescriptorError, match="collinear"):
        ESF().compute(cloud)


def test_rarely_valid_triangles_end_the_sampling_instead_of_looping() -> None:
    # 600 points on a line and one beside it: under 0.5 % of random triples are triangles, so 20000
    # of them need more draws than the sampler allows (PCL's redraw loop would just keep going).
    line = np.outer(np.linspace(0, 0.1, 600), [1.0, 0.0, 0.0])
    cloud = np.vstack([line, [[0.05, 0.03, 0.0]]])
    with pytest.raises(DescriptorError, match="non-degenerate triangles"):
        ESF().compute(cloud)


def test_few_distinct_positions_still_work() -> None:
    # Many points on three distinct positions: only triples with one point from each are valid.
    cloud = np.repeat(np.array([[0.0, 0.0, 0.5], [0.05, 0.0, 0.5], [0.0, 0.05, 0.5]]), 20, axis=0)
    vector = ESF().compute(cloud)
    assert np.isfinite(vector).all() and np.isclose(vector.sum(), 1.0)


def test_descriptors_clone_like_scikit_learn_estimators() -> None:
    from sklearn.base import clone

    for name in ("esf", "shot", "clue", "concat", "pfh", "fpfh", "si"):
        original = DESCRIPTORS[name]()
        copy = clone(original)
        assert copy.get_params() == original.get_params(), name
        assert copy is not original
