"""Classifiers of the seed's tables, by name, and their per-class scores.

======== ======================================================= ============================
name     estimator                                               per-class score
======== ======================================================= ============================
1nn      k-NN, k = 1, Euclidean                                  fraction of the k neighbours
3nn      k-NN, k = 3                                             fraction of the k neighbours
5nn      k-NN, k = 5                                             fraction of the k neighbours
svm-lin  SVC(kernel="linear", C=1)                               one-vs-rest score
svm-rbf  SVC(kernel="rbf", C=10, gamma="scale")                  one-vs-rest score
======== ======================================================= ============================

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
    if key not in CLASSIFIERS:
        raise UnknownNameError(f"unknown classifier {name!r}; choose from {', '.join(CLASSIFIERS)}")
    return key


def make_classifier(name: str, **params: Any) -> Any:
    """Unfitted classifier by registry name; ``params`` override the defaults."""
    entry = CLASSIFIERS[canonical_classifier_name(name)]
    try:
        return entry.factory(**{**entry.defaults, **params})
    except TypeError as exc:
        raise PipelineConfigError(f"classifier {name!r}: {exc}") from None


def min_training_samples(name: str, params: dict[str, Any] | None = None) -> int:
    """The fewest training samples the classifier ``name`` (with ``params``) can be fitted on: k for k-NN, else 1."""
    entry = CLASSIFIERS[canonical_classifier_name(name)]
    merged = {**entry.defaults, **(params or {})}
    return max(1, int(merged.get("n_neighbors", 1))) if entry.factory is KNeighborsClassifier else 1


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
