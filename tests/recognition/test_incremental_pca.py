"""The transfers' PCA subspaces of large libraries: an incremental PCA spanning what the full SVD spans."""

from __future__ import annotations

import numpy as np
import pytest

from recognition.transfer._base import pca_basis


def _library(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    spectrum = np.geomspace(10.0, 0.01, 20)  # a clear gap after every direction: the subspace is well defined
    return rng.normal(size=(n, 20)) * spectrum @ np.linalg.qr(rng.normal(size=(20, 20)))[0] + rng.normal(size=20)


@pytest.mark.parametrize("d", [3, 10])
def test_the_incremental_basis_spans_the_exact_subspace(d: int) -> None:
    Z = _library(50_000)
    exact_mean, exact = pca_basis(Z, d)
    mean, basis = pca_basis(Z, d, incremental_above=Z.size - 1)
    np.testing.assert_allclose(mean, exact_mean, atol=1e-9)
    np.testing.assert_allclose(basis.T @ basis, np.eye(d), atol=1e-9)
    cosines = np.linalg.svd(exact.T @ basis, compute_uv=False)  # of the principal angles between the two subspaces
    assert cosines.min() > 1 - 1e-5  # principal angles under 4.5 mrad: the truncation of each batch step is approximate
    np.testing.assert_allclose(basis, exact, atol=1e-3)  # and the same signs


def test_small_libraries_keep_the_full_svd() -> None:
    Z = _library(500)
    _, basis = pca_basis(Z, 4)
    _, _, vt = np.linalg.svd(Z - Z.mean(axis=0), full_matrices=False)
    np.testing.assert_allclose(np.abs(basis), np.abs(vt[:4].T), atol=1e-12)
