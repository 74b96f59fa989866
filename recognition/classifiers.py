"""Classifiers of the seed's tables, by name, and their per-class scores.

======== ======================================================= ============================
name     estimator                                               per-class score
======== ======================================================= ============================
1nn      k-NN, k = 1, Euclidean                                  fraction of the k neighbours
3nn      k-NN, k = 3                                             fraction of the k neighbours
5nn      k-NN, k = 5                                             fraction of the k neighbours
svm-lin  SVC(kernel="linear", C=1)                               one-vs-rest score
svm-rbf  SVC(kernel="rbf", C=10, gamma="scale")                  one-vs-rest score
nystroem RBF kernel approximated (Nystroem, 1000 landmarks) + ridge  one-vs-rest ridge score
ann-1nn  k-NN, k = 1, on an approximate (HNSW) index             fraction of the k neighbours
ann-3nn  k-NN, k = 3, on an approximate (HNSW) index             fraction of the k neighbours
ann-5nn  k-NN, k = 5, on an approximate (HNSW) index             fraction of the k neighbours
======== ======================================================= ============================

The last four are for large libraries (:mod:`recognition.scalable`, :data:`LARGE_LIBRARY_CLASSIFIERS`,
not part of the seed's tables); :func:`for_library_size`
names the one that replaces an exact classifier past :data:`EXACT_LIMITS`.

The classifiers see the output of the transfer step, which already holds the
feature scaling (see :mod:`recognition.transfer`): with GFK that output is
x W with W W^T = G, so k-NN measures the GFK distance, the linear SVM works
on the GFK kernel X G X^T and the RBF SVM on exp(-gamma (x - z) G (x - z)^T).
Nothing rescales after the transfer, which would distort those metrics.
``gamma="scale"`` = 1 / (n_features * variance of the training features).
Both SVMs are libsvm's one-vs-one SVC (deterministic: no random state).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.base import ClassifierMixin
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import SVC

from recognition.errors import PipelineConfigError, UnknownNameError
from recognition.scalable import HNSWNeighborsClassifier, NystroemRidgeClassifier


@dataclass(frozen=True)
class ClassifierEntry:
    """A registry entry: the estimator class and the seed-table defaults of its parameters."""

    factory: Callable[..., Any]
    defaults: dict[str, Any] = field(default_factory=dict)
    title: str = ""


CLASSIFIERS: dict[str, ClassifierEntry] = {
    "1nn": ClassifierEntry(KNeighborsClassifier, {"n_neighbors": 1}, "1-NN"),
    "3nn": ClassifierEntry(KNeighborsClassifier, {"n_neighbors": 3}, "3-NN"),
    "5nn": ClassifierEntry(KNeighborsClassifier, {"n_neighbors": 5}, "5-NN"),
    # "ovo": class_scores aggregates the one-vs-one values itself, vectorised (scikit-learn loops over class pairs).
    "svm-lin": ClassifierEntry(SVC, {"kernel": "linear", "C": 1.0, "decision_function_shape": "ovo"}, "SVM lin"),
    "svm-rbf": ClassifierEntry(SVC, {"kernel": "rbf", "C": 10.0, "gamma": "scale", "decision_function_shape": "ovo"}, "SVM RBF"),
}

#: the classifiers of large libraries, by name (not in the seed's tables, so not in an evaluation's "all")
LARGE_LIBRARY_CLASSIFIERS: dict[str, ClassifierEntry] = {
    "nystroem": ClassifierEntry(NystroemRidgeClassifier, {"n_components": 1000}, "Nystroem RBF ridge"),
    "ann-1nn": ClassifierEntry(HNSWNeighborsClassifier, {"n_neighbors": 1}, "1-NN HNSW"),
    "ann-3nn": ClassifierEntry(HNSWNeighborsClassifier, {"n_neighbors": 3}, "3-NN HNSW"),
    "ann-5nn": ClassifierEntry(HNSWNeighborsClassifier, {"n_neighbors": 5}, "5-NN HNSW"),
}


def _entry(key: str) -> ClassifierEntry:
    return CLASSIFIERS[key] if key in CLASSIFIERS else LARGE_LIBRARY_CLASSIFIERS[key]

_ALIASES = {
    "1-nn": "1nn",
    "3-nn": "3nn",
    "5-nn": "5nn",
    "linear-svm": "svm-lin",
    "svm-linear": "svm-lin",
    "linsvm": "svm-lin",
    "rbf-svm": "svm-rbf",
    "rbfsvm": "svm-rbf",
}


def canonical_classifier_name(name: str) -> str:
    """Registry key of ``name`` (case-insensitive; "1-NN", "linear-svm", "rbf-svm" accepted)."""
    key = name.strip().lower().replace("_", "-").replace(" ", "-")
    key = _ALIASES.get(key, key)
    if key not in CLASSIFIERS and key not in LARGE_LIBRARY_CLASSIFIERS:
        every = ", ".join([*CLASSIFIERS, *LARGE_LIBRARY_CLASSIFIERS])
        raise UnknownNameError(f"unknown classifier {name!r}; choose from {every}")
    return key


def make_classifier(name: str, **params: Any) -> Any:
    """Unfitted classifier by registry name; ``params`` override the defaults."""
    entry = _entry(canonical_classifier_name(name))
    try:
        return entry.factory(**{**entry.defaults, **params})
    except TypeError as exc:
        raise PipelineConfigError(f"classifier {name!r}: {exc}") from None


def min_training_samples(name: str, params: dict[str, Any] | None = None) -> int:
    """The fewest training samples the classifier ``name`` (with ``params``) can be fitted on: k for k-NN, else 1."""
    entry = _entry(canonical_classifier_name(name))
    merged = {**entry.defaults, **(params or {})}
    neighbours = entry.factory in (KNeighborsClassifier, HNSWNeighborsClassifier)
    return max(1, int(merged.get("n_neighbors", 1))) if neighbours else 1


def classify(classifier: ClassifierMixin, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Labels and per-class scores in one pass: the label is the class of the highest score.

    For k-NN this is ``predict`` (the first class wins ties, as scikit-learn's
    does). For the SVMs it breaks one-vs-one vote ties by the summed
    confidences instead of by class order, and evaluates the kernel once
    instead of twice (``predict`` + ``decision_function``).
    """
    scores = class_scores(classifier, X)
    return np.asarray(classifier.classes_)[np.argmax(scores, axis=1)], scores


def class_scores(classifier: ClassifierMixin, X: np.ndarray) -> np.ndarray:
    """Per-class scores, shape (n_samples, n_classes), columns in ``classifier.classes_`` order.

    k-NN: fraction of the k nearest training samples in each class (sums to 1).
    SVC: the one-vs-rest decision values scikit-learn aggregates from the
    one-vs-one machines (votes plus a confidence in (-1/3, 1/3)); the largest is
    the predicted class. With two classes the single decision value d becomes
    (-d, d).
    """
    if hasattr(classifier, "decision_function") and not hasattr(classifier, "kneighbors"):
        scores = np.asarray(classifier.decision_function(X), dtype=np.float64)
        if scores.ndim == 1:
            return np.column_stack([-scores, scores])
        n_classes = len(classifier.classes_)
        if getattr(classifier, "decision_function_shape", "ovr") == "ovo" and n_classes > 2:
            return ovo_to_ovr(scores, n_classes)
        return scores
    return np.asarray(classifier.predict_proba(X), dtype=np.float64)


def ovo_to_ovr(decision: np.ndarray, n_classes: int) -> np.ndarray:
    """One-vs-rest scores from one-vs-one decision values, as scikit-learn's ``decision_function_shape="ovr"``.

    Columns of ``decision`` are the class pairs (i, j), i < j, in row-major
    order; a value >= 0 is a vote for i, < 0 for j. Score = votes +
    s / (3 (|s| + 1)) with s the summed confidences for the class, so the
    confidence only breaks vote ties.
    """
    first, second = np.triu_indices(n_classes, k=1)
    pairs = len(first)
    to_first = np.zeros((pairs, n_classes))
    to_first[np.arange(pairs), first] = 1.0
    to_second = np.zeros((pairs, n_classes))
    to_second[np.arange(pairs), second] = 1.0
    wins = (decision >= 0).astype(np.float64)
    votes = wins @ to_first + (1.0 - wins) @ to_second
    confidence = decision @ to_first - decision @ to_second
    return votes + confidence / (3.0 * (np.abs(confidence) + 1.0))


#: Past these sizes an exact classifier is replaced by its scalable counterpart (:func:`for_library_size`).
#: The SVMs' one-vs-one machines grow as K^2 / 2 in the number of classes K, and so does their prediction's
#: memory (n x K (K - 1) / 2 decision values; measured in docs/scale.md). k-NN's brute-force distances grow
#: as n_train x n_query.
EXACT_LIMITS = {"svm_classes": 100, "svm_samples": 5000, "knn_samples": 50_000}
_SCALABLE = {"svm-lin": "nystroem", "svm-rbf": "nystroem", "1nn": "ann-1nn", "3nn": "ann-3nn", "5nn": "ann-5nn"}


def for_library_size(name: str, n_samples: int, n_classes: int) -> str:
    """The classifier to train instead of ``name`` on ``n_samples`` source samples of ``n_classes`` classes.

    ``name`` itself up to :data:`EXACT_LIMITS`; past them the SVMs become ``nystroem`` (more than
    100 classes or 5,000 samples) and k-NN its HNSW counterpart (more than 50,000 samples).
    """
    key = canonical_classifier_name(name)
    if key.startswith("svm"):
        large = n_classes > EXACT_LIMITS["svm_classes"] or n_samples > EXACT_LIMITS["svm_samples"]
    else:
        large = key in _SCALABLE and n_samples > EXACT_LIMITS["knn_samples"]
    return _SCALABLE[key] if large and key in _SCALABLE else key
