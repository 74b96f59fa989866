"""The improved cross-modal pipeline ``tl-cmr-plus``: modality-aware descriptors, then GFK.

What it changes against the seed's TL-CMR (``tl-cmr``: CLUE -> GFK d = 27 -> RBF SVM), each
kept only because it raised cross-modal accuracy on the untuned benchmark (docs/crossmodal.md):

1. **Modality-aware descriptors** (:class:`recognition.descriptors.modal.ModalDescriptor`,
   registered as ``modal-clue`` and ``modal-concat``): each cloud in its up frame, normals toward
   the sensor, the sensor given by the clouds' role (the pipeline is role-aware:
   :meth:`recognition.composition.NamedPipeline.make_descriptor`).
2. **Fusion** of ESF and SHOT (``fusion``): the seed's CLUE SVD (``"clue"``), or ESF alone.
3. **Metric footprint extents** (length, width in metres) beside the fusion, kept out of the
   transfer (:class:`PlusTransferClassifier`).

Also available, not the default (it tied with the seed's d = 27 on both benchmarks): GFK's
subspace dimension by Gong et al.'s subspace disagreement measure (:func:`sdm_dimension`) with
``n_components="sdm"``.

:data:`PLUS` is the entry :mod:`recognition.pipeline` registers; train it as any pipeline
(``recognition.pipeline.train(..., config=plus_config())``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone

from recognition.classifiers import class_scores, classify, make_classifier
from recognition.composition import NamedPipeline, PipelineConfig, check_two_classes
from recognition.descriptors import DESCRIPTORS
from recognition.descriptors.modal import ModalDescriptor
from recognition.errors import PipelineConfigError
from recognition.transfer import make_transfer
from recognition.transfer._base import pca_basis

# -- GFK dimension by the subspace disagreement measure ------------------------------------------


def _principal_sines(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Sines of the principal angles between the column spans of orthonormal A and B, largest angle last."""
    cosines = np.clip(np.linalg.svd(A.T @ B, compute_uv=False), 0.0, 1.0)
    return np.sqrt(1.0 - np.sort(cosines)[::-1] ** 2)


def subspace_disagreement(Zs: np.ndarray, Zt: np.ndarray, max_d: int) -> np.ndarray:
    """Gong et al.'s (2012) D(d) = (sin a_d + sin b_d) / 2 for d = 1..max_d.

    a_d (b_d) is the d-th principal angle between the source (target) PCA subspace and the PCA
    subspace of source and target together, each of dimension d.
    """
    _, Ps = pca_basis(Zs, max_d)
    _, Pt = pca_basis(Zt, max_d)
    _, Pst = pca_basis(np.vstack([Zs, Zt]), max_d)
    values = np.empty(max_d)
    for d in range(1, max_d + 1):
        a = _principal_sines(Ps[:, :d], Pst[:, :d])[-1]
        b = _principal_sines(Pt[:, :d], Pst[:, :d])[-1]
        values[d - 1] = 0.5 * (a + b)
    return values


def sdm_dimension(Zs: np.ndarray, Zt: np.ndarray, *, threshold: float = 0.99, max_d: int | None = None) -> int:
    """GFK subspace dimension by the subspace disagreement measure: the largest d before D(d) reaches ``threshold``.

    Gong et al. choose d* = min{d : D(d) = 1}: beyond it the two subspaces have a direction
    the other lacks entirely and the geodesic between them stops carrying shared structure.
    ``max_d`` defaults to the largest d both domains allow (n - 1 samples of centred data).
    """
    limit = min(len(Zs) - 1, len(Zt) - 1, Zs.shape[1])
    max_d = limit if max_d is None else min(max_d, limit)
    if max_d < 1:
        raise PipelineConfigError("sdm_dimension needs at least two samples per domain")
    values = subspace_disagreement(Zs, Zt, max_d)
    reached = np.flatnonzero(values >= threshold)
    if len(reached) == 0:
        return max_d
    return max(1, int(reached[0]))  # d* - 1 in 1-based terms: the last dimension before full disagreement


class PlusTransferClassifier(ClassifierMixin, BaseEstimator):
    """Transfer then classifier, with the transfer's dimension optionally chosen by SDM at fit time.

    Parameters
    ----------
    transfer : str
        Registry name in :mod:`recognition.transfer`.
    transfer_params : dict
        Its parameters; ``n_components="sdm"`` chooses d by :func:`sdm_dimension` on the
        scaled source and target descriptors (deterministic, so a model file refits it).
    sdm_threshold, sdm_max_d
        Parameters of :func:`sdm_dimension`.
    classifier, classifier_params
        Registry name and parameters in :mod:`recognition.classifiers`.
    """

    def __init__(
        self, transfer: str = "gfk", transfer_params: dict[str, Any] | None = None, sdm_threshold: float = 0.99,
        sdm_max_d: int | None = 60, classifier: str = "svm-rbf", classifier_params: dict[str, Any] | None = None,
        extent_dims: int = 0, extent_weight: float = 1.0,
    ) -> None:
        self.transfer = transfer
        self.transfer_params = transfer_params
        self.sdm_threshold = sdm_threshold
        self.sdm_max_d = sdm_max_d
        self.classifier = classifier
        self.classifier_params = classifier_params
        self.extent_dims = extent_dims
        self.extent_weight = extent_weight

    def _split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = self.extent_dims
        return (X[:, : X.shape[1] - k], X[:, X.shape[1] - k :]) if k else (X, X[:, :0])

    def _features(self, Z: np.ndarray, E: np.ndarray) -> np.ndarray:
        if not self.extent_dims:
            return Z
        # Metric sizes mean the same in both domains: one z-score (the source's) for both, then a weight
        # relative to the typical norm of the mapped descriptors so that it does not depend on their dimension.
        return np.hstack([Z, (self.extent_weight * self.mapped_norm_) * (E - self.extent_mean_) / self.extent_scale_])

    def _map_target(self, X: np.ndarray) -> np.ndarray:
        D, E = self._split(np.asarray(X, dtype=np.float64))
        return self._features(self.transfer_.transform(D), E)

    def fit(self, X: np.ndarray, y: np.ndarray, X_target: np.ndarray | None = None) -> PlusTransferClassifier:
        y = np.asarray(y)
        check_two_classes(y)
        X, extents = self._split(np.asarray(X, dtype=np.float64))
        if X_target is not None:
            X_target = self._split(np.asarray(X_target, dtype=np.float64))[0]
        params = dict(self.transfer_params or {})
        Xt = X if X_target is None else X_target
        if params.get("n_components") == "sdm":
            probe = make_transfer(self.transfer, **{**params, "n_components": 1})
            probe._fit_scaling(X, Xt)
            params["n_components"] = sdm_dimension(
                probe._scale(X, "source"), probe._scale(Xt, "target"), threshold=self.sdm_threshold, max_d=self.sdm_max_d
            )
        self.n_components_ = params.get("n_components")
        self.transfer_ = make_transfer(self.transfer, **params)
        mapped = self.transfer_.fit_transform(X, y, X_target=X_target)
        self.mapped_norm_ = float(np.sqrt((mapped**2).sum(axis=1).mean()))
        self.extent_mean_ = extents.mean(axis=0)
        scale = extents.std(axis=0)
        self.extent_scale_ = np.where(scale > 0, scale, 1.0)
        features = self._features(mapped, extents)
        self.classifier_ = clone(make_classifier(self.classifier, **(self.classifier_params or {}))).fit(features, y)
        self.classes_ = self.classifier_.classes_
        return self

    def map_source(self, X: np.ndarray) -> np.ndarray:
        """What the classifier sees of source-domain samples (the calibration of :mod:`recognition.confidence`)."""
        D, E = self._split(np.asarray(X, dtype=np.float64))
        return self._features(self.transfer_.transform_source(D), E)

    def map_target(self, X: np.ndarray) -> np.ndarray:
        """What the classifier sees of target-domain samples."""
        return self._map_target(X)

    def standardize_source(self, X: np.ndarray) -> np.ndarray:
        """Source-domain descriptors as scaled before the transfer's map, extents z-scored (the unknown score's space)."""
        return self._standardized(X, "source")

    def standardize_target(self, X: np.ndarray) -> np.ndarray:
        """Target-domain descriptors as scaled before the transfer's map, extents z-scored."""
        return self._standardized(X, "target")

    def _standardized(self, X: np.ndarray, domain: str) -> np.ndarray:
        D, E = self._split(np.asarray(X, dtype=np.float64))
        return np.hstack([self.transfer_.standardize(D, domain), (E - self.extent_mean_) / self.extent_scale_])

    def predict(self, X: np.ndarray) -> np.ndarray:
        return classify(self.classifier_, self._map_target(X))[0]

    def scores(self, X: np.ndarray) -> np.ndarray:
        return class_scores(self.classifier_, self._map_target(X))

    def predict_with_scores(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return classify(self.classifier_, self._map_target(X))


def build_plus_model(config: PipelineConfig) -> PlusTransferClassifier:
    """Feature model of ``tl-cmr-plus`` from its configuration (what model files rebuild)."""
    params = dict(config.transfer_params)
    own = {key: params.pop(key) for key in ("sdm_threshold", "sdm_max_d", "extent_weight") if key in params}
    if config.transfer != "none":
        # the same d as plus_config(): a configuration without n_components (vtac train, make_config) is tl-cmr-plus as documented
        params.setdefault("n_components", PLUS_TRANSFER_PARAMS["n_components"])
    extent_dims = 2 if issubclass(DESCRIPTORS.get(config.descriptor, object), ModalDescriptor) else 0
    return PlusTransferClassifier(config.transfer, params, classifier=config.classifier,
                                  classifier_params=dict(config.classifier_params), extent_dims=extent_dims, **own)


#: defaults of ``tl-cmr-plus`` (set from the ablation on the tuning benchmark, kept if they hold on the untuned one)
PLUS_DESCRIPTOR_PARAMS: dict[str, Any] = {"align": True, "touch": False, "fusion": "clue"}
# GFK d: SDM and the seed's 27 tie on both benchmarks once the extents are in, so the seed's value stays;
# n_components="sdm" selects Gong et al.'s guideline instead.
PLUS_TRANSFER_PARAMS: dict[str, Any] = {"n_components": 27}

PLUS = NamedPipeline(
    name="tl-cmr-plus",
    summary="equalize -> up frame per modality (normals toward the sensor) -> CLUE + footprint extents -> GFK -> classifier",
    uses_target=True,
    defaults={"descriptor": "modal-clue", "transfer": "gfk", "classifier": "svm-rbf"},
    build_feature_model=build_plus_model,
    role_aware=True,
)


def plus_config(**changes: Any) -> PipelineConfig:
    """The ``tl-cmr-plus`` configuration with its defaults; ``changes`` as :func:`recognition.pipeline.make_config`."""
    descriptor_params = {**PLUS_DESCRIPTOR_PARAMS, **changes.pop("descriptor_params", {})}
    transfer_params = {**PLUS_TRANSFER_PARAMS, **changes.pop("transfer_params", {})}
    return PLUS.make_config(descriptor_params=descriptor_params, transfer_params=transfer_params, **changes)
