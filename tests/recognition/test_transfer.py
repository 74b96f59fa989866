"""Transfer methods: formulas, pipeline routing of the target data, sample limits, adaptation gain."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from sklearn.utils.estimator_checks import parametrize_with_checks

from recognition.errors import InsufficientSamplesError, PipelineConfigError, UnknownNameError
from recognition.transfer import (
    TRANSFERS,
    GeodesicFlowKernel,
    NoTransfer,
    PCATransfer,
    SubspaceAlignment,
    TransferComponentAnalysis,
    make_transfer,
)


def shifted_domains(
    seed: int = 0, n_classes: int = 15, ns_per: int = 40, nt_per: int = 5, D: int = 120, latent: int = 8, tilt: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Class-structured Gaussian descriptors; the target lives in a tilted subspace, shifted and shrunk."""
    rng = np.random.default_rng(seed)
    spread = np.linspace(4.0, 1.5, latent)
    centers = rng.normal(size=(n_classes, latent)) * spread
    source_basis = np.linalg.qr(rng.normal(size=(D, latent)))[0]
    target_basis = np.linalg.qr(source_basis + tilt * rng.normal(size=(D, latent)) / np.sqrt(D / latent))[0]
    target_basis *= np.sign(np.sum(target_basis * source_basis, axis=0))

    def sample(n_per: int, basis: np.ndarray, shift: np.ndarray | float, scale: float) -> tuple[np.ndarray, np.ndarray]:
        z = np.repeat(centers, n_per, axis=0) + 0.5 * rng.normal(size=(n_classes * n_per, latent)) * spread
        X = scale * z @ basis.T + shift + 0.3 * rng.normal(size=(len(z), D))
        return X, np.repeat(np.arange(n_classes), n_per)

    Xs, ys = sample(ns_per, source_basis, 0.0, 1.0)
    Xt, yt = sample(nt_per, target_basis, rng.normal(size=D), 0.5)
    return Xs, ys, Xt, yt


ESTIMATORS = [
    NoTransfer(),
    PCATransfer(n_components=2),
    SubspaceAlignment(n_components=2),
    GeodesicFlowKernel(n_components=2),
    TransferComponentAnalysis(n_components=2),
]


@parametrize_with_checks(
    ESTIMATORS,
    expected_failed_checks=lambda est: (
        {} if isinstance(est, NoTransfer | TransferComponentAnalysis) else {"check_fit2d_1sample": "needs d + 1 samples"}
    ),
)
def test_scikit_learn_compatible(estimator, check) -> None:  # type: ignore[no-untyped-def]
    check(estimator)


@pytest.mark.parametrize("name", sorted(TRANSFERS))
def test_pipeline_routes_target_data_to_the_transfer_step(name: str) -> None:
    Xs, ys, Xt, _ = shifted_domains(1)
    params = {} if name == "none" else {"n_components": 8}
    pipe = Pipeline([("transfer", make_transfer(name, **params)), ("classifier", KNeighborsClassifier(1))])
    pipe.fit(Xs, ys, transfer__X_target=Xt)
    manual = make_transfer(name, **params)
    Zs = manual.fit_transform(Xs, ys, X_target=Xt)
    expected = KNeighborsClassifier(1).fit(Zs, ys).predict(manual.transform(Xt))
    np.testing.assert_array_equal(pipe.predict(Xt), expected)
    np.testing.assert_allclose(pipe.named_steps["transfer"].transform(Xt), manual.transform(Xt))


def test_subspace_alignment_formula() -> None:
    Xs, _, Xt, _ = shifted_domains(2)
    sa = SubspaceAlignment(n_components=6, scaling="none").fit(Xs, X_target=Xt)

    def top(X: np.ndarray) -> np.ndarray:
        return np.linalg.svd(X - X.mean(axis=0), full_matrices=False)[2][:6].T

    Ps, Pt = top(Xs), top(Xt)
    # sign conventions of the bases cancel in the source map and show up as column signs of the target map
    signs = np.sign(np.sum(sa.target_basis_ * Pt, axis=0))
    expected_source = (Xs - Xs.mean(axis=0)) @ Ps @ Ps.T @ Pt * signs
    np.testing.assert_allclose(sa.transform_source(Xs), expected_source, atol=1e-9)
    np.testing.assert_allclose(sa.transform(Xt), (Xt - Xt.mean(axis=0)) @ Pt * signs, atol=1e-9)


def test_subspace_alignment_agrees_with_skada() -> None:
    skada = pytest.importorskip("skada")
    Xs, _, Xt, _ = shifted_domains(3)
    ours = SubspaceAlignment(n_components=5, scaling="none").fit(Xs, X_target=Xt)
    X = np.vstack([Xs, Xt])
    domain = np.r_[np.ones(len(Xs)), -np.ones(len(Xt))].astype(int)
    theirs = skada.SubspaceAlignmentAdapter(n_components=5).fit(X, sample_domain=domain)
    ref = theirs.transform(X, sample_domain=domain, allow_source=True)
    mine = np.vstack([ours.transform_source(Xs), ours.transform(Xt)])
    signs = np.sign(np.sum(mine * ref, axis=0))
    np.testing.assert_allclose(mine * signs, ref, atol=1e-8)


def test_tca_solves_the_generalised_eigenproblem_with_mu_on_the_identity() -> None:
    rng = np.random.default_rng(4)
    Xs, Xt = rng.normal(size=(40, 6)), rng.normal(size=(30, 6)) + 1.0
    tca = TransferComponentAnalysis(n_components=3, mu=2.0, scaling="none").fit(Xs, X_target=Xt)
    Z = np.vstack([Xs, Xt])
    n = len(Z)
    K = Z @ Z.T
    e = np.r_[np.full(40, 1 / 40), np.full(30, -1 / 30)]
    H = np.eye(n) - 1.0 / n
    lhs = K @ H @ K @ tca.components_
    rhs = (K @ np.outer(e, e) @ K + 2.0 * np.eye(n)) @ tca.components_ * tca.eigenvalues_
    np.testing.assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * np.abs(lhs).max())
    assert np.all(np.diff(tca.eigenvalues_) <= 0)
    # training samples map to their rows of K W
    np.testing.assert_allclose(tca.transform_source(Xs), (K @ tca.components_)[:40], atol=1e-9)


def mean_discrepancy(Zs: np.ndarray, Zt: np.ndarray) -> float:
    """Squared distance between the domain means relative to the total variance (linear-kernel MMD)."""
    Z = np.vstack([Zs, Zt])
    return float(np.sum((Zs.mean(axis=0) - Zt.mean(axis=0)) ** 2) / np.sum(Z.var(axis=0)))


def test_tca_shrinks_the_domain_discrepancy_and_mu_controls_it() -> None:
    rng = np.random.default_rng(5)
    Xs = rng.normal(size=(80, 10))
    Xt = rng.normal(size=(60, 10))
    Xt[:, 0] += 4.0  # the domains differ along one direction of large variance
    discrepancy = {}
    for mu in (1e-2, 1e6):
        tca = TransferComponentAnalysis(n_components=3, mu=mu, scaling="none").fit(Xs, X_target=Xt)
        discrepancy[mu] = mean_discrepancy(tca.transform_source(Xs), tca.transform(Xt))
    # a huge mu removes the MMD term: kernel PCA, which keeps the shifted direction
    assert discrepancy[1e6] > 0.5
    assert discrepancy[1e-2] < 0.01


def test_pca_is_the_common_subspace_of_both_domains() -> None:
    Xs, _, Xt, _ = shifted_domains(6)
    pca = PCATransfer(n_components=5, scaling="none").fit(Xs, X_target=Xt)
    both = np.vstack([Xs, Xt])
    vt = np.linalg.svd(both - both.mean(axis=0), full_matrices=False)[2][:5]
    np.testing.assert_allclose(pca.components_ @ pca.components_.T, vt.T @ vt, atol=1e-9)
    np.testing.assert_allclose(pca.transform(Xt), pca.transform_source(Xt))


def test_no_transfer_scales_with_source_statistics_only() -> None:
    Xs, _, Xt, _ = shifted_domains(7)
    t = NoTransfer().fit(Xs, X_target=Xt)
    np.testing.assert_allclose(t.transform(Xt), (Xt - Xs.mean(axis=0)) / Xs.std(axis=0))
    per_domain = NoTransfer(scaling="domain").fit(Xs, X_target=Xt)
    np.testing.assert_allclose(per_domain.transform(Xt).mean(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", ["pca", "sa", "gfk"])
def test_subspace_methods_need_d_plus_one_samples_in_each_domain(name: str) -> None:
    Xs, _, Xt, _ = shifted_domains(8)
    with pytest.raises(InsufficientSamplesError, match=r"at least d \+ 1 = 28 target samples, got 10"):
        make_transfer(name, n_components=27).fit(Xs, X_target=Xt[:10])
    with pytest.raises(InsufficientSamplesError, match=r"exceeds the 120 descriptor features"):
        make_transfer(name, n_components=200).fit(Xs, X_target=Xt)


def test_tca_needs_d_plus_one_samples_together() -> None:
    rng = np.random.default_rng(9)
    with pytest.raises(InsufficientSamplesError, match=r"d \+ 1 = 28 samples in source and target together, got 20"):
        TransferComponentAnalysis().fit(rng.normal(size=(10, 40)), X_target=rng.normal(size=(10, 40)))


def test_bad_names_and_parameters_are_typed_errors() -> None:
    with pytest.raises(UnknownNameError, match="gfk"):
        make_transfer("geodesic")
    with pytest.raises(PipelineConfigError):
        make_transfer("gfk", bogus=1)
    with pytest.raises(PipelineConfigError, match="scaling"):
        make_transfer("sa", scaling="minmax").fit(np.eye(40), X_target=np.eye(40))


def test_subspace_methods_lift_cross_domain_accuracy() -> None:
    Xs, ys, Xt, yt = shifted_domains(0)
    accuracy = {}
    for name in TRANSFERS:
        params = {} if name == "none" else {"n_components": 8}
        t = make_transfer(name, **params)
        Zs = t.fit_transform(Xs, ys, X_target=Xt)
        accuracy[name] = KNeighborsClassifier(1).fit(Zs, ys).score(t.transform(Xt), yt)
    assert accuracy["none"] < 0.3
    assert accuracy["gfk"] > accuracy["none"] + 0.4
    assert accuracy["sa"] > accuracy["none"] + 0.4
