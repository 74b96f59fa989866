"""What a named pipeline is made of: an equalizer, a role-aware describer, a transfer and a classifier.

:class:`NamedPipeline` composes the four estimators from a :class:`PipelineConfig` (the JSON a
model file stores): :meth:`NamedPipeline.make_equalizer`, :meth:`NamedPipeline.make_descriptor`
(per role: "source" clouds are the labelled visual ones, "target" the tactile ones),
:meth:`NamedPipeline.make_transfer` and :meth:`NamedPipeline.make_classifier`; its
``build_feature_model`` joins the last two into the :class:`FeatureModel` that maps descriptors
to labels (the seed's: :class:`TransferClassifier`).

The entries themselves live in :mod:`recognition.pipeline`, the registry: the seed's pipelines
(``cmr``, ``tl-cmr``) are declared there, the project's in :mod:`recognition.improved`
(``tl-cmr-plus``) and :mod:`recognition.bridge` (``touch-bridge``, ``touch-bridge-gfk``), which
import only this module.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone

from recognition.classifiers import canonical_classifier_name, class_scores, classify, make_classifier
from recognition.descriptors import DESCRIPTORS, make_descriptor
from recognition.equalize import Equalizer
from recognition.errors import PipelineConfigError, UnknownNameError
from recognition.transfer import canonical_transfer_name, make_transfer

#: subspace dimension of the seed's transfer methods
DEFAULT_DIMENSION = 27
#: the sensor whose frame convention the clouds of each role come in (see :mod:`recognition.modality`)
ROLES = {"source": "camera", "target": "skin"}
#: keyword arguments of :meth:`NamedPipeline.make_config` beside the part names
PART_PARAMS = ("equalizer_params", "descriptor_params", "transfer_params", "classifier_params")


@dataclass(frozen=True)
class PipelineConfig:
    """Everything that defines a pipeline; JSON-serialisable and stored in model files.

    Attributes
    ----------
    type : str
        Registry name in :data:`recognition.pipeline.PIPELINES` ("cmr", "tl-cmr", ...).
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


def check_two_classes(y: np.ndarray) -> None:
    if len(np.unique(y)) < 2:
        raise PipelineConfigError(f"training needs at least two classes, got {sorted(set(y.tolist()))}")


class TransferClassifier(ClassifierMixin, BaseEstimator):
    """A transfer transformer followed by a classifier, on descriptor arrays.

    ``fit(X_source, y_source, X_target)`` fits the transfer on both domains and
    the classifier on the mapped source; ``predict``/``scores`` map their input
    as target-domain samples (the clouds to recognise). :meth:`fit_transfer` and
    :meth:`with_classifier` fit the two steps apart, so that several classifiers
    share one fitted transfer (the cells of one row of an evaluation).
    """

    def __init__(self, transfer: Any = None, classifier: Any = None) -> None:
        self.transfer = transfer
        self.classifier = classifier

    def fit(self, X: np.ndarray, y: np.ndarray, X_target: np.ndarray | None = None) -> TransferClassifier:
        mapped = self.fit_transfer(X, y, X_target)
        return self._fit_classifier(mapped, y)

    def fit_transfer(self, X: np.ndarray, y: np.ndarray, X_target: np.ndarray | None = None) -> np.ndarray:
        """Fit the transfer alone; returns the mapped source samples, what :meth:`with_classifier` fits on."""
        y = np.asarray(y)
        check_two_classes(y)
        self.transfer_ = clone(self.transfer)
        return np.asarray(self.transfer_.fit_transform(X, y, X_target=X_target))

    def with_classifier(self, classifier: Any, mapped: np.ndarray, y: np.ndarray) -> TransferClassifier:
        """A model sharing this one's fitted transfer, with ``classifier`` fitted on ``mapped`` (from :meth:`fit_transfer`)."""
        model = TransferClassifier(self.transfer, classifier)
        model.transfer_ = self.transfer_
        return model._fit_classifier(mapped, y)

    def _fit_classifier(self, mapped: np.ndarray, y: np.ndarray) -> TransferClassifier:
        self.classifier_ = clone(self.classifier).fit(mapped, np.asarray(y))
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

    def standardize_source(self, X: np.ndarray) -> np.ndarray:
        """Source-domain descriptors as the transfer scales them, before its map (the unknown-object score's space)."""
        return np.asarray(self.transfer_.standardize(X, "source"))

    def standardize_target(self, X: np.ndarray) -> np.ndarray:
        """Target-domain descriptors as the transfer scales them, before its map."""
        return np.asarray(self.transfer_.standardize(X, "target"))


def transfer_params(config: PipelineConfig) -> dict[str, Any]:
    """The transfer's parameters of ``config``: methods other than "none" get ``n_components`` = 27 unless given."""
    params = dict(config.transfer_params)
    if config.transfer != "none":
        params.setdefault("n_components", DEFAULT_DIMENSION)
    return params


def build_transfer_classifier(config: PipelineConfig) -> TransferClassifier:
    """Feature model of the seed's pipelines (and touch-bridge): ``make_transfer`` then ``make_classifier``."""
    return TransferClassifier(
        make_transfer(config.transfer, **transfer_params(config)), make_classifier(config.classifier, **config.classifier_params)
    )


def canonical_descriptor_name(name: str) -> str:
    key = name.strip().lower()
    if key not in DESCRIPTORS:
        raise UnknownNameError(f"unknown descriptor {name!r}; available: {', '.join(sorted(DESCRIPTORS))}")
    return key


def make_equalizer(config: PipelineConfig) -> Equalizer | None:
    """The equalizer of ``config`` (None: the pipeline describes the raw clouds)."""
    return Equalizer(**config.equalizer_params) if config.equalize else None


def make_config_descriptor(config: PipelineConfig) -> Any:
    """The descriptor of ``config`` with its parameters alone (as the seed's pipelines describe both roles)."""
    return make_descriptor(config.descriptor, **config.descriptor_params)


def check_role(role: str) -> None:
    if role not in ROLES:
        raise PipelineConfigError(f"role must be 'source' or 'target', got {role!r}")


@dataclass(frozen=True)
class NamedPipeline:
    """A named pipeline: its defaults, whether it fits on target clouds, and how it composes its parts.

    ``role_aware`` pipelines tell a role-aware descriptor (a class with ``role_aware = True``: it takes a
    ``sensor``) the sensor of the clouds' role (:data:`ROLES`); the others describe both roles alike.
    ``roles_required`` pipelines pass the sensor to any descriptor, so that one which cannot take it is
    refused (touch-bridge: a descriptor blind to the modality would defeat the bridge).
    ``adapter`` adapts a configuration to what the target clouds' geometries say of the cell.
    """

    name: str
    summary: str
    uses_target: bool
    defaults: dict[str, Any]
    build_feature_model: Callable[[PipelineConfig], FeatureModel]
    #: transfer names it accepts (None: any)
    transfers: tuple[str, ...] | None = None
    role_aware: bool = False
    roles_required: bool = False
    adapter: Callable[[PipelineConfig, Sequence[Any]], PipelineConfig] | None = None

    def make_equalizer(self, config: PipelineConfig) -> Equalizer | None:
        return make_equalizer(config)

    def make_descriptor(self, config: PipelineConfig, role: str) -> Any:
        """The descriptor of ``config`` for clouds of ``role`` ("source": visual, "target": tactile)."""
        check_role(role)
        params = dict(config.descriptor_params)
        if self.roles_required or (self.role_aware and getattr(DESCRIPTORS.get(config.descriptor), "role_aware", False)):
            params["sensor"] = ROLES[role]
        return make_descriptor(config.descriptor, **params)

    def make_transfer(self, config: PipelineConfig) -> Any:
        return make_transfer(config.transfer, **transfer_params(config))

    def make_classifier(self, config: PipelineConfig) -> Any:
        return make_classifier(config.classifier, **config.classifier_params)

    def adapt(self, config: PipelineConfig, target_geometries: Sequence[Any]) -> PipelineConfig:
        """``config`` adapted to what the target clouds' geometries say of the cell (the seed's pipelines keep it)."""
        return config if self.adapter is None else self.adapter(config, target_geometries)

    def validate(self, config: PipelineConfig) -> None:
        if self.transfers is not None and config.transfer not in self.transfers:
            raise PipelineConfigError(
                f"pipeline {self.name!r} does not take transfer {config.transfer!r} (allowed: {', '.join(self.transfers)})"
            )

    def make_config(
        self, *, descriptor: str | None = None, transfer: str | None = None, classifier: str | None = None,
        equalize: bool = True, check_descriptor: bool = True, **params: dict[str, Any],
    ) -> PipelineConfig:
        """Configuration of this pipeline; see :func:`recognition.pipeline.make_config`."""
        if set(params) - set(PART_PARAMS):
            raise PipelineConfigError(f"unknown pipeline parameters: {', '.join(sorted(set(params) - set(PART_PARAMS)))}")
        config = PipelineConfig(
            type=self.name,
            descriptor=(canonical_descriptor_name if check_descriptor else str)(descriptor or self.defaults["descriptor"]),
            transfer=canonical_transfer_name(transfer or self.defaults["transfer"]),
            classifier=canonical_classifier_name(classifier or self.defaults["classifier"]),
            # A pipeline that declares ``"equalize": False`` works on the raw clouds (touch-bridge: the module lattice).
            equalize=bool(equalize and self.defaults.get("equalize", True)),
            **{key: dict(value) for key, value in params.items()},
        )
        self.validate(config)
        return config
