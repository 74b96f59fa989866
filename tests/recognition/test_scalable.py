"""The classifiers of large libraries: deterministic, close to the exact ones, chosen past the documented sizes."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import SVC

from recognition.classifiers import EXACT_LIMITS, class_scores, for_library_size, make_classifier, min_training_samples
from recognition.scalable import HNSWNeighborsClassifier, NystroemRidgeClassifier


def _blobs(n_classes: int, per_class: int, dim: int = 10, spread: float = 0.35, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n_classes, dim))
    y = np.repeat(np.arange(n_classes), per_class)
    return centres[y] + spread * rng.normal(size=(len(y), dim)), np.array([f"c{v:03d}" for v in y])


def test_nystroem_ridge_is_as_accurate_as_the_rbf_svm_on_separable_classes() -> None:
    X, y = _blobs(60, 12)
    Xt, yt = _blobs(60, 4, seed=0)[0] + 0.2 * np.random.default_rng(9).normal(size=(240, 10)), _blobs(60, 4)[1]
    exact = SVC(kernel="rbf", C=10.0, gamma="scale").fit(X, y).score(Xt, yt)
    approx = NystroemRidgeClassifier(n_components=500).fit(X, y).score(Xt, yt)
    assert exact > 0.9 and approx >= exact - 0.03


def test_nystroem_scores_are_per_class_and_the_fit_is_deterministic() -> None:
    X, y = _blobs(5, 20)
    first, second = make_classifier("nystroem", n_components=50).fit(X, y), make_classifier("nystroem", n_components=50).fit(X, y)
    scores = class_scores(first, X[:7])
    assert scores.shape == (7, 5)
    np.testing.assert_array_equal(scores, class_scores(second, X[:7]))
    np.testing.assert_array_equal(first.classes_[np.argmax(scores, axis=1)], first.predict(X[:7]))
    assert list(first.classes_) == sorted(set(y))


def test_nystroem_landmarks_are_capped_at_the_samples() -> None:
    X, y = _blobs(3, 4)
    model = NystroemRidgeClassifier(n_components=1000).fit(X, y)
    assert model.map_.components_.shape[0] == 12 and model.score(X, y) == 1.0


def test_hnsw_neighbours_agree_with_exact_neighbours() -> None:
    X, y = _blobs(40, 25, spread=0.6)
    queries = X + 0.05 * np.random.default_rng(1).normal(size=X.shape)
    exact = KNeighborsClassifier(5).fit(X, y)
    approx = HNSWNeighborsClassifier(5).fit(X, y)
    found, truth = approx.kneighbors(queries), exact.kneighbors(queries, return_distance=False)
    recall = np.mean([len(set(a) & set(b)) / 5 for a, b in zip(found, truth, strict=True)])
    assert recall > 0.95
    assert np.mean(approx.predict(queries) == exact.predict(queries)) > 0.97
    np.testing.assert_allclose(class_scores(approx, queries).sum(axis=1), 1.0)


def test_hnsw_index_is_the_same_on_every_fit_and_survives_pickling() -> None:
    import pickle

    X, y = _blobs(30, 30, spread=0.8)
    a, b = HNSWNeighborsClassifier(3).fit(X, y), HNSWNeighborsClassifier(3).fit(X, y)
    np.testing.assert_array_equal(a.kneighbors(X[:100]), b.kneighbors(X[:100]))
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(a)).kneighbors(X[:100]), a.kneighbors(X[:100]))


def test_neighbour_classifiers_need_k_samples() -> None:
    assert min_training_samples("ann-5nn") == 5 and min_training_samples("nystroem") == 1


@pytest.mark.parametrize(
    ("name", "samples", "classes", "chosen"),
    [
        ("svm-rbf", 5000, 100, "svm-rbf"),
        ("svm-rbf", 5001, 100, "nystroem"),
        ("svm-rbf", 600, 101, "nystroem"),
        ("svm-lin", 10_000, 15, "nystroem"),
        ("5nn", 50_000, 1000, "5nn"),
        ("5nn", 50_001, 10, "ann-5nn"),
        ("1-NN", 60_000, 10, "ann-1nn"),
        ("nystroem", 10, 2, "nystroem"),
    ],
)
def test_the_scalable_classifier_is_chosen_past_the_documented_sizes(name: str, samples: int, classes: int, chosen: str) -> None:
    assert EXACT_LIMITS == {"svm_classes": 100, "svm_samples": 5000, "knn_samples": 50_000}
    assert for_library_size(name, samples, classes) == chosen
