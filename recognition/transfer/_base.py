"""Common machinery of the transfer-learning transformers.

Every transfer method is fitted on labelled *source* descriptors (visual) and
unlabelled *target* descriptors (tactile) and maps both into a shared feature
space. In a scikit-learn :class:`~sklearn.pipeline.Pipeline` the target data
travel as a fit parameter::

    pipe = Pipeline([("transfer", GeodesicFlowKernel()), ("classifier", KNeighborsClassifier(1))])
    pipe.fit(X_source, y_source, transfer__X_target=X_target)
    pipe.predict(X_target)

``fit_transform`` returns the mapped *source* samples (what the next step is
trained on) and ``transform`` maps *target-domain* samples (what is recognised
at prediction time); ``transform_source`` maps further source samples. Without
``X_target`` the source doubles as the target and every method reduces to a
plain, domain-agnostic projection, so the estimators also behave as ordinary
scikit-learn transformers.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import ThreadpoolController

from recognition.errors import InsufficientSamplesError, PipelineConfigError

SCALINGS = ("domain", "joint", "source", "none")


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run BLAS/LAPACK on one thread inside the block.

    The matrices here are small (hundreds of samples); OpenBLAS's spinning
    worker threads then cost far more than they save on a busy machine
    (measured in docs/recognition.md). threadpoolctl ships with scikit-learn.
    """
    if getattr(_blas_state, "depth", 0):
        yield  # already limited by an enclosing block
        return
    global _controller
    if _controller is None:
        # Inspecting the loaded libraries costs about a millisecond: do it once per process.
        _controller = ThreadpoolController()
    _blas_state.depth = 1
    try:
        with _controller.limit(limits=1, user_api="blas"):
            yield
    finally:
        _blas_state.depth = 0


_blas_state = threading.local()
_controller: Any = None


def _standard_stats(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation per feature, with constant features given unit scale.

    Descriptor histograms have bins that are always (or in one domain always)
    zero; dividing them by a zero or round-off deviation would turn noise into
    dominant features, so such features are only centred.
    """
    mean = X.mean(axis=0)
    std = X.std(axis=0)
    magnitude = max(float(np.abs(X).max(initial=0.0)), np.finfo(np.float64).tiny)
    std = np.where(std <= 1e-10 * magnitude, 1.0, std)
    return mean, std


class DomainTransfer(TransformerMixin, BaseEstimator):
    """Base of the transfer transformers: validation, per-domain scaling, source/target routing.

    Subclasses implement ``_fit(Zs, Zt)`` on the scaled source and target
    samples and ``_map(Z, domain)`` returning the mapped samples of one domain.

    Parameters of every subclass include ``scaling``:

    ``"domain"``
        each domain z-scored with its own mean and standard deviation (the
        target's statistics come from the unlabelled target data given to
        ``fit``), as in Gong et al.'s GFK protocol;
    ``"joint"``
        one z-score over source and target together;
    ``"source"``
        z-score with the source statistics only (what a source-only model can do);
    ``"none"``
        raw descriptors.
    """

    scaling: str
    #: the method needs at least ``n_components + 1`` samples in each domain (PCA bases of centred data)
    _needs_per_domain_samples = True

    def fit(self, X: Any, y: Any = None, *, X_target: Any = None) -> DomainTransfer:
        """Fit on source samples ``X`` (labels ``y`` unused) and unlabelled target samples ``X_target``.

        Parameters
        ----------
        X : array of shape (n_source, n_features)
            Source-domain descriptors.
        y : ignored
            Source labels; no transfer method here uses them.
        X_target : array of shape (n_target, n_features), optional
            Target-domain descriptors. ``None`` uses the source as target.
        """
        Xs = validate_data(self, X, dtype=np.float64, reset=True)
        if X_target is None:
            Xt = Xs
        else:
            Xt = validate_data(self, X_target, dtype=np.float64, reset=False)
        if self.scaling not in SCALINGS:
            raise PipelineConfigError(f"scaling must be one of {', '.join(SCALINGS)}, got {self.scaling!r}")
        self._check_samples(Xs.shape[0], Xt.shape[0], Xs.shape[1])
        with single_threaded_blas():
            self._fit_scaling(Xs, Xt)
            self._fit(self._scale(Xs, "source"), self._scale(Xt, "target"))
        return self

    def fit_transform(self, X: Any, y: Any = None, *, X_target: Any = None, **_: Any) -> np.ndarray:
        """Fit, then return the mapped source samples (what a classifier is trained on)."""
        return self.fit(X, y, X_target=X_target).transform_source(X)

    def transform(self, X: Any) -> np.ndarray:
        """Map target-domain samples (the samples to recognise)."""
        Z = self._validated(X)
        with single_threaded_blas():
            return self._map(self._scale(Z, "target"), "target")

    def transform_source(self, X: Any) -> np.ndarray:
        """Map source-domain samples."""
        Z = self._validated(X)
        with single_threaded_blas():
            return self._map(self._scale(Z, "source"), "source")

    def standardize(self, X: Any, domain: str) -> np.ndarray:
        """Samples of ``domain`` ("source" or "target") as this transfer scales them before its map."""
        if domain not in ("source", "target"):
            raise PipelineConfigError(f"domain must be 'source' or 'target', got {domain!r}")
        return np.asarray(self._scale(self._validated(X), domain))

    def _validated(self, X: Any) -> np.ndarray:
        check_is_fitted(self)
        n_features = getattr(self, "n_features_in_", None)
        # Fast path for what the pipelines pass (scikit-learn's full validation costs ~1 ms per call).
        if (
            type(X) is np.ndarray
            and X.dtype == np.float64
            and X.ndim == 2
            and X.shape[0] > 0
            and X.shape[1] == n_features
            and np.isfinite(X).all()
        ):
            return X
        return validate_data(self, X, dtype=np.float64, reset=False)

    # -- helpers ---------------------------------------------------------------------------------

    def _limit(self) -> int | None:
        """Subspace dimension the sample counts are checked against (None: no limit)."""
        return getattr(self, "n_components", None)

    def _check_samples(self, n_source: int, n_target: int, n_features: int) -> None:
        d = self._limit()
        if d is None:
            return
        name = type(self).__name__
        if d < 1:
            raise PipelineConfigError(f"{name}: n_components must be >= 1, got {d}")
        if d > n_features:
            raise InsufficientSamplesError(f"{name}: n_components d = {d} exceeds the {n_features} descriptor features")
        if self._needs_per_domain_samples:
            for domain, n in (("source", n_source), ("target", n_target)):
                if n < d + 1:
                    raise InsufficientSamplesError(
                        f"{name} with d = {d} needs at least d + 1 = {d + 1} {domain} samples, got {n}"
                    )
        elif n_source + n_target < d + 1:
            raise InsufficientSamplesError(
                f"{name} with d = {d} needs at least d + 1 = {d + 1} samples in source and target together, "
                f"got {n_source + n_target}"
            )

    def _fit_scaling(self, Xs: np.ndarray, Xt: np.ndarray) -> None:
        n_features = Xs.shape[1]
        zero, one = np.zeros(n_features), np.ones(n_features)
        if self.scaling == "domain":
            self.source_mean_, self.source_scale_ = _standard_stats(Xs)
            self.target_mean_, self.target_scale_ = _standard_stats(Xt)
        elif self.scaling == "joint":
            mean, scale = _standard_stats(np.vstack([Xs, Xt]) if Xt is not Xs else Xs)
            self.source_mean_, self.source_scale_ = mean, scale
            self.target_mean_, self.target_scale_ = mean, scale
        elif self.scaling == "source":
            mean, scale = _standard_stats(Xs)
            self.source_mean_, self.source_scale_ = mean, scale
            self.target_mean_, self.target_scale_ = mean, scale
        else:
            self.source_mean_, self.source_scale_ = zero, one
            self.target_mean_, self.target_scale_ = zero, one

    def _scale(self, X: np.ndarray, domain: str) -> np.ndarray:
        if domain == "source":
            return (X - self.source_mean_) / self.source_scale_
        return (X - self.target_mean_) / self.target_scale_

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


#: Past this many values (rows x features: 2^25 float64 = 256 MB), :func:`pca_basis` fits an incremental PCA
#: in batches of :data:`INCREMENTAL_PCA_BATCH` rows instead of a full SVD, which would hold two more copies of ``Z``.
INCREMENTAL_PCA_VALUES = 2**25
INCREMENTAL_PCA_BATCH = 20_000


def pca_basis(Z: np.ndarray, d: int, *, incremental_above: int = INCREMENTAL_PCA_VALUES) -> tuple[np.ndarray, np.ndarray]:
    """Mean and the first ``d`` principal directions (columns, orthonormal) of the rows of ``Z``.

    The sign of each direction is fixed (largest-magnitude loading positive) so
    that results do not depend on the LAPACK build. A ``Z`` of more than
    ``incremental_above`` values is decomposed by scikit-learn's ``IncrementalPCA``
    (Ross et al. 2008), batch by batch: memory of one batch, not of ``Z`` twice more; its subspace
    is within milliradians of the exact one where the spectrum has a gap (tests/recognition/test_incremental_pca.py).
    """
    if Z.size > incremental_above:
        from sklearn.decomposition import IncrementalPCA  # a quarter of a second to import, for large Z only

        batch = max(INCREMENTAL_PCA_BATCH, d)
        ipca = IncrementalPCA(n_components=d, batch_size=batch).fit(Z)
        mean, basis = ipca.mean_.copy(), ipca.components_.T.copy()
    else:
        mean = Z.mean(axis=0)
        _, _, vt = np.linalg.svd(Z - mean, full_matrices=False)
        basis = vt[:d].T.copy()
    pivot = np.argmax(np.abs(basis), axis=0)
    signs = np.sign(basis[pivot, np.arange(basis.shape[1])])
    signs[signs == 0] = 1.0
    return mean, basis * signs
