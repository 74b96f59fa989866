"""Named recognition pipelines: CMR and TL-CMR, and the trained :class:`Recognizer`.

A pipeline is equalize -> descriptor -> feature model, where the feature model
maps descriptors to labels:

``cmr``
    cross-modal recognition, trained on the source (visual) clouds only:
    source z-score -> classifier.
``tl-cmr``
    transfer-learning CMR: transfer (fitted on labelled source and unlabelled
    target descriptors) -> classifier.

Each name is an entry of :data:`PIPELINES` (:class:`NamedPipeline`): its
defaults, whether it needs target clouds, and a builder of its feature model
from a :class:`PipelineConfig`. A new pipeline is one more entry
(:func:`register_pipeline`) with its own builder; training, model files,
``vtac train`` and ``vtac evaluate`` pick it up by name.

Training in memory::

    from recognition.pipeline import make_config, train
    recognizer = train(visual_clouds, visual_labels, tactile_clouds, config=make_config("tl-cmr"))
    recognizer.predict(new_tactile_clouds).labels
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone

from recognition.cache import DescriptorCache
from recognition.classifiers import canonical_classifier_name, class_scores, classify, make_classifier, min_training_samples
from recognition.errors import InsufficientSamplesError, PipelineConfigError, UnknownNameError
from recognition.features import compute_descriptors
from recognition.transfer import canonical_transfer_name, make_transfer
from recognition.transfer._base import single_threaded_blas

#: the seed's descriptors, what ``all`` means in evaluations
SEED_DESCRIPTORS = ("esf", "shot", "clue")
#: subspace dimension of the seed's transfer methods
DEFAULT_DIMENSION = 27


@dataclass(frozen=True)
class PipelineConfig:
    """Everything that defines a pipeline; JSON-serialisable and stored in model files.

    Attributes
    ----------
    type : str
        Registry name in :data:`PIPELINES` ("cmr", "tl-cmr", ...).
    descriptor, transfer, classifier : str
        Registry names in :mod:`recognition.descriptors`, :mod:`recognition.transfer`,
        :mod:`recognition.classifiers`.
    equalize : bool
        Apply :class:`recognition.equalize.Equalizer` before the descriptor.
    *_params : dict
        Keyword arguments of each part; empty means its defaults (transfer
        methods other than "none" get ``n_components`` = 27 unless given).
    """

    type: str = "tl-cmr"
    descriptor: str = "clue"
    transfer: str = "gfk"
    classifier: str = "svm-rbf"
    equalize: bool = True
    equalizer_params: dict[str, Any] = field(default_factory=dict)
    descriptor_params: dict[str, Any] = field(default_factory=dict)
    transfer_params: dict[str, Any] = field(default_factory=dict)
    classifier_params: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PipelineConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise PipelineConfigError(f"unknown pipeline configuration keys: {', '.join(sorted(unknown))}")
        return cls(**dict(data))

    def replace(self, **changes: Any) -> PipelineConfig:
        return dataclasses.replace(self, **changes)


class FeatureModel(Protocol):
    """Descriptors in, labels and per-class scores out; what a named pipeline builds."""

    classes_: np.ndarray

    def fit(self, X: np.ndarray, y: np.ndarray, X_target: np.ndarray | None = None) -> FeatureModel: ...

    def predict(self, X: np.ndarray) -> np.ndarray: ...

    def scores(self, X: np.ndarray) -> np.ndarray: ...


class TransferClassifier(ClassifierMixin, BaseEstimator):
    """A transfer transformer followed by a classifier, on descriptor arrays.

    ``fit(X_source, y_source, X_target)`` fits the transfer on both domains and
    the classifier on the mapped source; ``predict``/``scores`` map their input
    as target-domain samples (the clouds to recognise).
    """

    def __init__(self, transfer: Any = None, classifier: Any = None) -> None:
        self.transfer = transfer
        self.classifier = classifier

    def fit(self, X: np.ndarray, y: np.ndarray, X_target: np.ndarray | None = None) -> TransferClassifier:
        y = np.asarray(y)
        if len(np.unique(y)) < 2:
            raise PipelineConfigError(f"training needs at least two classes, got {sorted(set(y.tolist()))}")
        self.transfer_ = clone(self.transfer)
        mapped = self.transfer_.fit_transform(X, y, X_target=X_target)
        self.classifier_ = clone(self.classifier).fit(mapped, y)
        self.classes_ = self.classifier_.classes_
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Labels of target-domain samples (the class of the highest score, see :func:`recognition.classifiers.classify`)."""
        return classify(self.classifier_, self.transfer_.transform(X))[0]

    def scores(self, X: np.ndarray) -> np.ndarray:
        """Per-class scores (see :func:`recognition.classifiers.class_scores`), columns in ``classes_`` order."""
        return class_scores(self.classifier_, self.transfer_.transform(X))

    def predict_with_scores(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Labels and per-class scores, mapping ``X`` once."""
        return classify(self.classifier_, self.transfer_.transform(X))

    def map_source(self, X: np.ndarray) -> np.ndarray:
        """What the classifier sees of source-domain samples (the calibration of :mod:`recognition.confidence`)."""
        return np.asarray(self.transfer_.transform_source(X))

    def map_target(self, X: np.ndarray) -> np.ndarray:
        """What the classifier sees of target-domain samples."""
        return np.asarray(self.transfer_.transform(X))


def _transfer_params(config: PipelineConfig) -> dict[str, Any]:
    params = dict(config.transfer_params)
    if config.transfer != "none":
        params.setdefault("n_components", DEFAULT_DIMENSION)
    return params


def build_transfer_classifier(config: PipelineConfig) -> TransferClassifier:
    """Feature model of both seed pipelines: ``make_transfer`` then ``make_classifier``."""
    return TransferClassifier(
        make_transfer(config.transfer, **_transfer_params(config)), make_classifier(config.classifier, **config.classifier_params)
    )


@dataclass(frozen=True)
class NamedPipeline:
    """A registry entry of :data:`PIPELINES`."""

    name: str
    summary: str
    uses_target: bool
    defaults: dict[str, Any]
    build_feature_model: Callable[[PipelineConfig], FeatureModel]
    #: transfer names it accepts (None: any)
    transfers: tuple[str, ...] | None = None

    def make_descriptor(self, config: PipelineConfig, role: str) -> Any:
        """The descriptor of ``config`` for clouds of ``role`` ("source": visual, "target": tactile).

        The seed's pipelines describe both roles alike; a modality-aware pipeline overrides this.
        """
        return make_config_descriptor(config)

    def adapt(self, config: PipelineConfig, target_geometries: Sequence[Any]) -> PipelineConfig:
        """``config`` adapted to what the target clouds' geometries say of the cell; the seed's pipelines keep it."""
        return config

    def validate(self, config: PipelineConfig) -> None:
        if self.transfers is not None and config.transfer not in self.transfers:
            raise PipelineConfigError(
                f"pipeline {self.name!r} does not take transfer {config.transfer!r} (allowed: {', '.join(self.transfers)})"
            )


PIPELINES: dict[str, NamedPipeline] = {}


def register_pipeline(entry: NamedPipeline) -> NamedPipeline:
    """Add (or replace) a named pipeline."""
    PIPELINES[entry.name] = entry
    return entry


register_pipeline(
    NamedPipeline(
        name="cmr",
        summary="equalize -> descriptor -> classifier, trained on source clouds only",
        uses_target=False,
        defaults={"descriptor": "clue", "transfer": "none", "classifier": "5nn"},
        build_feature_model=build_transfer_classifier,
        transfers=("none",),
    )
)
register_pipeline(
    NamedPipeline(
        name="tl-cmr",
        summary="equalize -> descriptor -> transfer (source + unlabelled target) -> classifier",
        uses_target=True,
        defaults={"descriptor": "clue", "transfer": "gfk", "classifier": "svm-rbf"},
        build_feature_model=build_transfer_classifier,
    )
)


def pipeline_entry(name: str) -> NamedPipeline:
    key = name.strip().lower()
    if key not in PIPELINES:
        raise UnknownNameError(f"unknown pipeline {name!r}; choose from {', '.join(PIPELINES)}")
    return PIPELINES[key]


def canonical_descriptor_name(name: str) -> str:
    from recognition.descriptors import DESCRIPTORS

    key = name.strip().lower()
    if key not in DESCRIPTORS:
        raise UnknownNameError(f"unknown descriptor {name!r}; available: {', '.join(sorted(DESCRIPTORS))}")
    return key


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
    entry = pipeline_entry(pipeline)
    allowed = {"equalizer_params", "descriptor_params", "transfer_params", "classifier_params"}
    if set(params) - allowed:
        raise PipelineConfigError(f"unknown pipeline parameters: {', '.join(sorted(set(params) - allowed))}")
    config = PipelineConfig(
        type=entry.name,
        descriptor=(canonical_descriptor_name if check_descriptor else str)(descriptor or entry.defaults["descriptor"]),
        transfer=canonical_transfer_name(transfer or entry.defaults["transfer"]),
        classifier=canonical_classifier_name(classifier or entry.defaults["classifier"]),
        # A pipeline that declares ``"equalize": False`` works on the raw clouds (touch-bridge: the module lattice).
        equalize=bool(equalize and entry.defaults.get("equalize", True)),
        **{key: dict(value) for key, value in params.items()},
    )
    entry.validate(config)
    return config


def make_equalizer(config: PipelineConfig) -> Any | None:
    if not config.equalize:
        return None
    from recognition.equalize import Equalizer

    return Equalizer(**config.equalizer_params)


def make_config_descriptor(config: PipelineConfig) -> Any:
    from recognition.descriptors import make_descriptor

    return make_descriptor(config.descriptor, **config.descriptor_params)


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

    def calibrate(self, partial_set: Any = None) -> Recognizer:
        """Fit the confidence model (:mod:`recognition.confidence`) on the source rows and ``partial_set``.

        ``partial_set`` (:class:`recognition.anytime.PartialSet`, groups indexing the source rows) gives the
        anytime posterior; without it only the full explorations' probabilities and the unknown score.
        """
        from recognition.confidence import ConfidenceModel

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
        self.confidence = ConfidenceModel().fit(self.feature_model, X, y, groups, fraction, self.X_target, area, strategy)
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
        """Descriptors of raw clouds as this pipeline computes them, ``(n, dim)``.

        ``geometries`` (:class:`recognition.geometry.CloudGeometry` or ``None`` per cloud) is what is known
        of each cloud's frame; pipelines that use it (touch-bridge) estimate what is missing.
        """
        name = self.config.descriptor
        descriptor = pipeline_entry(self.config.type).make_descriptor(self.config, "target")
        return compute_descriptors(
            clouds, {name: descriptor}, make_equalizer(self.config),
            workers=workers, cache=cache, progress=progress, names=names, geometries=geometries,
        )[name]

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
        from recognition.anytime import STRATEGIES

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
    """
    config = config or make_config()
    entry = pipeline_entry(config.type)
    if target_geometries is not None:
        config = entry.adapt(config, target_geometries)
    if len(source_clouds) != len(source_labels):
        raise PipelineConfigError(f"{len(source_clouds)} source clouds but {len(source_labels)} labels")
    check_training_set(config, source_labels)
    equalizer = make_equalizer(config)
    name = config.descriptor
    X_source = compute_descriptors(
        source_clouds, {name: entry.make_descriptor(config, "source")}, equalizer,
        workers=workers, cache=cache, progress=progress,
        names=source_names, description="source descriptors", geometries=source_geometries,
    )[name]
    X_target = None
    if entry.uses_target and target_clouds is not None and len(target_clouds):
        X_target = compute_descriptors(
            target_clouds, {name: entry.make_descriptor(config, "target")}, equalizer,
            workers=workers, cache=cache, progress=progress,
            names=target_names, description="target descriptors", geometries=target_geometries,
        )[name]
    recognizer = fit_recognizer(config, X_source, source_labels, X_target)
    if calibrate and hasattr(recognizer.feature_model, "map_source"):
        partial_set = None
        source_descriptor = entry.make_descriptor(config, "source")
        if hasattr(source_descriptor, "presses"):
            from recognition.anytime import partial_descriptors

            # The first presses of each visual cloud's virtual exploration: what the anytime posterior is trained on.
            partial_set = partial_descriptors(source_descriptor, source_clouds, source_labels, source_geometries)
        try:
            recognizer.calibrate(partial_set)
        except (PipelineConfigError, ValueError) as exc:
            import warnings

            from recognition.errors import RecognitionWarning

            # Too few visual clouds to hold some out: the model recognises, without probabilities or an unknown score.
            recognizer.confidence, recognizer.partial_set = None, None
            warnings.warn(f"the model is not calibrated ({exc})", RecognitionWarning, stacklevel=2)
    return recognizer


# The improved, modality-aware pipeline registers itself (tl-cmr-plus), and so does the virtual-exploration
# pipeline (touch-bridge); imported last, they find the names above.
from recognition import bridge as _bridge  # noqa: E402,F401
from recognition import improved as _improved  # noqa: E402,F401
