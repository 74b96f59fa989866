"""The improved cross-modal pipeline ``tl-cmr-plus``: modality-aware descriptors, then GFK.

What it changes against the seed's TL-CMR (``tl-cmr``: CLUE -> GFK d = 27 -> RBF SVM), each
kept only because it raised cross-modal accuracy on the untuned benchmark (docs/crossmodal.md):

1. **Modality-aware descriptors** (:class:`ModalDescriptor`, registered as ``modal-clue`` and
   ``modal-concat``). Each cloud, after the seed's equalization, is expressed in its up frame
   (:mod:`recognition.modality`: visual clouds from the camera at their origin, tactile clouds
   from the base frame's +z), optionally reduced to what a skin pressing from above could feel,
   and its normals point toward +z of that frame, i.e. toward the sensor in both modalities.
   The sensor is the only modality-specific parameter; it says which frame convention the
   cloud comes in, which the seed's setting gives (source clouds: camera; target: skin).
2. **Fusion** of ESF and SHOT (``fusion``): the seed's CLUE SVD (``"clue"``), or ESF alone.
3. **Metric footprint extents** (length, width in metres) beside the fusion, kept out of the
   transfer (:class:`PlusTransferClassifier`).

Also available, not the default (it tied with the seed's d = 27 on both benchmarks): GFK's
subspace dimension by Gong et al.'s subspace disagreement measure (:func:`sdm_dimension`) with
``n_components="sdm"``.

Modality-specific descriptors need the pipeline to describe source clouds and target clouds
with different descriptor objects. :class:`ModalNamedPipeline` says how
(:meth:`ModalNamedPipeline.make_descriptor`); :func:`train` and :class:`ModalRecognizer`
use it. ``recognition.pipeline.train`` and ``Recognizer.describe`` build one descriptor for
both roles; a ``modal-*`` descriptor without a sensor refuses to describe (it cannot know
the frame) rather than describe one modality as the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone

from recognition.cache import DescriptorCache
from recognition.classifiers import class_scores, classify, make_classifier
from recognition.descriptors import DESCRIPTORS
from recognition.descriptors.base import CloudDescriptor, DescriptorError, as_cloud, finite_or_raise
from recognition.descriptors.clue import clue_from
from recognition.descriptors.esf import ESF
from recognition.descriptors.shot import SHOT
from recognition.equalize import voxel_grid
from recognition.errors import PipelineConfigError
from recognition.features import compute_descriptors
from recognition.modality import SENSORS, dilate_by_modules, estimate_up, rotation_to_z, touchable_mask
from recognition.pipeline import (
    NamedPipeline,
    PipelineConfig,
    Recognizer,
    fit_recognizer,
    make_config,
    make_equalizer,
    pipeline_entry,
    register_pipeline,
)
from recognition.transfer import make_transfer
from recognition.transfer._base import pca_basis, single_threaded_blas

FUSIONS = ("clue", "esf")
ROLES = {"source": "camera", "target": "skin"}


def modal_points(
    points: np.ndarray, sensor: str, *, align: bool = True, touch: bool = False, footprint: float = 0.05,
    depth: float = 0.003, touch_cell: float = 0.005, dilation: float = 0.0, leaf: float = 0.005,
) -> np.ndarray:
    """A cloud in its up frame (``align``), reduced to its touchable part (``touch``); see :mod:`recognition.modality`.

    Without ``align`` the cloud stays in its own frame (``touch`` then needs the skin's frame).
    """
    cloud = as_cloud(points, min_points=3, what="modal")
    if align:
        rotation = rotation_to_z(estimate_up(cloud, sensor))  # type: ignore[arg-type]
        cloud = (cloud - cloud.mean(axis=0)) @ rotation.T
    if touch:
        if not align and sensor != "skin":
            raise DescriptorError("modal: touch simulation needs the up frame (align=True) for camera clouds")
        keep = touchable_mask(cloud, footprint=footprint, depth=depth, cell=touch_cell)
        if keep.sum() >= 10:
            cloud = cloud[keep]
    if dilation > 0 and sensor == "camera":
        if not align:
            raise DescriptorError("modal: module dilation needs the up frame (align=True)")
        # back to the equalized density: the added cells are finer than the equalization's voxels
        cloud = voxel_grid(dilate_by_modules(cloud, radius=dilation, cell=min(0.0025, dilation)), leaf)
    return cloud


def footprint_extents(points_up: np.ndarray) -> np.ndarray:
    """Length and width (m) of an up-frame cloud's footprint: its extents along its principal axes in the x-y plane.

    Unlike ESF (scaled to the farthest point) these are metric, and they are what both
    sensors measure alike of a flat object: the size of its top.
    """
    xy = points_up[:, :2] - points_up[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    projected = xy @ vt.T
    return np.ptp(projected, axis=0)


class ModalDescriptor(CloudDescriptor):
    """ESF and SHOT of a cloud in its up frame, normals toward the sensor, fused to 640 values, then its footprint (2, m).

    Output (642): the fusion (640) followed by :func:`footprint_extents` (length, width in
    metres), which :class:`PlusTransferClassifier` keeps out of the transfer (``extent_dims``).

    Parameters
    ----------
    sensor : {"camera", "skin"} or None
        Frame convention of the clouds this object describes: ``"camera"`` (sensor at the
        origin) or ``"skin"`` (robot base frame, +z up). ``None`` refuses to describe.
    align, touch, footprint, depth, touch_cell, dilation
        See :func:`modal_points` (metres); ``dilation`` (camera clouds only) is the half-width of
        the skin modules' reach beyond the outline (:func:`recognition.modality.dilate_by_modules`).
    fusion : {"clue", "esf"}
        ``"clue"``: :func:`recognition.descriptors.clue.clue_from` with ``scaling`` and
        ``shot_weight``; ``"esf"``: ESF alone.
    seed, normal_radius, shot_radius
        ESF and SHOT parameters.
    """

    name = "modal-clue"
    dim = 642

    def __init__(
        self,
        sensor: str | None = None,
        align: bool = True,
        touch: bool = False,
        footprint: float = 0.05,
        depth: float = 0.003,
        touch_cell: float = 0.005,
        dilation: float = 0.0,
        fusion: str = "clue",
        scaling: str = "unit",
        shot_weight: float = 0.7,
        seed: int | None = 0,
        normal_radius: float = 0.01,
        shot_radius: float | None = None,
    ) -> None:
        self.sensor = sensor
        self.align = align
        self.touch = touch
        self.footprint = footprint
        self.depth = depth
        self.touch_cell = touch_cell
        self.dilation = dilation
        self.fusion = fusion
        self.scaling = scaling
        self.shot_weight = shot_weight
        self.seed = seed
        self.normal_radius = normal_radius
        self.shot_radius = shot_radius

    def _normal_convention(self) -> dict[str, Any]:
        if self.align or self.sensor == "skin":
            return {"normal_orientation": "up"}
        return {"normal_orientation": "viewpoint", "viewpoint": (0.0, 0.0, 0.0)}

    def parts(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ESF (640), SHOT (352) and footprint extents (2, m) of the modality-processed cloud."""
        if self.sensor not in SENSORS:
            raise DescriptorError(
                f"{self.name}: sensor must be one of {', '.join(SENSORS)} (source clouds 'camera', target clouds 'skin'), "
                f"got {self.sensor!r}; describe clouds through recognition.improved (ModalNamedPipeline.make_descriptor)"
            )
        cloud = modal_points(points, self.sensor, align=self.align, touch=self.touch, footprint=self.footprint,
                             depth=self.depth, touch_cell=self.touch_cell, dilation=self.dilation)
        esf = ESF(seed=self.seed).compute(cloud)
        shot = SHOT(shot_radius=self.shot_radius, normal_radius=self.normal_radius, **self._normal_convention()).compute(cloud)
        return esf, shot, footprint_extents(cloud)

    def compute(self, points: np.ndarray) -> np.ndarray:
        if self.fusion not in FUSIONS:
            raise DescriptorError(f"{self.name}: unknown fusion {self.fusion!r}; expected one of {', '.join(FUSIONS)}")
        esf, shot, extents = self.parts(points)
        vector = esf if self.fusion == "esf" else clue_from(esf, shot, self.scaling, self.shot_weight)
        return finite_or_raise(np.concatenate([vector, extents]), self.name)


class ModalConcat(ModalDescriptor):
    """ESF (640), SHOT (352) and the footprint extents (2, m) of the modality-processed cloud (for studies of fusions)."""

    name = "modal-concat"
    dim = 994

    def compute(self, points: np.ndarray) -> np.ndarray:
        esf, shot, extents = self.parts(points)
        return finite_or_raise(np.concatenate([esf, shot, extents]), self.name)


DESCRIPTORS["modal-clue"] = ModalDescriptor
DESCRIPTORS["modal-concat"] = ModalConcat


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
        if len(np.unique(y)) < 2:
            raise PipelineConfigError(f"training needs at least two classes, got {sorted(set(y.tolist()))}")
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


class ModalNamedPipeline(NamedPipeline):
    """A named pipeline whose descriptor depends on the role of the clouds (source: camera, target: skin)."""

    def make_descriptor(self, config: PipelineConfig, role: str) -> Any:
        """The descriptor of ``config`` for ``role`` ("source" or "target")."""
        if role not in ROLES:
            raise PipelineConfigError(f"role must be 'source' or 'target', got {role!r}")
        from recognition.descriptors import make_descriptor

        params = dict(config.descriptor_params)
        if issubclass(DESCRIPTORS.get(config.descriptor, object), ModalDescriptor):
            params["sensor"] = ROLES[role]
        return make_descriptor(config.descriptor, **params)


#: defaults of ``tl-cmr-plus`` (set from the ablation on the tuning benchmark, kept if they hold on the untuned one)
PLUS_DESCRIPTOR_PARAMS: dict[str, Any] = {"align": True, "touch": False, "fusion": "clue"}
# GFK d: SDM and the seed's 27 tie on both benchmarks once the extents are in, so the seed's value stays;
# n_components="sdm" selects Gong et al.'s guideline instead.
PLUS_TRANSFER_PARAMS: dict[str, Any] = {"n_components": 27}

PLUS = register_pipeline(
    ModalNamedPipeline(
        name="tl-cmr-plus",
        summary="equalize -> up frame per modality (normals toward the sensor) -> CLUE + footprint extents -> GFK -> classifier",
        uses_target=True,
        defaults={"descriptor": "modal-clue", "transfer": "gfk", "classifier": "svm-rbf"},
        build_feature_model=build_plus_model,
    )
)


def plus_config(**changes: Any) -> PipelineConfig:
    """The ``tl-cmr-plus`` configuration with its defaults; ``changes`` as :func:`recognition.pipeline.make_config`."""
    descriptor_params = {**PLUS_DESCRIPTOR_PARAMS, **changes.pop("descriptor_params", {})}
    transfer_params = {**PLUS_TRANSFER_PARAMS, **changes.pop("transfer_params", {})}
    return make_config("tl-cmr-plus", descriptor_params=descriptor_params, transfer_params=transfer_params, **changes)


def describe(
    config: PipelineConfig, clouds: Sequence[np.ndarray], role: str, *, workers: int | None = 1,
    cache: DescriptorCache | None = None, progress: bool = False, names: Sequence[str | Path] | None = None,
) -> np.ndarray:
    """Descriptors ``(n, dim)`` of raw clouds in ``role`` ("source": visual, "target": tactile)."""
    entry = pipeline_entry(config.type)
    if isinstance(entry, ModalNamedPipeline):
        descriptor = entry.make_descriptor(config, role)
    else:
        from recognition.pipeline import make_config_descriptor

        descriptor = make_config_descriptor(config)
    name = config.descriptor
    return compute_descriptors(clouds, {name: descriptor}, make_equalizer(config), workers=workers, cache=cache,
                               progress=progress, names=names, description=f"{role} descriptors")[name]


class ModalRecognizer(Recognizer):
    """A :class:`~recognition.pipeline.Recognizer` that describes the clouds it recognises as target clouds."""

    def describe(
        self, clouds: Sequence[np.ndarray], *, workers: int | None = 1, cache: DescriptorCache | None = None,
        progress: bool = False, names: Sequence[str | Path] | None = None, geometries: Sequence[Any] | None = None,
    ) -> np.ndarray:
        # The modal descriptors read frames from the points alone: the geometry sidecars are not theirs to use.
        return describe(self.config, clouds, "target", workers=workers, cache=cache, progress=progress, names=names)


def as_modal(recognizer: Recognizer) -> ModalRecognizer:
    """The same trained model, recognising through role-aware descriptors (e.g. after ``load_model``)."""
    return ModalRecognizer(recognizer.config, recognizer.feature_model, recognizer.X_source, recognizer.y_source,
                           recognizer.X_target)


def train(
    source_clouds: Sequence[np.ndarray], source_labels: Sequence[str], target_clouds: Sequence[np.ndarray] | None = None,
    *, config: PipelineConfig | None = None, workers: int | None = 1, cache: DescriptorCache | None = None,
    progress: bool = False, source_names: Sequence[str | Path] | None = None,
    target_names: Sequence[str | Path] | None = None,
) -> ModalRecognizer:
    """Train a pipeline (default ``tl-cmr-plus``) from clouds, describing each role with its own descriptor."""
    config = config or plus_config()
    if len(source_clouds) != len(source_labels):
        raise PipelineConfigError(f"{len(source_clouds)} source clouds but {len(source_labels)} labels")
    X_source = describe(config, source_clouds, "source", workers=workers, cache=cache, progress=progress, names=source_names)
    X_target = None
    if pipeline_entry(config.type).uses_target and target_clouds is not None and len(target_clouds):
        X_target = describe(config, target_clouds, "target", workers=workers, cache=cache, progress=progress,
                            names=target_names)
    with single_threaded_blas():
        return as_modal(fit_recognizer(config, X_source, source_labels, X_target))
