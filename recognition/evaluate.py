"""The experiments: accuracy tables of descriptor x transfer x classifier, as in the seed's tables, and the datasets they read.

Cross-modal (:func:`evaluate_features`): every combination is trained on the
labelled source descriptors (plus the unlabelled target descriptors for
transfer methods) and scored on the target labels, which are used for nothing
else. When the label sets differ, all source classes are trained (the model
cannot know which objects will be touched) and only target samples whose label
exists in the source are scored; :attr:`Evaluation.notes` says so.

Monomodal (:func:`cross_validate_features`, the seed's Table VII): k-fold
cross-validation within one dataset; the accuracy pools the predictions of
every fold.

Each combination is fitted through the same registry entries as ``vtac train``
(:data:`recognition.pipeline.PIPELINES`), so a table cell is the accuracy the
corresponding trained model would have; where the feature model is a
:class:`~recognition.composition.TransferClassifier` the fitted transfer is shared across the
classifiers of a row (:meth:`~recognition.composition.TransferClassifier.with_classifier`). :func:`evaluate_config`
scores one complete pipeline configuration (e.g. ``tl-cmr-plus``, whose source
and target descriptors differ: :func:`describe_config_dataset`).

Every cell carries its confusion matrix, the per-class accuracies read from it,
and a 95 % percentile-bootstrap confidence interval of its accuracy over the
scored clouds (:func:`recognition.metrics.bootstrap_ci`, seeded: the same seed gives the same
interval). The results and their reports (tables, CSV, JSON, PNG) are :mod:`recognition.reporting`'s.

Datasets (``DIR/<label>/*.pcd`` and their geometry sidecars) are read and described here:
:func:`load_dataset_clouds`, :func:`describe_dataset`, :func:`describe_config_dataset`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.model_selection import KFold, StratifiedKFold

from recognition.cache import DescriptorCache
from recognition.classifiers import CLASSIFIERS, canonical_classifier_name
from recognition.clouds import list_dataset, load_points
from recognition.composition import FeatureModel, PipelineConfig, TransferClassifier, make_config_descriptor, make_equalizer
from recognition.errors import DatasetError, PipelineConfigError
from recognition.features import compute_descriptors
from recognition.geometry import read_geometry
from recognition.metrics import BOOTSTRAP_RESAMPLES, CONFIDENCE, auroc, bootstrap_ci, confusion_matrix, expected_calibration_error
from recognition.pipeline import describe, fit_recognizer, make_config, pipeline_entry
from recognition.reporting import CellResult, Evaluation
from recognition.transfer import TRANSFERS, canonical_transfer_name
from recognition.transfer._base import single_threaded_blas

#: the pipeline ``vtac evaluate`` (without part flags) and ``vtac train`` (with target clouds) use by default
DEFAULT_PIPELINE = "touch-bridge-gfk"


#: the best pipeline of the descriptor + transfer family (the previous default), what part flags build on
SEED_FAMILY_PIPELINE = "tl-cmr-plus"


def parse_names(text: str | Sequence[str] | None, every: Sequence[str], canonical: Any) -> list[str]:
    """``"all"``, one name, or a comma-separated list -> canonical names."""
    if text is None:
        return list(every)
    items = [text] if isinstance(text, str) else list(text)
    names: list[str] = []
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            if part.lower() == "all":
                names.extend(every)
            else:
                names.append(canonical(part))
    return list(dict.fromkeys(names))


def _pipeline_for(transfer: str, pipeline: str | None) -> str:
    if pipeline is not None:
        return pipeline
    return "cmr" if transfer == "none" else "tl-cmr"


def _fit_predict_row(
    configs: Sequence[PipelineConfig], X_source: np.ndarray, y_source: np.ndarray, X_target: np.ndarray
) -> list[np.ndarray]:
    """Predictions on X_target of each config of one descriptor + transfer row (one pipeline, one classifier each)."""
    entry = pipeline_entry(configs[0].type)
    X_fit_target = X_target if entry.uses_target else None
    with single_threaded_blas():
        first = entry.build_feature_model(configs[0])
        if isinstance(first, TransferClassifier):
            # Same transfer for the whole row: fit it once, then each classifier on the mapped source.
            mapped = first.fit_transfer(X_source, y_source, X_fit_target)
            models: list[FeatureModel] = [first.with_classifier(entry.make_classifier(c), mapped, y_source) for c in configs]
        else:
            models = [entry.build_feature_model(config).fit(X_source, y_source, X_fit_target) for config in configs]
        return [model.predict(X_target) for model in models]


def _configs(descriptor: str, transfer: str, classifiers: Sequence[str], equalize: bool, pipeline: str | None,
             transfer_params: Mapping[str, Any] | None, classifier_params: Mapping[str, Mapping[str, Any]] | None,
             ) -> list[PipelineConfig]:
    configs = []
    for classifier in classifiers:
        config = make_config(
            _pipeline_for(transfer, pipeline), descriptor=descriptor, transfer=transfer, classifier=classifier, equalize=equalize,
            check_descriptor=False, transfer_params=dict((transfer_params or {}).get(transfer, {})),
            classifier_params=dict((classifier_params or {}).get(classifier, {})),
        )
        configs.append(config)
    return configs


def _cell(descriptor: str, transfer: str, config: PipelineConfig, labels: Sequence[str], truth: np.ndarray,
          predicted: np.ndarray, seed: int, resamples: int) -> CellResult:
    """Score one cell's predictions of the scored clouds (``truth`` all in ``labels``)."""
    predicted = np.asarray([str(v) for v in predicted])
    correct = predicted == truth
    return CellResult(
        descriptor=descriptor, transfer=transfer, classifier=config.classifier, pipeline=config.type,
        accuracy=float(correct.mean()), n_scored=len(truth), labels=tuple(labels),
        confusion=confusion_matrix(labels, truth, predicted), ci95=bootstrap_ci(correct, resamples=resamples, seed=seed),
    )


def _cross_modal_evaluation(
    ys: np.ndarray, yt: np.ndarray, equalize: bool | None, seed: int, resamples: int
) -> tuple[Evaluation, np.ndarray, list[str]]:
    """An empty cross-modal evaluation, the mask of the scored target samples and the source classes."""
    source_labels, target_labels = sorted(set(ys.tolist())), sorted(set(yt.tolist()))
    shared = tuple(label for label in target_labels if label in set(source_labels))
    if not shared:
        raise DatasetError(
            f"source and target share no label (source: {', '.join(source_labels)}; target: {', '.join(target_labels)})"
        )
    evaluation = Evaluation(
        mode="cross-modal", results=[], n_source=len(ys), n_target=len(yt), equalize=equalize, shared_labels=shared,
        source_only_labels=tuple(label for label in source_labels if label not in shared),
        target_only_labels=tuple(label for label in target_labels if label not in shared),
        bootstrap={"resamples": resamples, "level": CONFIDENCE, "seed": seed},
    )
    scored = np.isin(yt, shared)
    if evaluation.source_only_labels or evaluation.target_only_labels:
        evaluation.notes.append(
            f"label sets differ: scoring only the {len(shared)} shared labels ({int(scored.sum())} of {len(yt)} target clouds)"
            + (f"; source only: {', '.join(evaluation.source_only_labels)}" if evaluation.source_only_labels else "")
            + (f"; target only: {', '.join(evaluation.target_only_labels)}" if evaluation.target_only_labels else "")
        )
    return evaluation, scored, source_labels


def _labels(values: Sequence[Any]) -> np.ndarray:
    return np.asarray([str(v) for v in values])


def evaluate_features(
    source: Mapping[str, np.ndarray],
    y_source: Sequence[str],
    target: Mapping[str, np.ndarray],
    y_target: Sequence[str],
    *,
    transfers: Sequence[str] = tuple(TRANSFERS),
    classifiers: Sequence[str] = tuple(CLASSIFIERS),
    equalize: bool | None = None,
    pipeline: str | None = None,
    transfer_params: Mapping[str, Mapping[str, Any]] | None = None,
    classifier_params: Mapping[str, Mapping[str, Any]] | None = None,
    seed: int = 0,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> Evaluation:
    """Cross-modal accuracy table from precomputed descriptors.

    Parameters
    ----------
    source, target : mapping descriptor name -> (n, dim) array
        The same descriptor names in both.
    y_source, y_target : sequences of labels
        ``y_target`` is used only to score.
    transfers, classifiers : sequences of registry names
    pipeline : str, optional
        Named pipeline of every cell; default "cmr" for transfer "none", else "tl-cmr".
    transfer_params, classifier_params : mapping name -> parameters, optional
    seed, resamples : int
        Seed and number of resamples of each cell's bootstrap interval (:func:`bootstrap_ci`).
    """
    ys, yt = _labels(y_source), _labels(y_target)
    evaluation, scored, source_labels = _cross_modal_evaluation(ys, yt, equalize, seed, resamples)
    transfers = [canonical_transfer_name(t) for t in transfers]
    classifiers = [canonical_classifier_name(c) for c in classifiers]
    for descriptor in source:
        Xs, Xt = np.asarray(source[descriptor]), np.asarray(target[descriptor])
        if len(Xs) != len(ys) or len(Xt) != len(yt):
            raise PipelineConfigError(f"{descriptor}: descriptor and label counts differ")
        for transfer in transfers:
            configs = _configs(descriptor, transfer, classifiers, bool(equalize), pipeline, transfer_params, classifier_params)
            predictions = _fit_predict_row(configs, Xs, ys, Xt)
            for config, predicted in zip(configs, predictions, strict=True):
                evaluation.results.append(
                    _cell(descriptor, transfer, config, source_labels, yt[scored], np.asarray(predicted)[scored], seed, resamples)
                )
    return evaluation


def evaluate_config(
    config: PipelineConfig,
    X_source: np.ndarray,
    y_source: Sequence[str],
    X_target: np.ndarray,
    y_target: Sequence[str],
    *,
    seed: int = 0,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> Evaluation:
    """Cross-modal accuracy of one complete pipeline configuration: an evaluation with one cell.

    The model is what :func:`recognition.pipeline.fit_recognizer` trains from ``config`` (the
    unlabelled ``X_target`` fits its transfer if the pipeline uses one); ``y_target`` only scores.
    With modality-aware pipelines (``tl-cmr-plus``) describe each side with its own role
    (:func:`describe_config_dataset`).

    Parameters
    ----------
    config : PipelineConfig
    X_source, X_target : (n, dim) arrays
        Source (labelled) and target descriptors of ``config``.
    y_source, y_target : sequences of labels
    seed, resamples : int
        Seed and number of resamples of the bootstrap interval (:func:`bootstrap_ci`).
    """
    entry = pipeline_entry(config.type)
    entry.validate(config)
    ys, yt = _labels(y_source), _labels(y_target)
    Xs, Xt = np.asarray(X_source, dtype=np.float64), np.asarray(X_target, dtype=np.float64)
    if len(Xs) != len(ys) or len(Xt) != len(yt):
        raise PipelineConfigError(f"{config.descriptor}: descriptor and label counts differ")
    evaluation, scored, source_labels = _cross_modal_evaluation(ys, yt, config.equalize, seed, resamples)
    predicted = _fit_predict_row([config], Xs, ys, Xt)[0]
    evaluation.results.append(
        _cell(config.descriptor, config.transfer, config, source_labels, yt[scored], np.asarray(predicted)[scored], seed,
              resamples)
    )
    _confidence_figures(evaluation, config, Xs, ys, Xt, yt, scored)
    return evaluation


def _confidence_figures(
    evaluation: Evaluation, config: PipelineConfig, Xs: np.ndarray, ys: np.ndarray, Xt: np.ndarray, yt: np.ndarray,
    scored: np.ndarray,
) -> None:
    """ECE of the calibrated probabilities on the scored clouds; with target labels the source lacks, the open set.

    The model is calibrated on the source descriptors as ``vtac train`` calibrates it, without the partial
    explorations (an evaluation of descriptors has no clouds to explore virtually). The open set: AUROC of
    P(unknown) between the clouds of classes the source lacks and the others; accuracy on the known clouds
    with a rejected one counted wrong; the share of unknown ones rejected, at the model's threshold (which
    keeps 95 % of the known visual samples).
    """

    try:
        recognizer = fit_recognizer(config, Xs, ys, Xt if pipeline_entry(config.type).uses_target else None).calibrate()
    except PipelineConfigError as exc:
        evaluation.notes.append(f"no calibrated probabilities: {exc}")
        return
    predictions = recognizer.predict_features(Xt)
    assert predictions.probabilities is not None and predictions.unknown is not None and predictions.rejected is not None
    index = {c: i for i, c in enumerate(recognizer.classes)}
    truth = np.array([index.get(str(v), -1) for v in yt])
    evaluation.calibration = {"ece": expected_calibration_error(predictions.probabilities[scored], truth[scored]),
                              "bins": 10}
    unknown = ~scored
    if unknown.any() and scored.any():
        decided = np.where(predictions.rejected, "unknown", np.asarray(predictions.labels))
        evaluation.open_set = {
            "auroc": auroc(predictions.unknown[unknown], predictions.unknown[scored]),
            "known_accuracy": float(np.mean(decided[scored] == yt[scored])),
            "unknown_rejected": float(np.mean(predictions.rejected[unknown])),
            "known_rejected": float(np.mean(predictions.rejected[scored])),
            "n_known": int(scored.sum()),
            "n_unknown": int(unknown.sum()),
            "unknown_labels": sorted({str(v) for v in yt[unknown]}),
        }


def cross_validate_features(
    features: Mapping[str, np.ndarray],
    y: Sequence[str],
    *,
    transfers: Sequence[str] = ("none",),
    classifiers: Sequence[str] = tuple(CLASSIFIERS),
    folds: int = 10,
    random_state: int = 0,
    equalize: bool | None = None,
    pipeline: str | None = None,
    transfer_params: Mapping[str, Mapping[str, Any]] | None = None,
    classifier_params: Mapping[str, Mapping[str, Any]] | None = None,
    seed: int = 0,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> Evaluation:
    """Monomodal k-fold accuracy; a transfer method, if any, sees the held-out fold as unlabelled target.

    Folds are stratified when every class has at least ``folds`` samples, else
    plain shuffled folds (noted in :attr:`Evaluation.notes`); ``random_state``
    seeds the folds, ``seed`` the bootstrap intervals over the pooled predictions.
    """
    labels = _labels(y)
    if folds < 2 or folds > len(labels):
        raise PipelineConfigError(f"--cv needs 2 <= folds <= number of clouds ({len(labels)}), got {folds}")
    classes, counts = np.unique(labels, return_counts=True)
    evaluation = Evaluation(mode="cross-validation", results=[], n_source=len(labels), n_target=0, equalize=equalize,
                            folds=folds, shared_labels=tuple(classes.tolist()),
                            bootstrap={"resamples": resamples, "level": CONFIDENCE, "seed": seed})
    if counts.min() >= folds:
        splitter: Any = StratifiedKFold(n_splits=folds, shuffle=True, random_state=random_state)
    else:
        splitter = KFold(n_splits=folds, shuffle=True, random_state=random_state)
        evaluation.notes.append(
            f"class {classes[np.argmin(counts)]!r} has only {counts.min()} clouds: using unstratified {folds}-fold splits"
        )
    splits = list(splitter.split(np.zeros(len(labels)), labels))
    transfers = [canonical_transfer_name(t) for t in transfers]
    classifiers = [canonical_classifier_name(c) for c in classifiers]
    for descriptor, X in features.items():
        X = np.asarray(X)
        for transfer in transfers:
            configs = _configs(descriptor, transfer, classifiers, bool(equalize), pipeline, transfer_params, classifier_params)
            predicted = [np.empty(len(labels), dtype=object) for _ in configs]
            for train_index, test_index in splits:
                fold_predictions = _fit_predict_row(configs, X[train_index], labels[train_index], X[test_index])
                for store, fold in zip(predicted, fold_predictions, strict=True):
                    store[test_index] = [str(v) for v in fold]
            for config, pred in zip(configs, predicted, strict=True):
                evaluation.results.append(_cell(descriptor, transfer, config, classes.tolist(), labels, pred, seed, resamples))
    return evaluation


def load_dataset_clouds(directory: str | os.PathLike[str]) -> tuple[list[np.ndarray], list[str], list[Path]]:
    """Clouds, labels and paths of a ``DIR/<label>/*.pcd`` dataset."""
    pairs = list_dataset(directory)
    return [load_points(path) for _, path in pairs], [label for label, _ in pairs], [path for _, path in pairs]


def load_dataset_geometries(paths: Sequence[Path]) -> list[Any]:
    """The geometry sidecar of every cloud (:func:`recognition.geometry.read_geometry`), ``None`` where absent."""
    return [read_geometry(path) for path in paths]


def adapt_config_to_target(config: PipelineConfig, target_directory: str | os.PathLike[str]) -> PipelineConfig:
    """``config`` adapted to the cell the target dataset's geometry sidecars describe (skin layout, grid step)."""
    entry = pipeline_entry(config.type)
    geometries = load_dataset_geometries([path for _, path in list_dataset(target_directory)])
    return entry.adapt(config, geometries)


def describe_dataset(
    directory: str | os.PathLike[str],
    descriptors: Sequence[str],
    *,
    equalize: bool = True,
    workers: int | None = None,
    cache: DescriptorCache | None = None,
    progress: bool = False,
    descriptor_params: Mapping[str, Mapping[str, Any]] | None = None,
    equalizer_params: Mapping[str, Any] | None = None,
    description: str = "descriptors",
    pipeline: str | None = None,
    role: str = "source",
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Descriptor matrices (one per name) and labels of a dataset directory.

    With ``pipeline``, each descriptor is the one that pipeline gives clouds of ``role``
    ("source": visual, "target": tactile; see :meth:`recognition.composition.NamedPipeline.make_descriptor`);
    without, the seed's role-independent descriptors.
    """
    clouds, labels, paths = load_dataset_clouds(directory)
    base = PipelineConfig(equalize=equalize, equalizer_params=dict(equalizer_params or {}))
    entry = None if pipeline is None else pipeline_entry(pipeline)
    objects = {}
    for name in descriptors:
        config = base.replace(descriptor=name, descriptor_params=dict((descriptor_params or {}).get(name, {})))
        if entry is None:
            objects[name] = make_config_descriptor(config)
        else:
            objects[name] = entry.make_descriptor(config.replace(type=entry.name), role)
    geometries = load_dataset_geometries(paths) if any(getattr(o, "uses_geometry", False) for o in objects.values()) else None
    features = compute_descriptors(
        clouds, objects, make_equalizer(base), workers=workers, cache=cache, progress=progress, names=paths,
        description=description, geometries=geometries,
    )
    return features, labels


def describe_config_dataset(
    config: PipelineConfig,
    directory: str | os.PathLike[str],
    role: str,
    *,
    workers: int | None = None,
    cache: DescriptorCache | None = None,
    progress: bool = False,
) -> tuple[np.ndarray, list[str]]:
    """Descriptors ``(n, dim)`` and labels of a dataset as pipeline ``config`` describes clouds of ``role``.

    ``role`` is "source" (labelled visual clouds) or "target" (tactile clouds); the
    equalizer and descriptor parameters are the configuration's.
    """
    clouds, labels, paths = load_dataset_clouds(directory)
    uses_geometry = getattr(pipeline_entry(config.type).make_descriptor(config, role), "uses_geometry", False)
    geometries = load_dataset_geometries(paths) if uses_geometry else None
    return describe(config, clouds, role, workers=workers, cache=cache, progress=progress, names=paths,
                    geometries=geometries), labels
