"""The experiment harness: accuracy tables of descriptor x transfer x classifier, as in the seed's tables.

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
corresponding trained model would have; for the two seed pipelines the fitted
transfer is shared across the classifiers of a row. :func:`evaluate_config`
scores one complete pipeline configuration (e.g. ``tl-cmr-plus``, whose source
and target descriptors differ: :func:`describe_config_dataset`).

Every cell carries its confusion matrix, the per-class accuracies read from it,
and a 95 % percentile-bootstrap confidence interval of its accuracy over the
scored clouds (:func:`bootstrap_ci`, seeded: the same seed gives the same
interval).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from outputs import atomic_output, atomic_write_text, check_output_dir
from recognition.cache import DescriptorCache
from recognition.classifiers import CLASSIFIERS, canonical_classifier_name
from recognition.composition import FeatureModel, PipelineConfig, TransferClassifier, make_config_descriptor, make_equalizer
from recognition.errors import DatasetError, PipelineConfigError
from recognition.features import compute_descriptors
from recognition.pipeline import make_config, pipeline_entry
from recognition.transfer import TRANSFERS, canonical_transfer_name
from recognition.transfer._base import single_threaded_blas

#: the pipeline ``vtac evaluate`` (without part flags) and ``vtac train`` (with target clouds) use by default
DEFAULT_PIPELINE = "touch-bridge-gfk"
#: the best pipeline of the descriptor + transfer family (the previous default), what part flags build on
SEED_FAMILY_PIPELINE = "tl-cmr-plus"
#: bootstrap resamples of the confidence intervals
BOOTSTRAP_RESAMPLES = 2000
#: confidence level of the intervals
CONFIDENCE = 0.95


def bootstrap_ci(
    correct: Sequence[bool] | np.ndarray, *, resamples: int = BOOTSTRAP_RESAMPLES, level: float = CONFIDENCE, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of an accuracy over the scored clouds.

    Parameters
    ----------
    correct : (n,) bool array
        Whether each scored cloud was recognised.
    resamples : int
        Bootstrap resamples: each draws n clouds with replacement.
    level : float
        Confidence level in (0, 1), e.g. 0.95.
    seed : int
        Seed of the resampling; the same seed gives the same interval.

    Returns
    -------
    (low, high) : floats in [0, 1]
        The (1 - level) / 2 and (1 + level) / 2 quantiles of the resampled accuracies;
        ``(acc, acc)`` when every cloud is right (or every one wrong).
    """
    hits = np.asarray(correct, dtype=np.float64)
    if hits.ndim != 1 or len(hits) == 0:
        raise PipelineConfigError(f"a confidence interval needs at least one scored cloud, got shape {hits.shape}")
    if resamples < 1:
        raise PipelineConfigError(f"bootstrap resamples must be >= 1, got {resamples}")
    if not 0.0 < level < 1.0:
        raise PipelineConfigError(f"confidence level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    chunk = max(1, 2_000_000 // len(hits))  # bounds the (chunk, n) index matrix for large cross-validations
    for start in range(0, resamples, chunk):
        stop = min(resamples, start + chunk)
        means[start:stop] = hits[rng.integers(0, len(hits), size=(stop - start, len(hits)))].mean(axis=1)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    # an interval of a mean of 0/1 values; quantile interpolation cannot leave [min, max], clip the round-off
    return float(np.clip(low, 0.0, 1.0)), float(np.clip(high, 0.0, 1.0))


def clopper_pearson(successes: int, trials: int, level: float = CONFIDENCE) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial confidence interval of ``successes / trials``."""
    from scipy.stats import beta

    if trials < 1 or not 0 <= successes <= trials:
        raise PipelineConfigError(f"an exact interval needs 0 <= successes <= trials >= 1, got {successes} of {trials}")
    alpha = 1.0 - level
    low = 0.0 if successes == 0 else float(beta.ppf(alpha / 2, successes, trials - successes + 1))
    high = 1.0 if successes == trials else float(beta.ppf(1 - alpha / 2, successes + 1, trials - successes))
    return low, high


def cluster_bootstrap_ci(
    correct: Sequence[bool] | np.ndarray, clusters: Sequence[Any], *, resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = CONFIDENCE, seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of an accuracy when samples come in dependent clusters.

    The explorations of one object are not independent (same shape, same failure modes): each
    resample draws whole clusters (objects) with replacement and pools their samples.
    """
    hits = np.asarray(correct, dtype=np.float64)
    groups = np.asarray([str(c) for c in clusters])
    if hits.ndim != 1 or len(hits) == 0 or len(groups) != len(hits):
        raise PipelineConfigError("a clustered interval needs one cluster per scored sample")
    names, inverse = np.unique(groups, return_inverse=True)
    sums = np.bincount(inverse, weights=hits, minlength=len(names))
    sizes = np.bincount(inverse, minlength=len(names)).astype(np.float64)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(names), size=(resamples, len(names)))
    means = sums[draws].sum(axis=1) / sizes[draws].sum(axis=1)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(np.clip(low, 0.0, 1.0)), float(np.clip(high, 0.0, 1.0))


@dataclass(frozen=True)
class CellResult:
    """One table cell: a descriptor + transfer + classifier combination."""

    descriptor: str
    transfer: str
    classifier: str
    pipeline: str
    accuracy: float  # fraction of scored target samples recognised, in [0, 1]
    n_scored: int
    labels: tuple[str, ...]  # confusion-matrix axis: the source classes
    confusion: np.ndarray  # (n_labels, n_labels) counts, rows true label, columns predicted
    ci95: tuple[float, float] | None = None  # bootstrap confidence interval of ``accuracy`` (level: Evaluation.bootstrap)

    @property
    def per_class(self) -> dict[str, float]:
        """Accuracy of each class that has scored clouds: its diagonal count over its row of the confusion matrix."""
        totals = self.confusion.sum(axis=1)
        return {
            label: float(self.confusion[i, i] / totals[i]) for i, label in enumerate(self.labels) if totals[i] > 0
        }

    @property
    def per_class_counts(self) -> dict[str, int]:
        """Scored clouds of each class that has any."""
        totals = self.confusion.sum(axis=1)
        return {label: int(totals[i]) for i, label in enumerate(self.labels) if totals[i] > 0}

    def to_dict(self) -> dict[str, Any]:
        return {
            "descriptor": self.descriptor,
            "transfer": self.transfer,
            "classifier": self.classifier,
            "pipeline": self.pipeline,
            "accuracy": self.accuracy,
            "n_scored": self.n_scored,
            "ci95": None if self.ci95 is None else [self.ci95[0], self.ci95[1]],
            "per_class": self.per_class,
            "confusion": {"labels": list(self.labels), "matrix": self.confusion.tolist()},
        }

    def ci_text(self) -> str:
        """``"95 % CI 40.0-66.7 %"``, or an empty string without an interval."""
        if self.ci95 is None:
            return ""
        return f"95 % CI {100 * self.ci95[0]:.1f}-{100 * self.ci95[1]:.1f} %"

    def summary(self) -> str:
        """Accuracy with its interval, per-class accuracies and the confusion matrix, as text."""
        ci = f" ({self.ci_text()})" if self.ci95 is not None else ""
        lines = [
            f"{self.pipeline}: {self.descriptor} + {self.transfer} + {self.classifier}",
            f"accuracy {100 * self.accuracy:.1f} %{ci}, {int(np.trace(self.confusion))} of {self.n_scored} clouds",
            "",
        ]
        counts, accuracies = self.per_class_counts, self.per_class
        width = max(5, *(len(label) for label in self.labels))
        lines.append(f"{'class':<{width}} {'clouds':>6} {'right':>6} {'accuracy':>9}")
        for i, label in enumerate(self.labels):
            if label in counts:
                lines.append(f"{label:<{width}} {counts[label]:>6} {int(self.confusion[i, i]):>6} "
                             f"{100 * accuracies[label]:>8.1f}%")
        lines += ["", "confusion matrix (rows true class, columns predicted class by number, '.' = 0):"]
        n = len(self.labels)
        cell = max(2, len(str(n)), len(str(int(self.confusion.max(initial=0)))))
        lines.append(" " * (width + 4) + " ".join(f"{j + 1:>{cell}}" for j in range(n)))
        for i, label in enumerate(self.labels):
            values = " ".join(f"{int(v) if v else '.':>{cell}}" for v in self.confusion[i])
            lines.append(f"{i + 1:>2} {label:<{width}} {values}")
        return "\n".join(lines)


@dataclass
class Evaluation:
    """An accuracy table and what it was computed on."""

    mode: str  # "cross-modal" or "cross-validation"
    results: list[CellResult]
    n_source: int
    n_target: int
    equalize: bool | None = None
    folds: int | None = None
    shared_labels: tuple[str, ...] = ()
    source_only_labels: tuple[str, ...] = ()
    target_only_labels: tuple[str, ...] = ()
    notes: list[str] = field(default_factory=list)
    #: how the cells' confidence intervals were computed
    bootstrap: dict[str, Any] = field(
        default_factory=lambda: {"resamples": BOOTSTRAP_RESAMPLES, "level": CONFIDENCE, "seed": 0}
    )
    #: one pipeline (:func:`evaluate_config`): ``{"ece", "bins"}`` of its calibrated probabilities on the scored clouds
    calibration: dict[str, Any] | None = None
    #: one pipeline, target labels the source lacks: ``{"auroc", "known_accuracy", "unknown_rejected", ...}``
    open_set: dict[str, Any] | None = None

    def best(self) -> CellResult:
        """Highest accuracy (the first in table order on ties)."""
        if not self.results:
            raise PipelineConfigError("the evaluation has no results")
        return max(self.results, key=lambda r: r.accuracy)

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "results": [r.to_dict() for r in self.results],
            "n_source": self.n_source,
            "n_target": self.n_target,
            "equalize": self.equalize,
            "folds": self.folds,
            "shared_labels": list(self.shared_labels),
            "source_only_labels": list(self.source_only_labels),
            "target_only_labels": list(self.target_only_labels),
            "notes": list(self.notes),
            "bootstrap": dict(self.bootstrap),
            **({"calibration": dict(self.calibration)} if self.calibration is not None else {}),
            **({"open_set": dict(self.open_set)} if self.open_set is not None else {}),
        }

    def confidence_text(self) -> str:
        """The calibration and open-set lines of the text report (empty without them)."""
        lines = []
        if self.calibration is not None:
            lines.append(f"calibration: expected calibration error {self.calibration['ece']:.3f} "
                         f"({self.calibration['bins']} bins, calibrated on the source only)")
        if self.open_set is not None:
            o = self.open_set
            lines.append(f"open set ({o['n_unknown']} clouds of {len(o['unknown_labels'])} classes the source lacks): "
                         f"AUROC {o['auroc']:.3f}, known accuracy {100 * o['known_accuracy']:.1f} % "
                         f"({100 * o['known_rejected']:.1f} % of known rejected), unknown rejected "
                         f"{100 * o['unknown_rejected']:.1f} %")
        return "\n".join(lines)

    def table(self) -> str:
        """Rows descriptor + transfer, columns classifier, accuracies in percent."""
        classifiers = list(dict.fromkeys(r.classifier for r in self.results))
        rows = list(dict.fromkeys((r.descriptor, r.transfer) for r in self.results))
        cell = {(r.descriptor, r.transfer, r.classifier): r.accuracy for r in self.results}
        titles = [CLASSIFIERS[c].title if c in CLASSIFIERS else c for c in classifiers]
        width = max(7, *(len(t) for t in titles))
        header = f"{'descriptor':<11} {'transfer':<9}" + "".join(f" {t:>{width}}" for t in titles)
        lines = [header, "-" * len(header)]
        for descriptor, transfer in rows:
            values = []
            for c in classifiers:
                value = cell.get((descriptor, transfer, c))
                values.append(f" {'-' if value is None else f'{100 * value:.1f}':>{width}}")
            lines.append(f"{descriptor:<11} {transfer:<9}" + "".join(values))
        return "\n".join(lines)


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


def confusion_matrix(labels: Sequence[str], truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Counts ``(L, L)``: row the true label, column the predicted one, in the order of ``labels``."""
    index = {label: i for i, label in enumerate(labels)}
    matrix = np.zeros((len(labels), len(labels)), dtype=np.int64)
    for t, p in zip(truth, predicted, strict=True):
        matrix[index[str(t)], index[str(p)]] += 1
    return matrix


def _fit_predict_row(
    configs: Sequence[PipelineConfig], X_source: np.ndarray, y_source: np.ndarray, X_target: np.ndarray
) -> list[np.ndarray]:
    with single_threaded_blas():
        return _fit_predict_row_unlimited(configs, X_source, y_source, X_target)


def _fit_predict_row_unlimited(
    configs: Sequence[PipelineConfig], X_source: np.ndarray, y_source: np.ndarray, X_target: np.ndarray
) -> list[np.ndarray]:
    """Predictions on X_target of each config of one descriptor + transfer row (one pipeline, one classifier each)."""
    entry = pipeline_entry(configs[0].type)
    X_fit_target = X_target if entry.uses_target else None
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
    from recognition.confidence import auroc, expected_calibration_error
    from recognition.pipeline import fit_recognizer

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
    from sklearn.model_selection import KFold, StratifiedKFold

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
    from recognition.clouds import list_dataset, load_points

    pairs = list_dataset(directory)
    return [load_points(path) for _, path in pairs], [label for label, _ in pairs], [path for _, path in pairs]


def load_dataset_geometries(paths: Sequence[Path]) -> list[Any]:
    """The geometry sidecar of every cloud (:func:`recognition.geometry.read_geometry`), ``None`` where absent."""
    from recognition.geometry import read_geometry

    return [read_geometry(path) for path in paths]


def adapt_config_to_target(config: PipelineConfig, target_directory: str | os.PathLike[str]) -> PipelineConfig:
    """``config`` adapted to the cell the target dataset's geometry sidecars describe (skin layout, grid step)."""
    from recognition.clouds import list_dataset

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
    ("source": visual, "target": tactile; see :meth:`recognition.pipeline.NamedPipeline.make_descriptor`);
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
    descriptor = pipeline_entry(config.type).make_descriptor(config, role)
    geometries = load_dataset_geometries(paths) if getattr(descriptor, "uses_geometry", False) else None
    features = compute_descriptors(
        clouds, {config.descriptor: descriptor}, make_equalizer(config), workers=workers, cache=cache, progress=progress,
        names=paths, description=f"{role} descriptors", geometries=geometries,
    )
    return features[config.descriptor], labels


REPORT_FILES = ("results.csv", "confusion.json", "confusion.png")


def check_report_output(directory: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Check, before the evaluation, that :func:`write_report` may write its files into ``directory``."""
    return check_output_dir(directory, REPORT_FILES, overwrite=overwrite)


def write_report(evaluation: Evaluation, directory: str | os.PathLike[str], *, overwrite: bool = True) -> list[Path]:
    """Write ``results.csv`` (every cell, with its interval), ``confusion.json`` and ``confusion.png`` (the best cell).

    ``confusion.json`` holds the best cell's fields (:meth:`CellResult.to_dict`: accuracy, ``ci95``,
    ``per_class``), its matrix as ``labels`` + ``matrix`` (rows true, columns predicted) and the
    evaluation's ``bootstrap`` settings. Each file is written atomically; existing ones are
    replaced only with ``overwrite`` (:data:`REPORT_FILES`, checked before the first is written).
    """
    out = check_report_output(directory, overwrite=overwrite)
    csv_path = out / "results.csv"
    rows = io.StringIO(newline="")
    writer = csv.writer(rows)
    writer.writerow(["descriptor", "transfer", "classifier", "pipeline", "accuracy", "n_scored", "ci95_low", "ci95_high"])
    for r in evaluation.results:
        low, high = ("", "") if r.ci95 is None else (f"{r.ci95[0]:.6f}", f"{r.ci95[1]:.6f}")
        writer.writerow([r.descriptor, r.transfer, r.classifier, r.pipeline, f"{r.accuracy:.6f}", r.n_scored, low, high])
    atomic_write_text(csv_path, rows.getvalue(), overwrite=overwrite)
    best = evaluation.best()
    json_path = out / "confusion.json"
    cell = {key: value for key, value in best.to_dict().items() if key != "confusion"}  # the matrix is given flat below
    atomic_write_text(json_path, json.dumps({
        **cell, "mode": evaluation.mode, "labels": list(best.labels), "matrix": best.confusion.tolist(),
        "rows": "true label", "columns": "predicted label", "bootstrap": dict(evaluation.bootstrap),
    }, indent=2), overwrite=overwrite)
    ci = f" ({best.ci_text()})" if best.ci95 is not None else ""
    title = f"{best.pipeline}: {best.descriptor} + {best.transfer}, {best.classifier}: {100 * best.accuracy:.1f} %{ci}"
    png_path = plot_confusion(best.confusion, best.labels, out / "confusion.png", title, overwrite=overwrite)
    return [csv_path, json_path, png_path]


def plot_confusion(
    confusion: np.ndarray, labels: Sequence[str], path: str | os.PathLike[str], title: str, *, overwrite: bool = True
) -> Path:
    """A confusion matrix as PNG: each row's share of its true class, coloured, with the counts written in.

    Rows are true labels, columns predicted ones, in the order of ``labels``; returns the path.
    """
    # Figure + Agg canvas directly: no pyplot, no global backend switch in a library.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    confusion = np.asarray(confusion)
    n = len(labels)
    size = max(4.0, 0.45 * n + 2.0)
    figure = Figure(figsize=(size, size))
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    row_sums = confusion.sum(axis=1, keepdims=True)
    normalised = np.divide(confusion, row_sums, out=np.zeros(confusion.shape), where=row_sums > 0)
    image = axes.imshow(normalised, vmin=0.0, vmax=1.0, cmap="Blues")
    axes.set_xticks(range(n), list(labels), rotation=90)
    axes.set_yticks(range(n), list(labels))
    axes.set_xlabel("predicted")
    axes.set_ylabel("true")
    for i in range(n):
        for j in range(n):
            if confusion[i, j]:
                axes.text(j, i, str(int(confusion[i, j])), ha="center", va="center",
                          color="white" if normalised[i, j] > 0.5 else "black", fontsize=8)
    axes.set_title(title, fontsize=9)
    figure.colorbar(image, ax=axes, fraction=0.046, pad=0.04, label="share of the true class's clouds")
    figure.tight_layout()
    path = Path(path)
    with atomic_output(path, overwrite=overwrite) as tmp:
        figure.savefig(tmp, dpi=100)
    return path


__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "CONFIDENCE",
    "DEFAULT_PIPELINE",
    "SEED_FAMILY_PIPELINE",
    "REPORT_FILES",
    "CellResult",
    "Evaluation",
    "TransferClassifier",
    "bootstrap_ci",
    "check_report_output",
    "confusion_matrix",
    "cross_validate_features",
    "describe_config_dataset",
    "describe_dataset",
    "evaluate_config",
    "evaluate_features",
    "load_dataset_clouds",
    "parse_names",
    "plot_confusion",
    "write_report",
]
