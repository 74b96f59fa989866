"""GFK: the closed form against quadrature of the geodesic integral, the theta = 0 limit, the mapping."""

from __future__ import annotations

import numpy as np
import pytest

from recognition.errors import InsufficientSamplesError
from recognition.transfer import GeodesicFlowKernel, geodesic_flow_kernel, kernel_square_root_factor


def random_basis(rng: np.random.Generator, D: int, d: int) -> np.ndarray:
    return np.linalg.qr(rng.normal(size=(D, d)))[0]


def quadrature_gfk(X: np.ndarray, Y: np.ndarray, nodes: int = 64) -> np.ndarray:
    """G = int_0^1 Phi(t) Phi(t)^T dt along the Grassmann geodesic from span(X) to span(Y).

    The geodesic is built independently of the closed form, from the Grassmann
    logarithm (Edelman, Arias, Smith 1998): (I - X X^T) Y (X^T Y)^-1 = U S V^T,
    Theta = arctan(S), Phi(t) = X V cos(t Theta) + U sin(t Theta).
    """
    tangent = (Y - X @ (X.T @ Y)) @ np.linalg.inv(X.T @ Y)
    u, s, vt = np.linalg.svd(tangent, full_matrices=False)
    theta = np.arctan(s)
    t, w = np.polynomial.legendre.leggauss(nodes)
    t, w = 0.5 * (t + 1.0), 0.5 * w
    G = np.zeros((X.shape[0], X.shape[0]))
    for ti, wi in zip(t, w, strict=True):
        phi = X @ vt.T @ np.diag(np.cos(ti * theta)) + u @ np.diag(np.sin(ti * theta))
        G += wi * phi @ phi.T
    return G


def closed_form(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    basis, coupling, theta = geodesic_flow_kernel(X, Y)
    return basis @ coupling @ basis.T, theta


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("D", "d"), [(12, 3), (30, 5), (40, 27)])
def test_closed_form_matches_quadrature_of_the_geodesic_integral(seed: int, D: int, d: int) -> None:
    rng = np.random.default_rng(seed)
    X, Y = random_basis(rng, D, d), random_basis(rng, D, d)
    G, theta = closed_form(X, Y)
    np.testing.assert_allclose(G, quadrature_gfk(X, Y), atol=1e-10)
    assert np.all((theta >= 0) & (theta <= np.pi / 2))
    np.testing.assert_allclose(G, G.T, atol=1e-12)
    assert np.linalg.eigvalsh(G).min() > -1e-12


def test_geodesic_endpoints_are_the_two_subspaces() -> None:
    # The quadrature reference itself must start at span(X) and end at span(Y), or the comparison proves nothing.
    rng = np.random.default_rng(5)
    X, Y = random_basis(rng, 20, 4), random_basis(rng, 20, 4)
    tangent = (Y - X @ (X.T @ Y)) @ np.linalg.inv(X.T @ Y)
    u, s, vt = np.linalg.svd(tangent, full_matrices=False)
    theta = np.arctan(s)
    phi1 = X @ vt.T @ np.diag(np.cos(theta)) + u @ np.diag(np.sin(theta))
    np.testing.assert_allclose(phi1 @ phi1.T, Y @ Y.T, atol=1e-12)
    # Closed form: a (1, 0, 0) path of zero length would give X X^T, not the mean over the flow.
    G, _ = closed_form(X, Y)
    assert np.linalg.norm(G - X @ X.T) > 0.1


def test_identical_subspaces_give_the_projector() -> None:
    rng = np.random.default_rng(3)
    X = random_basis(rng, 25, 6)
    rotation = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    Y = X @ rotation  # same span, different basis and signs
    G, theta = closed_form(X, Y)
    assert np.all(np.isfinite(G))
    np.testing.assert_allclose(theta, 0.0, atol=1e-7)
    np.testing.assert_allclose(G, X @ X.T, atol=1e-12)
    # identity on the subspace, zero on its complement
    v = X @ rng.normal(size=6)
    np.testing.assert_allclose(G @ v, v, atol=1e-12)
    w = rng.normal(size=25)
    w -= X @ (X.T @ w)
    np.testing.assert_allclose(G @ w, 0.0, atol=1e-12)


def test_partly_shared_subspaces_mix_zero_and_nonzero_angles() -> None:
    rng = np.random.default_rng(4)
    shared = random_basis(rng, 30, 8)
    X = shared[:, :5]
    Y = np.linalg.qr(np.hstack([shared[:, :2], rng.normal(size=(30, 3))]))[0]
    G, theta = closed_form(X, Y)
    assert np.sum(theta < 1e-7) == 2
    np.testing.assert_allclose(G, quadrature_gfk(X, Y), atol=1e-10)


def test_tiny_angles_are_continuous_with_the_limit() -> None:
    rng = np.random.default_rng(6)
    X = random_basis(rng, 15, 3)
    direction = rng.normal(size=(15, 3))
    direction -= X @ (X.T @ direction)
    for eps in (1e-4, 1e-7, 1e-9):
        Y = np.linalg.qr(X + eps * direction)[0]
        G, theta = closed_form(X, Y)
        assert np.all(np.isfinite(G))
        assert np.abs(G - X @ X.T).max() < 10 * eps


def test_kernel_does_not_depend_on_the_choice_of_bases() -> None:
    rng = np.random.default_rng(7)
    X, Y = random_basis(rng, 18, 4), random_basis(rng, 18, 4)
    R1, R2 = (np.linalg.qr(rng.normal(size=(4, 4)))[0] for _ in range(2))
    np.testing.assert_allclose(closed_form(X, Y)[0], closed_form(X @ R1, Y @ R2)[0], atol=1e-12)


def test_square_root_factor_reproduces_the_kernel() -> None:
    rng = np.random.default_rng(8)
    basis, coupling, _ = geodesic_flow_kernel(random_basis(rng, 22, 5), random_basis(rng, 22, 5))
    W = kernel_square_root_factor(basis, coupling)
    assert W.shape[1] <= 10
    np.testing.assert_allclose(W @ W.T, basis @ coupling @ basis.T, atol=1e-12)


def test_transformer_maps_to_gfk_inner_products_and_distances() -> None:
    rng = np.random.default_rng(9)
    Xs = rng.normal(size=(60, 20)) @ rng.normal(size=(20, 20))
    Xt = rng.normal(size=(40, 20)) @ rng.normal(size=(20, 20)) + 3.0
    gfk = GeodesicFlowKernel(n_components=4, scaling="none").fit(Xs, X_target=Xt)
    G = gfk.kernel_matrix_
    Zs, Zt = gfk.transform_source(Xs[:5]), gfk.transform(Xt[:5])
    cs, ct = Xs[:5] - gfk.source_center_, Xt[:5] - gfk.target_center_
    np.testing.assert_allclose(Zs @ Zt.T, cs @ G @ ct.T, rtol=1e-9, atol=1e-9)
    diff = cs[0] - ct[1]
    assert np.isclose(np.sum((Zs[0] - Zt[1]) ** 2), diff @ G @ diff)
    # each domain is centred on its own mean
    np.testing.assert_allclose(gfk.target_center_, Xt.mean(axis=0))
    # the bases are the domains' own PCA subspaces
    _, _, vt = np.linalg.svd(Xt - Xt.mean(axis=0))
    np.testing.assert_allclose(gfk.target_basis_ @ gfk.target_basis_.T, vt[:4].T @ vt[:4], atol=1e-10)


def test_needs_d_plus_one_samples_per_domain() -> None:
    rng = np.random.default_rng(10)
    Xs, Xt = rng.normal(size=(100, 40)), rng.normal(size=(27, 40))
    with pytest.raises(InsufficientSamplesError, match=r"d \+ 1 = 28 target samples, got 27"):
        GeodesicFlowKernel().fit(Xs, X_target=Xt)
    with pytest.raises(InsufficientSamplesError, match=r"28 source samples, got 20"):
        GeodesicFlowKernel().fit(Xs[:20], X_target=rng.normal(size=(40, 40)))
    GeodesicFlowKernel().fit(Xs, X_target=rng.normal(size=(28, 40)))  # exactly d + 1 is enough


def test_constant_features_are_guarded() -> None:
    rng = np.random.default_rng(11)
    Xs, Xt = rng.random((50, 30)), rng.random((35, 30))
    Xs[:, :5] = 0.0  # histogram bins that never fire
    Xt[:, 3:9] = 0.25  # constant only in the target
    gfk = GeodesicFlowKernel(n_components=6).fit(Xs, X_target=Xt)
    Z = np.vstack([gfk.transform_source(Xs), gfk.transform(Xt)])
    assert np.all(np.isfinite(Z))
    np.testing.assert_allclose(gfk.target_scale_[3:9], 1.0)
