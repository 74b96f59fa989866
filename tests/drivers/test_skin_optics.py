"""The optoelectronic module model: physics signs, saturation, exact inverse."""

from __future__ import annotations

import numpy as np

from drivers.skin.optics import FULL_SCALE_NORMAL_N, FULL_SCALE_SHEAR_N, OptoelectronicModel


def full_scale_forces(seed: int, n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(seed)
    forces = np.empty((n, 36, 3))
    forces[..., :2] = rng.uniform(-FULL_SCALE_SHEAR_N, FULL_SCALE_SHEAR_N, (n, 36, 2))
    forces[..., 2] = rng.uniform(-FULL_SCALE_NORMAL_N, 0.0, (n, 36))
    return forces


def test_exact_inverse_on_unsaturated_range() -> None:
    model = OptoelectronicModel.from_seed(7)
    forces = full_scale_forces(0)
    counts = model.force_to_counts(forces, quantize=False)
    assert np.all((counts > 0) & (counts < 4095))
    np.testing.assert_allclose(model.counts_to_force(counts), forces, atol=1e-9)


def test_quantised_inverse_error_is_a_few_millinewtons() -> None:
    model = OptoelectronicModel.from_seed(3)
    forces = full_scale_forces(1)
    error = np.abs(model.counts_to_force(model.force_to_counts(forces)) - forces)
    assert error.max() < 0.05 and error.mean() < 0.01


def test_normal_load_lowers_all_four_shear_splits_pairs() -> None:
    model = OptoelectronicModel.nominal()
    rest = model.rest_counts()
    pressed = np.zeros((36, 3))
    pressed[:, 2] = -5.0
    assert np.all(model.force_to_counts(pressed, quantize=False) < rest)
    sheared = pressed.copy()
    sheared[:, 0] = 2.0  # +x shear: +x pairs (1, 3) compress more, -x pairs (0, 2) less
    delta = model.force_to_counts(sheared, quantize=False) - model.force_to_counts(pressed, quantize=False)
    assert np.all(delta[:, [1, 3]] < 0) and np.all(delta[:, [0, 2]] > 0)
    np.testing.assert_allclose(delta[:, 1], -delta[:, 0], rtol=0.2)


def test_seed_gives_distinct_reproducible_modules_and_saturation() -> None:
    a, b = OptoelectronicModel.from_seed(1), OptoelectronicModel.from_seed(1)
    c = OptoelectronicModel.from_seed(2)
    assert np.array_equal(a.gain, b.gain) and not np.array_equal(a.gain, c.gain)
    assert np.ptp(a.rest_counts()) > 50  # per-module variation is visible at rest
    crushing = np.zeros((36, 3))
    crushing[:, 2] = -100.0
    counts = a.force_to_counts(crushing)
    assert np.all(counts >= 0) and np.all(a.saturated(counts) == (counts.min(axis=1) == 0))
    lifted = np.zeros((36, 3))
    lifted[:, 2] = 200.0  # far beyond full scale in tension: the gap opens, light reaches offset + gain
    assert np.all(a.force_to_counts(lifted) <= 4095)
    assert np.all(np.isfinite(a.counts_to_force(np.full((36, 4), 4095))))
