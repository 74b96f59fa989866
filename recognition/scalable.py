"""Classifiers whose cost grows with the library, not with its square: for thousands of objects.

The seed's RBF SVM is libsvm's one-vs-one SVC: K (K - 1) / 2 binary machines for K classes
(124,750 for 500), and a prediction evaluates every one of them, so its scores for n clouds
are an n x K (K - 1) / 2 matrix before they are reduced to K columns. Its k-NN compares every
cloud with every training cloud. Past the sizes of :mod:`recognition.classifiers`' table these
take their place:

:class:`NystroemRidgeClassifier`
    the RBF kernel approximated by a Nystroem map to ``n_components`` features (landmarks drawn
    with a fixed seed), then one ridge regression of the one-hot labels for all classes at once
    (a single ``n_components`` x ``n_components`` solve): fit O(n m^2), predict O(n m K).
:class:`HNSWNeighborsClassifier`
    k-NN on an approximate nearest-neighbour index: a hierarchical navigable small-world graph
    (Malkov and Yashunin, IEEE TPAMI 2020) of faiss (``IndexHNSWFlat``), built on one thread so
    that the graph, hence every answer, is the same on every fit (model files refit on load).
    Build O(n log n), query O(log n) per cloud.

Both are deterministic, store their parameters in ``__init__`` only, and give per-class scores
in ``classes_`` order (:func:`recognition.classifiers.class_scores`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.kernel_approximation import Nystroem
from sklearn.linear_model import RidgeClassifier

from recognition.errors import PipelineConfigError


class NystroemRidgeClassifier(ClassifierMixin, BaseEstimator):
    """RBF-kernel ridge classification on a Nystroem feature map.

    Parameters
    ----------
    n_components : int
        Landmarks of the Nystroem map (capped at the number of training samples).
    gamma : float or "scale"
        RBF width; "scale" = 1 / (n_features * variance of the training features), as the SVM's.
    alpha : float
        Ridge penalty on the map's weights.
    random_state : int
        Seed of the landmark draw.
    """

    def __init__(
        self, n_components: int = 1000, gamma: float | str = "scale", alpha: float = 1e-3, random_state: int = 0
    ) -> None:
        self.n_components = n_components
        self.gamma = gamma
        self.alpha = alpha
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray) -> NystroemRidgeClassifier:
        X = np.asarray(X, dtype=np.float64)
        if self.gamma == "scale":
            variance = float(X.var())
            self.gamma_ = 1.0 / (X.shape[1] * variance) if variance > 0 else 1.0
        elif isinstance(self.gamma, (int, float)) and self.gamma > 0:
            self.gamma_ = float(self.gamma)
        else:
            raise PipelineConfigError(f"gamma must be 'scale' or a positive number, got {self.gamma!r}")
        self.map_ = Nystroem(
            kernel="rbf", gamma=self.gamma_, n_components=min(int(self.n_components), len(X)), random_state=self.random_state
        ).fit(X)
        self.ridge_ = RidgeClassifier(alpha=self.alpha, solver="cholesky").fit(self.map_.transform(X), y)
        self.classes_ = self.ridge_.classes_
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """One-vs-rest ridge scores, (n, n_classes) (one column for two classes, as scikit-learn's)."""
        return self.ridge_.decision_function(self.map_.transform(np.asarray(X, dtype=np.float64)))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.ridge_.predict(self.map_.transform(np.asarray(X, dtype=np.float64)))


class HNSWNeighborsClassifier(ClassifierMixin, BaseEstimator):
    """k-NN classification on a faiss HNSW index (Euclidean).

    Parameters
    ----------
    n_neighbors : int
        k.
    M : int
        Graph degree: links per node and layer (more: better recall, more memory).
    ef_construction, ef_search : int
        Candidate-list lengths while building and while searching (more: better recall, slower).
    """

    def __init__(self, n_neighbors: int = 5, M: int = 32, ef_construction: int = 80, ef_search: int = 64) -> None:
        self.n_neighbors = n_neighbors
        self.M = M
        self.ef_construction = ef_construction
        self.ef_search = ef_search

    def fit(self, X: np.ndarray, y: np.ndarray) -> HNSWNeighborsClassifier:
        import faiss  # loads its OpenMP runtime: only in processes that use an HNSW graph (here and below)

        X = np.ascontiguousarray(X, dtype=np.float32)  # faiss indexes float32; descriptors are O(1e-3..1e1)
        if not 1 <= self.n_neighbors <= len(X):
            raise PipelineConfigError(f"{self.n_neighbors} neighbours asked of {len(X)} training samples")
        self.classes_, self.y_index_ = np.unique(np.asarray(y), return_inverse=True)
        self.index_ = faiss.IndexHNSWFlat(X.shape[1], int(self.M))
        self.index_.hnsw.efConstruction = int(self.ef_construction)
        with _one_faiss_thread():  # several threads insert in an order that varies: the graph would too
            self.index_.add(X)
        return self

    def kneighbors(self, X: np.ndarray) -> np.ndarray:
        """Indices (n, k) of the training samples found nearest, nearest first."""
        self.index_.hnsw.efSearch = max(int(self.ef_search), int(self.n_neighbors))
        with _one_faiss_thread():
            _, found = self.index_.search(np.ascontiguousarray(X, dtype=np.float32), int(self.n_neighbors))
        return found

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Fraction of the k neighbours in each class, (n, n_classes)."""
        labels = self.y_index_[self.kneighbors(X)]
        scores = np.zeros((len(labels), len(self.classes_)))
        np.add.at(scores, (np.repeat(np.arange(len(labels)), labels.shape[1]), labels.ravel()), 1.0)
        return scores / labels.shape[1]

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def __getstate__(self) -> dict[str, Any]:
        import faiss

        state = dict(self.__dict__)
        if "index_" in state:
            state["index_"] = faiss.serialize_index(state["index_"])
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        import faiss

        if "index_" in state:
            state["index_"] = faiss.deserialize_index(state["index_"])
        self.__dict__.update(state)


class _one_faiss_thread:
    def __enter__(self) -> None:
        import faiss

        self._before = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        import faiss

        faiss.omp_set_num_threads(self._before)
