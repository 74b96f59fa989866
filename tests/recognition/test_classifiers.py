"""Classifier registry and per-class scores."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.svm import SVC

from recognition.classifiers import CLASSIFIERS, canonical_classifier_name, class_scores, classify, make_classifier, ovo_to_ovr
from recognition.errors import PipelineConfigError, UnknownNameError


def blobs(n_classes: int = 4, per: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=5.0, size=(n_classes, 6))
    X = np.repeat(centers, per, axis=0) + rng.normal(size=(n_classes * per, 6))
    return X, np.repeat([f"object-{i}" for i in range(n_classes)], per)


def test_registry_holds_the_seed_classifiers_with_their_settings() -> None:
    assert list(CLASSIFIERS) == ["1nn", "3nn", "5nn", "svm-lin", "svm-rbf"]
    assert [make_classifier(k).n_neighbors for k in ("1nn", "3nn", "5nn")] == [1, 3, 5]
    assert make_classifier("svm-lin").kernel == "linear"
    rbf = make_classifier("svm-rbf", C=3.0)
    assert (rbf.kernel, rbf.C, rbf.gamma) == ("rbf", 3.0, "scale")


@pytest.mark.parametrize(("alias", "name"), [("1-NN", "1nn"), ("linear-svm", "svm-lin"), ("RBF_SVM", "svm-rbf"), ("5nn", "5nn")])
def test_aliases(alias: str, name: str) -> None:
    assert canonical_classifier_name(alias) == name


def test_unknown_names_and_parameters_are_typed_errors() -> None:
    with pytest.raises(UnknownNameError, match="svm-rbf"):
        make_classifier("random-forest")
    with pytest.raises(PipelineConfigError):
        make_classifier("1nn", bogus=3)


@pytest.mark.parametrize("name", list(CLASSIFIERS))
def test_scores_rank_the_predicted_class_first(name: str) -> None:
    X, y = blobs()
    classifier = make_classifier(name).fit(X, y)
    probe = X[::7] + 0.3
    scores = class_scores(classifier, probe)
    assert scores.shape == (len(probe), 4)
    np.testing.assert_array_equal(classifier.classes_[np.argmax(scores, axis=1)], classifier.predict(probe))
    if name.endswith("nn"):
        np.testing.assert_allclose(scores.sum(axis=1), 1.0)
        k = classifier.n_neighbors
        assert np.allclose(scores * k, np.round(scores * k))  # vote fractions


def test_two_class_svm_scores_have_one_column_per_class() -> None:
    X, y = blobs(n_classes=2)
    classifier = make_classifier("svm-rbf").fit(X, y)
    scores = class_scores(classifier, X)
    assert scores.shape == (len(X), 2)
    np.testing.assert_allclose(scores[:, 0], -scores[:, 1])
    np.testing.assert_array_equal(classifier.classes_[np.argmax(scores, axis=1)], classifier.predict(X))


@pytest.mark.parametrize("kernel", ["linear", "rbf"])
def test_ovr_scores_equal_scikit_learns_aggregation(kernel: str) -> None:
    X, y = blobs(n_classes=6, per=15, seed=3)
    probe = X + np.random.default_rng(4).normal(scale=2.0, size=X.shape)  # ambiguous samples: vote ties happen
    ovr = SVC(kernel=kernel, decision_function_shape="ovr").fit(X, y)
    ovo = SVC(kernel=kernel, decision_function_shape="ovo").fit(X, y)
    np.testing.assert_allclose(ovo_to_ovr(ovo.decision_function(probe), 6), ovr.decision_function(probe), atol=1e-12)
    np.testing.assert_allclose(class_scores(ovo, probe), ovr.decision_function(probe), atol=1e-12)


def test_classify_returns_the_top_scoring_class() -> None:
    X, y = blobs(n_classes=5, seed=5)
    probe = X + np.random.default_rng(6).normal(scale=1.5, size=X.shape)
    for name in CLASSIFIERS:
        classifier = make_classifier(name).fit(X, y)
        labels, scores = classify(classifier, probe)
        np.testing.assert_array_equal(labels, classifier.classes_[np.argmax(scores, axis=1)])
        agreement = np.mean(labels == classifier.predict(probe))
        assert agreement > 0.97  # differs from predict only on one-vs-one vote ties
