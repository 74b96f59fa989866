"""The registry of named pipelines, and the trained :class:`Recognizer`.

A pipeline is equalize -> descriptor -> feature model, where the feature model maps
descriptors to labels (:mod:`recognition.composition`: how an entry composes its parts).
:data:`PIPELINES` holds every named pipeline:

``cmr``
    cross-modal recognition, trained on the source (visual) clouds only:
    source z-score -> classifier.
``tl-cmr``
    transfer-learning CMR: transfer (fitted on labelled source and unlabelled
    target descriptors) -> classifier.
``touch-bridge``, ``touch-bridge-gfk``
    visual clouds explored virtually by the cell's skin (:mod:`recognition.bridge`).
``tl-cmr-plus``
    modality-aware descriptors, then GFK (:mod:`recognition.improved`).

The seed's two are declared here; the project's in their own modules, registered below. A new
pipeline is one more :class:`~recognition.composition.NamedPipeline` passed to
:func:`register_pipeline`; training, model files, ``vtac train`` and ``vtac evaluate`` pick it up by name.

Training in memory::

    from recognition.pipeline import make_config, train
    recognizer = train(visual_clouds, visual_labels, tactile_clouds, config=make_config("tl-cmr"))
    recognizer.predict(new_tactile_clouds).labels
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recognition.anytime import STRATEGIES, partial_descriptors
from recognition.bridge import BRIDGE, BRIDGE_GFK
from recognition.cache import DescriptorCache
from recognition.classifiers import min_training_samples
from recognition.composition import (
    FeatureModel,
    NamedPipeline,
    PipelineConfig,
    build_transfer_classifier,
    make_equalizer,
)
from recognition.confidence import ConfidenceModel
from recognition.errors import InsufficientSamplesError, PipelineConfigError, RecognitionWarning, UnknownNameError
from recognition.features import compute_descriptors
from recognition.improved import PLUS
from recognition.transfer._base import single_threaded_blas

#: the seed's descriptors, what ``all`` means in evaluations
SEED_DESCRIPTORS = ("esf", "shot", "clue")

PIPELINES: dict[str, NamedPipeline] = {}


def register_pipeline(entry: NamedPipeline) -> NamedPipeline:
    """Add (or replace) a named pipeline."""
    PIPELINES[entry.name] = entry
    return entry


CMR = register_pipeline(
    NamedPipeline(
        name="cmr",
        summary="equalize -> descriptor -> classifier, trained on source clouds only",
        uses_target=False,
        defaults={"descriptor": "clue", "transfer": "none", "classifier": "5nn"},
        build_feature_model=build_transfer_classifier,
        transfers=("none",),
    )
)
TL_CMR = register_pipeline(
    NamedPipeline(
        name="tl-cmr",
        summary="equalize -> descriptor -> transfer (source + unlabelled target) -> classifier",
        uses_target=True,
        defaults={"descriptor": "clue", "transfer": "gfk", "classifier": "svm-rbf"},
        build_feature_model=build_transfer_classifier,
    )
)
for _entry in (BRIDGE, BRIDGE_GFK, PLUS):
    register_pipeline(_entry)


def pipeline_entry(name: str) -> NamedPipeline:
    key = name.strip().lower()
    if key not in PIPELINES:
        raise UnknownNameError(f"unknown pipeline {name!r}; choose from {', '.join(PIPELINES)}")
    return PIPELINES[key]


def make_config(
    pipeline: str = "tl-cmr",
    *,
    descriptor: str | None = None,
    transfer: str | None = None,
    classifier: str | None = None,
    equalize: bool = True,
    check_descriptor: bool = True,
    **params: dict[str, Any],
) -> PipelineConfig:
    """Configuration of a named pipeline; parts left ``None`` take the pipeline's defaults.

    Names are canonicalised and validated; ``params`` may hold
    ``equalizer_params``, ``descriptor_params``, ``transfer_params``, ``classifier_params``.
    ``check_descriptor=False`` accepts a descriptor name that is not registered
    (descriptors computed elsewhere, e.g. in an evaluation of given arrays).
    """
    return pipeline_entry(pipeline).make_config(
        descriptor=descriptor, transfer=transfer, classifier=classifier, equalize=equalize,
        check_descriptor=check_descriptor, **params,
    )


def describe(
    config: PipelineConfig, clouds: Sequence[np.ndarray], role: str, *, workers: int | None = 1,
    cache: DescriptorCache | None = None, progress: bool = False, names: Sequence[str | Path] | None = None,
    geometries: Sequence[Any] | None = None, description: str | None = None,
) -> np.ndarray:
    """Descriptors ``(n, dim)`` of raw clouds of ``role`` ("source": visual, "target": tactile) as ``config`` computes them.

    ``geometries`` (:class:`recognition.geometry.CloudGeometry` or ``None`` per cloud) is what is known
    of each cloud's frame; descriptors that use it (touch-shape) estimate what is missing.
    """
    entry = pipeline_entry(config.type)
    name = config.descriptor
    return compute_descriptors(
        clouds, {name: entry.make_descriptor(config, role)}, entry.make_equalizer(config), workers=workers, cache=cache,
        progress=progress, names=names, description=description or f"{role} descriptors", geometries=geometries,
    )[name]


#: the label of a cloud the model's unknown-object score rejects
UNKNOWN = "unknown"


@dataclass(frozen=True)
class Predictions:
    """Recognition of a batch of clouds.

    With a calibrated model (:mod:`recognition.confidence`), ``probabilities`` are the calibrated
    class probabilities (same columns as ``scores``), ``unknown`` each cloud's P(unknown object) and
    ``rejected`` whether it is above the model's threshold; ``None`` for a model file without them.
    """

    classes: tuple[str, ...]
    labels: tuple[str, ...]
    scores: np.ndarray  # (n_clouds, n_classes), columns in ``classes`` order
    probabilities: np.ndarray | None = None
    unknown: np.ndarray | None = None
    rejected: np.ndarray | None = None

    def per_cloud(self) -> list[dict[str, Any]]:
        """``[{"label": ..., "scores": {class: score}}]``, JSON-ready.

        A calibrated model adds ``"confidence"`` (the label's probability), ``"probabilities"``,
        ``"unknown"`` (P(unknown object)) and ``"decision"``: the label, or ``"unknown"`` when rejected.
        """
        rows: list[dict[str, Any]] = []
        for i, (label, row) in enumerate(zip(self.labels, self.scores, strict=True)):
            out: dict[str, Any] = {"label": label, "scores": {c: float(s) for c, s in zip(self.classes, row, strict=True)}}
            if self.probabilities is not None and self.unknown is not None and self.rejected is not None:
                p = {c: float(v) for c, v in zip(self.classes, self.probabilities[i], strict=True)}
                out.update(confidence=p[label], probabilities=p, unknown=float(self.unknown[i]),
                           decision=UNKNOWN if bool(self.rejected[i]) else label)
            rows.append(out)
        return rows


class Recognizer:
    """A trained pipeline: clouds in, labels and per-class scores out.

    Holds the configuration, the training descriptors it was fitted on (what
    a model file stores) and the fitted feature model.
    """

    def __init__(
        self,
        config: PipelineConfig,
        feature_model: FeatureModel,
        X_source: np.ndarray,
        y_source: np.ndarray,
        X_target: np.ndarray | None,
    ) -> None:
        self.config = config
        self.feature_model = feature_model
        self.X_source = X_source
        self.y_source = y_source
        self.X_target = X_target
        #: calibrated probabilities, anytime posterior, unknown-object score (None: an uncalibrated model file)
        self.confidence: Any = None
        #: the partial explorations the confidence was fitted on beside the source rows (None: none)
        self.partial_set: Any = None

    def calibrate(self, partial_set: Any = None, unknown_space: str = "mapped") -> Recognizer:
        """Fit the confidence model (:mod:`recognition.confidence`) on the source rows and ``partial_set``.

        ``partial_set`` (:class:`recognition.anytime.PartialSet`, groups indexing the source rows) gives the
        anytime posterior; without it only the full explorations' probabilities and the unknown score.
        ``unknown_space``: the unknown score's distance (:data:`recognition.confidence.UNKNOWN_SPACES`).
        """
        if not hasattr(self.feature_model, "map_source"):
            raise PipelineConfigError(f"pipeline {self.config.type!r} has no calibrated scores")
        n = len(self.X_source)
        X, y = self.X_source, np.asarray(self.y_source).astype(str)
        groups, fraction = np.arange(n), np.ones(n)
        area = strategy = None
        if partial_set is not None and len(partial_set):
            X = np.vstack([X, partial_set.X])
            y = np.concatenate([y, partial_set.y])
            groups = np.concatenate([groups, partial_set.groups])
            fraction = np.concatenate([fraction, partial_set.fraction])
            area = np.concatenate([partial_set.cloud_area, partial_set.area])
            strategy = np.concatenate([np.full(n, -1), partial_set.strategy])
        confidence = ConfidenceModel(unknown_space=unknown_space)
        self.confidence = confidence.fit(self.feature_model, X, y, groups, fraction, self.X_target, area, strategy)
        self.partial_set = partial_set if partial_set is not None and len(partial_set) else None
        return self

    @property
    def has_anytime(self) -> bool:
        """Whether this model gives a calibrated posterior after some presses (``vtac explore --stop-at``)."""
        return self.confidence is not None and self.confidence.has_anytime

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(str(c) for c in self.feature_model.classes_)

    def describe(
        self, clouds: Sequence[np.ndarray], *, workers: int | None = 1, cache: DescriptorCache | None = None,
        progress: bool = False, names: Sequence[str | Path] | None = None, geometries: Sequence[Any] | None = None,
    ) -> np.ndarray:
        """Descriptors of raw clouds as this pipeline computes them for the clouds to recognise (target role), ``(n, dim)``.

        ``geometries``: see :func:`describe`.
        """
        return describe(self.config, clouds, "target", workers=workers, cache=cache, progress=progress, names=names,
                        geometries=geometries, description="descriptors")

    def predict_features(self, X: np.ndarray) -> Predictions:
        """Recognise descriptors (target domain), ``(n, dim)``."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.X_source.shape[1]:
            raise PipelineConfigError(f"expected descriptors of shape (n, {self.X_source.shape[1]}), got {X.shape}")
        with single_threaded_blas():
            if hasattr(self.feature_model, "predict_with_scores"):
                labels, scores = self.feature_model.predict_with_scores(X)
            else:
                labels, scores = self.feature_model.predict(X), self.feature_model.scores(X)
        if self.confidence is None:
            return Predictions(self.classes, tuple(str(v) for v in labels), scores)
        calibrated = self.confidence.predict(self.feature_model, X)
        return Predictions(self.classes, tuple(str(v) for v in labels), scores,
                           calibrated.probabilities, calibrated.unknown, calibrated.rejected)

    def posterior(self, X: np.ndarray, fraction: np.ndarray | float, area: float, strategy: str = "grid") -> Any:
        """The anytime posterior of partial-exploration descriptors ``X`` (:class:`recognition.confidence.Confidence`).

        ``fraction``: presses made over presses planned; ``area``: the planned grid's area (vertices x step^2, m^2);
        ``strategy``: the press order (``grid`` or ``active``). Needs a model with partial explorations
        (:attr:`has_anytime`).
        """
        if strategy not in STRATEGIES:
            raise PipelineConfigError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
        if not self.has_anytime:
            raise PipelineConfigError("this model has no anytime posterior")
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.X_source.shape[1]:
            raise PipelineConfigError(f"expected descriptors of shape (n, {self.X_source.shape[1]}), got {X.shape}")
        return self.confidence.predict(self.feature_model, X, fraction, anytime=True, area=area,
                                       strategy=STRATEGIES.index(strategy))

    def predict(
        self, clouds: Sequence[np.ndarray], *, workers: int | None = 1, cache: DescriptorCache | None = None,
        names: Sequence[str | Path] | None = None, geometries: Sequence[Any] | None = None,
    ) -> Predictions:
        """Recognise raw ``(N, 3)`` clouds (metres)."""
        return self.predict_features(self.describe(clouds, workers=workers, cache=cache, names=names, geometries=geometries))


def check_training_set(config: PipelineConfig, labels: Sequence[str] | np.ndarray) -> None:
    """Refuse, before any descriptor is computed, source labels the classifier cannot be trained on.

    Raises
    ------
    PipelineConfigError
        Fewer than two classes.
    InsufficientSamplesError
        Fewer source samples than the classifier needs (k-NN: k).
    """
    classes = sorted({str(v) for v in labels})
    if len(classes) < 2:
        raise PipelineConfigError(f"training needs at least two classes, got {classes}")
    need = min_training_samples(config.classifier, config.classifier_params)
    if len(labels) < need:
        raise InsufficientSamplesError(
            f"the {config.classifier} classifier needs at least {need} source clouds, got {len(labels)} "
            "(add clouds or choose a classifier with fewer neighbours, e.g. --classifier 1nn)"
        )


def fit_recognizer(
    config: PipelineConfig, X_source: np.ndarray, y_source: Sequence[str] | np.ndarray, X_target: np.ndarray | None = None
) -> Recognizer:
    """Train a pipeline on descriptors (source labelled, target unlabelled)."""
    entry = pipeline_entry(config.type)
    entry.validate(config)
    X_source = np.asarray(X_source, dtype=np.float64)
    y = np.asarray([str(v) for v in y_source])
    if len(y) != len(X_source):
        raise PipelineConfigError(f"{len(X_source)} source descriptors but {len(y)} labels")
    check_training_set(config, y)
    if entry.uses_target:
        if X_target is None or len(X_target) == 0:
            raise PipelineConfigError(f"pipeline {entry.name!r} needs target (tactile) clouds to fit its transfer")
        X_target = np.asarray(X_target, dtype=np.float64)
    else:
        X_target = None
    model = entry.build_feature_model(config)
    with single_threaded_blas():
        model.fit(X_source, y, X_target)
    return Recognizer(config, model, X_source, y, X_target)


def train(
    source_clouds: Sequence[np.ndarray],
    source_labels: Sequence[str],
    target_clouds: Sequence[np.ndarray] | None = None,
    *,
    config: PipelineConfig | None = None,
    workers: int | None = 1,
    cache: DescriptorCache | None = None,
    progress: bool = False,
    source_names: Sequence[str | Path] | None = None,
    target_names: Sequence[str | Path] | None = None,
    source_geometries: Sequence[Any] | None = None,
    target_geometries: Sequence[Any] | None = None,
    calibrate: bool = True,
    unknown_space: str = "mapped",
) -> Recognizer:
    """Train a pipeline from clouds in memory.

    Parameters
    ----------
    source_clouds, source_labels
        Labelled visual clouds, ``(N, 3)`` metres.
    target_clouds
        Unlabelled tactile clouds (needed by pipelines with ``uses_target``, ignored by "cmr").
    config
        Default: :func:`make_config` ("tl-cmr" with CLUE, GFK, RBF SVM).
    source_geometries, target_geometries
        What is known of each cloud's frame (:mod:`recognition.geometry`), ``None`` where nothing is; the
        target clouds' geometries also adapt the configuration to the cell (:meth:`NamedPipeline.adapt`).
    calibrate
        Fit the calibrated probabilities and the unknown-object score (:meth:`Recognizer.calibrate`), and, for
        pipelines that explore the visual clouds virtually, the anytime posterior on their first presses.
    unknown_space
        The unknown-object score's distance (:data:`recognition.confidence.UNKNOWN_SPACES`; docs/anytime.md).
    """
    config = config or make_config()
    entry = pipeline_entry(config.type)
    if target_geometries is not None:
        config = entry.adapt(config, target_geometries)
    if len(source_clouds) != len(source_labels):
        raise PipelineConfigError(f"{len(source_clouds)} source clouds but {len(source_labels)} labels")
    check_training_set(config, source_labels)
    options: dict[str, Any] = {"workers": workers, "cache": cache, "progress": progress}
    X_source = describe(config, source_clouds, "source", names=source_names, geometries=source_geometries, **options)
    X_target = None
    if entry.uses_target and target_clouds is not None and len(target_clouds):
        X_target = describe(config, target_clouds, "target", names=target_names, geometries=target_geometries, **options)
    recognizer = fit_recognizer(config, X_source, source_labels, X_target)
    if calibrate and hasattr(recognizer.feature_model, "map_source"):
        _calibrate_after_training(recognizer, entry, source_clouds, source_labels, source_geometries, unknown_space)
    return recognizer


def _calibrate_after_training(
    recognizer: Recognizer, entry: NamedPipeline, source_clouds: Sequence[np.ndarray], source_labels: Sequence[str],
    source_geometries: Sequence[Any] | None, unknown_space: str = "mapped",
) -> None:
    partial_set = None
    source_descriptor = entry.make_descriptor(recognizer.config, "source")
    if hasattr(source_descriptor, "presses"):
        # The first presses of each visual cloud's virtual exploration: what the anytime posterior is trained on.
        partial_set = partial_descriptors(source_descriptor, source_clouds, source_labels, source_geometries)
    try:
        recognizer.calibrate(partial_set, unknown_space)
    except (PipelineConfigError, ValueError) as exc:
        # Too few visual clouds to hold some out: the model recognises, without probabilities or an unknown score.
        recognizer.confidence, recognizer.partial_set = None, None
        warnings.warn(f"the model is not calibrated ({exc})", RecognitionWarning, stacklevel=3)


__all__ = [
    "PIPELINES",
    "SEED_DESCRIPTORS",
    "UNKNOWN",
    "FeatureModel",
    "NamedPipeline",
    "PipelineConfig",
    "Predictions",
    "Recognizer",
    "check_training_set",
    "describe",
    "fit_recognizer",
    "make_config",
    "make_equalizer",
    "pipeline_entry",
    "register_pipeline",
    "train",
]
