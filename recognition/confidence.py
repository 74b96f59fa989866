"""Calibrated class probabilities, the anytime posterior, and the "unknown object" score.

Everything here is fitted on the labelled visual side only; the tactile clouds are never
labelled. :class:`ConfidenceModel` sits on a fitted :class:`~recognition.composition.TransferClassifier`
(its transfer stays as fitted) and learns three things:

**Calibrated scores.** The classifier's per-class scores ``s`` (one-vs-rest votes for the
SVMs, neighbour fractions for k-NN) become probabilities ``softmax(s / T)`` (temperature
scaling, Guo et al. 2017). ``T`` minimises the negative log-likelihood of *held-out* scores:
the classifier refitted on the other folds of the visual clouds (grouped k-fold) scores each
fold. A temperature keeps the argmax, so labels and accuracy do not change.

**The anytime posterior.** With partial explorations (:mod:`recognition.anytime`), a second
classifier is trained on the full and the partial virtual explorations together, so that it
has seen what the first presses of each object feel like, and its temperature depends on the
share of the grid pressed: ``T(f) = exp(a + b (1 - f))``; fitted as above on held-out scores.

**Unknown objects.** An object outside the library is one whose description is far from all
of the library's: the score is the distance ``d`` from the sample to the nearest library row (full
and partial explorations), in one of two spaces (:data:`UNKNOWN_SPACES`). ``"mapped"`` (the default)
is the Euclidean distance in the space the classifier sees: the sample mapped by the transfer as a
target sample, the library as source samples. ``"truncated"`` is the distance between the
descriptors as the transfer scales them (each domain z-scored), before its map, each feature's
difference counting at most :data:`TRUNCATE_AT` of its within-class standard deviations (how much it
varies between views of one object): one feature the two sensors see differently (a few skin
contacts right above the table, which the camera cannot see there) cannot outweigh all the others,
as it can in the mapped space, whose transfer weighs where the target domain varies most; but its
distances contrast less, and at the threshold below it rejects fewer unknown objects
(docs/anytime.md). The calibration leaves classes out in turn:
each visual row's distance to the nearest row of *another* class is what an unknown object gives;
its distance to the nearest row of another visual cloud is what a known one gives. A logistic
regression on ``log d``, one per band of ``f`` (:data:`FRACTION_BINS`), turns ``d`` into
``P(unknown)``; the threshold of each band is the 95th percentile of its known rows'
``P(unknown)``, so that 95 % of known visual samples are kept at every stage of an exploration.
Tactile descriptors sit farther from the visual library than visual ones, known objects included:
distances are divided by the ratio of the median distance of the unlabelled tactile clouds (those
the transfer was fitted on) to that of the known visual rows.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import log_softmax
from sklearn.base import clone
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import GroupKFold

from recognition.classifiers import class_scores
from recognition.errors import PipelineConfigError
from recognition.transfer._base import single_threaded_blas

#: folds of the held-out scores the temperatures are fitted on
FOLDS = 3
#: share of known visual samples kept by the unknown-object threshold
KNOWN_KEPT = 0.95
#: spaces of the unknown-object distance: "mapped" (the default, docs/anytime.md) and "truncated"
UNKNOWN_SPACES = ("mapped", "truncated")
#: a feature's difference counts at most this many of its within-class standard deviations in the truncated distance
#: (about a two-sided 95 % range: beyond it a difference says "not alike", not how unlike)
TRUNCATE_AT = 2.0
#: distance matrix elements computed at once (float64: 8 bytes each), bounding the calibration's memory
_BLOCK_ELEMENTS = 4_000_000


#: upper edges of the shares of the grid pressed the unknown-object score is calibrated on separately (1: the full grid)
FRACTION_BINS = (0.1, 0.2, 0.35, 0.6, 0.999, 1.0)


def _fraction_bin(fraction: np.ndarray) -> np.ndarray:
    return np.minimum(np.searchsorted(np.asarray(FRACTION_BINS), np.asarray(fraction, dtype=np.float64)), len(FRACTION_BINS) - 1)


def _within_class_spread(S: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Each feature's pooled within-class standard deviation: how much it varies between views of one object.

    The truncated distance counts a feature's difference in these units; a feature constant within every class
    gets the smallest positive spread of the others (or 1), so that it is neither ignored nor infinitely weighted.
    """
    if len(S) == 0:
        return np.ones(S.shape[1])
    _, inverse, counts = np.unique(truth, return_inverse=True, return_counts=True)
    means = np.zeros((len(counts), S.shape[1]))
    np.add.at(means, inverse, S)
    centred = S - (means / counts[:, None])[inverse]
    spread = np.sqrt(np.mean(centred * centred, axis=0))
    positive = spread[spread > 0]
    return np.where(spread > 0, spread, positive.min() if len(positive) else 1.0)


def softmax_probabilities(scores: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """``softmax(scores / temperature)`` row by row; ``temperature`` one value or one per row."""
    t = np.asarray(temperature, dtype=np.float64)
    t = t[:, None] if t.ndim == 1 else t
    return np.exp(log_softmax(np.asarray(scores, dtype=np.float64) / t, axis=1))


@dataclass(frozen=True)
class Confidence:
    """Calibrated recognition of a batch of descriptors.

    ``probabilities`` (n, n_classes) columns in the model's class order; ``unknown`` (n,) P(unknown object);
    ``rejected`` (n,) whether ``unknown`` is above the model's threshold.
    """

    probabilities: np.ndarray
    unknown: np.ndarray
    rejected: np.ndarray


def _temperature_nll(params: np.ndarray, scores: np.ndarray, truth: np.ndarray, fraction: np.ndarray) -> float:
    log_t = _log_temperature(params, fraction)
    logp = log_softmax(scores / np.exp(log_t)[:, None], axis=1)
    return float(-np.mean(logp[np.arange(len(truth)), truth]))


def fit_temperature(scores: np.ndarray, truth: np.ndarray, fraction: np.ndarray | None = None) -> np.ndarray:
    """``log T`` parameters minimising the NLL of held-out ``scores``: ``[a]``, or ``[a, b]`` with ``fraction``."""
    start = np.zeros(1 if fraction is None else 2)
    fraction = np.ones(len(truth)) if fraction is None else np.asarray(fraction, dtype=np.float64)
    result = minimize(_temperature_nll, start, args=(scores, truth, fraction), method="L-BFGS-B",
                      bounds=[(-6.0, 6.0)] * len(start))
    return np.asarray(result.x, dtype=np.float64)


def _log_temperature(params: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """``log T`` per row: ``a``, or ``a + b (1 - f)`` for a share ``f`` of the grid pressed."""
    slope = params[1] if len(params) > 1 else 0.0
    return np.asarray(params[0] + slope * (1.0 - np.asarray(fraction, dtype=np.float64)))


class ConfidenceModel:
    """Calibrated probabilities, an anytime posterior and an unknown-object score on top of a fitted feature model.

    Parameters
    ----------
    folds : int
        Grouped folds of the held-out scores.
    known_kept : float
        Share of known visual samples the unknown-object threshold keeps.
    unknown_space : {"truncated", "mapped"}
        Space and distance of the unknown-object score (see the module docstring).
    truncate_at : float
        Within-class standard deviations a feature's difference counts at most in the truncated distance.

    Attributes (after :meth:`fit`)
    ----------
    classes_ : array of class names
    log_temperature_ : (1,) array, of the full explorations' probabilities
    anytime_classifier_ : the classifier of partial and full explorations (None without partial rows)
    anytime_log_temperature_ : (2, 2) array, ``[a, b]`` of ``T(f)`` for each press order
    unknown_model_ : LogisticRegression of ``P(unknown)``; ``threshold_`` its rejection threshold
    """

    def __init__(self, folds: int = FOLDS, known_kept: float = KNOWN_KEPT, unknown_space: str = "mapped",
                 truncate_at: float = TRUNCATE_AT) -> None:
        if unknown_space not in UNKNOWN_SPACES:
            raise PipelineConfigError(f"unknown_space must be one of {', '.join(UNKNOWN_SPACES)}, got {unknown_space!r}")
        if not truncate_at > 0:
            raise PipelineConfigError(f"truncate_at must be > 0, got {truncate_at}")
        self.folds = folds
        self.known_kept = known_kept
        self.unknown_space = unknown_space
        self.truncate_at = truncate_at

    def fit(
        self, feature_model: object, X: np.ndarray, y: np.ndarray, groups: np.ndarray, fraction: np.ndarray,
        X_target: np.ndarray | None = None, area: np.ndarray | None = None, strategy: np.ndarray | None = None,
    ) -> ConfidenceModel:
        """Fit on source descriptors: ``fraction == 1`` rows are full explorations (the feature model's training set).

        Parameters
        ----------
        feature_model : TransferClassifier
            Fitted; its transfer maps every row, its classifier is cloned for the held-out scores.
        X, y, groups, fraction : (n, dim), (n,), (n,), (n,) arrays
            Source rows, their labels, the visual cloud each comes from, and the share of the grid pressed.
        X_target : (m, dim) array, optional
            The unlabelled target descriptors the transfer was fitted on: the median of their distances to the
            library over the median of the known visual rows' is the domain's distance scale (tactile descriptors
            sit farther from the visual library than visual ones do, known objects included).
        area, strategy : (n,) arrays, optional
            Each row's planned grid area (m^2; NaN: unknown, the row is left out of the anytime classifier) and
            press order (index into :data:`recognition.anytime.STRATEGIES`, -1 for a full exploration, which
            every order ends in). With partial rows, the anytime classifier sees the share pressed and the
            planned area beside the mapped descriptor (the first rows of a large object feel like a small
            object, whose grid is smaller), and each order gets its own ``T(f)``.
        """
        X, y = np.asarray(X, dtype=np.float64), np.asarray(y).astype(str)
        groups, fraction = np.asarray(groups, dtype=np.int64), np.asarray(fraction, dtype=np.float64)
        if not (len(X) == len(y) == len(groups) == len(fraction)) or len(X) == 0:
            raise PipelineConfigError("confidence: X, y, groups and fraction must be non-empty and of one length")
        base = feature_model.classifier_  # type: ignore[attr-defined]
        self.classes_ = np.asarray(base.classes_)
        index = {str(c): i for i, c in enumerate(self.classes_)}
        truth = np.asarray([index[v] for v in y])
        with single_threaded_blas():
            Z = feature_model.map_source(X)  # type: ignore[attr-defined]
            full = fraction >= 1.0
            held = self._held_out_scores(base, Z[full], y[full], groups[full])
            self.log_temperature_ = fit_temperature(held, truth[full])
            self.anytime_classifier_ = None
            self.anytime_log_temperature_ = np.tile(np.r_[self.log_temperature_, 0.0], (2, 1))
            if not full.all() and area is not None and strategy is not None:
                area, strategy = np.asarray(area, dtype=np.float64), np.asarray(strategy, dtype=np.int64)
                known = np.isfinite(area)
                context = np.column_stack([fraction, np.log(np.where(known, area, 1.0))])
                self.context_mean_ = context[known].mean(axis=0)
                scale = context[known].std(axis=0)
                self.context_scale_ = np.where(scale > 0, scale, 1.0)
                Zc = np.hstack([Z, self._context(fraction, np.where(known, area, 1.0))])[known]
                yk, gk, tk, fk, sk = y[known], groups[known], truth[known], fraction[known], strategy[known]
                self.anytime_classifier_ = clone(base).fit(Zc, yk)
                held_any = self._held_out_scores(base, Zc, yk, gk)
                self.anytime_log_temperature_ = np.vstack([
                    fit_temperature(held_any[rows], tk[rows], fk[rows])
                    for rows in ((sk == code) | (sk < 0) for code in range(2))  # a full exploration ends either order
                ])
            if self.unknown_space == "truncated":
                S = feature_model.standardize_source(X)  # type: ignore[attr-defined]
                self.score_scale_ = _within_class_spread(S[full], truth[full])
                self._fit_unknown(S / self.score_scale_, truth, groups, fraction)
            else:
                self._fit_unknown(Z, truth, groups, fraction)
            self.distance_scale_ = 1.0
            if X_target is not None and len(X_target):
                target = self._nearest(self._score_rows(feature_model, np.asarray(X_target, dtype=np.float64)))
                # Bounded: an unlabelled set of mostly unknown objects must not teach that everything is known.
                self.distance_scale_ = float(np.clip(np.median(target) / self.known_median_, 1.0, 4.0))
        return self

    def _held_out_scores(self, base: object, Z: np.ndarray, y: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """Scores of every row by the classifier refitted without its fold (grouped k-fold), classes in ``classes_`` order."""
        held = np.zeros((len(Z), len(self.classes_)))
        splits = min(self.folds, len(np.unique(groups)))
        if splits < 2:
            raise PipelineConfigError("confidence: held-out scores need at least two visual clouds")
        for train, test in GroupKFold(n_splits=splits).split(Z, y, groups):
            if len(np.unique(y[train])) < 2:
                continue
            try:
                fold = clone(base).fit(Z[train], y[train])
            except ValueError:  # a fold too small for the classifier (k-NN: fewer rows than k): its rows stay uniform
                continue
            columns = np.searchsorted(self.classes_, fold.classes_)
            # A class missing from the fold's training rows gets the lowest score any class got.
            scores = class_scores(fold, Z[test])
            held[np.ix_(test, np.arange(len(self.classes_)))] = scores.min(axis=1, keepdims=True)
            held[np.ix_(test, columns)] = scores
        return held

    def _fit_unknown(self, Z: np.ndarray, truth: np.ndarray, groups: np.ndarray, fraction: np.ndarray) -> None:
        """``P(unknown)`` from the distance to the library, classes left out in turn (see the module docstring)."""
        known, unknown = np.full(len(Z), np.inf), np.full(len(Z), np.inf)
        for rows, d in self._distance_blocks(Z, Z):
            d[groups[rows][:, None] == groups[None, :]] = np.inf  # a row's own cloud is not the library
            known[rows] = d.min(axis=1)  # the nearest row of another cloud, of any class
            d[truth[rows][:, None] == truth[None, :]] = np.inf
            unknown[rows] = d.min(axis=1)  # the nearest row of another class: what an object left out gives
        keep_known, keep_unknown = np.isfinite(known), np.isfinite(unknown)
        if not keep_known.any() or not keep_unknown.any():
            raise PipelineConfigError("confidence: the unknown-object score needs two visual clouds of a class and two classes")
        features = np.vstack([self._unknown_features(known[keep_known], fraction[keep_known]),
                              self._unknown_features(unknown[keep_unknown], fraction[keep_unknown])])
        target = np.concatenate([np.zeros(keep_known.sum()), np.ones(keep_unknown.sum())])
        self.unknown_model_ = LogisticRegression(C=1.0, class_weight="balanced").fit(features, target)
        known_p = self.unknown_model_.predict_proba(features[target == 0])[:, 1]
        known_bin = _fraction_bin(fraction[keep_known])
        # One threshold per share of the grid pressed: a few presses of a known object sit farther from the
        # library than a full exploration does, and a single threshold would reject every known object early.
        self.thresholds_ = np.array([
            float(np.quantile(known_p[known_bin == b], self.known_kept)) if (known_bin == b).any()
            else float(np.quantile(known_p, self.known_kept))
            for b in range(len(FRACTION_BINS))
        ])
        self.threshold_ = float(self.thresholds_[-1])
        full_known = keep_known & (fraction >= 1.0)
        self.known_median_ = float(np.median(known[full_known])) if full_known.any() else float(np.median(known[keep_known]))
        self.library_ = np.ascontiguousarray(Z)

    def _context(self, fraction: np.ndarray, area: np.ndarray) -> np.ndarray:
        """The anytime classifier's columns beside the mapped descriptor: share pressed and log planned area, z-scored."""
        context = np.column_stack([np.asarray(fraction, dtype=np.float64), np.log(np.asarray(area, dtype=np.float64))])
        return np.asarray((context - self.context_mean_) / self.context_scale_)

    @staticmethod
    def _unknown_features(distance: np.ndarray, fraction: np.ndarray) -> np.ndarray:
        log_d = np.log(np.maximum(distance, 1e-6))
        onehot = np.eye(len(FRACTION_BINS))[_fraction_bin(fraction)]
        return np.column_stack([onehot, onehot * log_d[:, None]])

    def rejection_threshold(self, fraction: np.ndarray) -> np.ndarray:
        """The P(unknown) above which a sample pressed to ``fraction`` of its grid is rejected, per sample."""
        return np.asarray(self.thresholds_[_fraction_bin(fraction)])

    def _score_rows(self, feature_model: object, X: np.ndarray, mapped: np.ndarray | None = None) -> np.ndarray:
        """Target descriptors ``X`` in the unknown score's space (``mapped``: their transfer map, if already computed)."""
        if self.unknown_space == "truncated":
            return np.asarray(feature_model.standardize_target(X)) / self.score_scale_  # type: ignore[attr-defined]
        return mapped if mapped is not None else np.asarray(feature_model.map_target(X))  # type: ignore[attr-defined]

    def _distance_blocks(self, Z: np.ndarray, library: np.ndarray) -> Iterator[tuple[slice, np.ndarray]]:
        """Distances of the rows of ``Z`` to every library row, in blocks of rows: ``(rows, (len(block), len(library)))``.

        Plain numpy: scikit-learn's parallel neighbour search spins its threads on a loaded machine far longer
        than one query against a few thousand rows takes (docs/anytime.md), and the truncated distance is no
        metric its trees index.
        """
        Z = np.asarray(Z, dtype=np.float64)
        truncated = self.unknown_space == "truncated"
        per_row = len(library) * (Z.shape[1] if truncated else 1)
        step = max(1, _BLOCK_ELEMENTS // max(per_row, 1))
        cap = float(self.truncate_at) ** 2
        squared = None if truncated else np.einsum("ij,ij->i", library, library)
        for start in range(0, len(Z), step):
            rows = slice(start, start + step)
            block = Z[rows]
            if squared is None:
                difference = block[:, None, :] - library[None, :, :]
                d2 = np.minimum(difference * difference, cap).sum(axis=2)
            else:
                d2 = squared[None, :] - 2.0 * block @ library.T + np.einsum("ij,ij->i", block, block)[:, None]
            yield rows, np.sqrt(np.maximum(d2, 0.0))

    def _nearest(self, Z: np.ndarray) -> np.ndarray:
        """Distance of each row of ``Z`` (in the score's space) to the nearest library row."""
        out = np.empty(len(Z))
        for rows, d in self._distance_blocks(Z, self.library_):
            out[rows] = d.min(axis=1)
        return out

    def unknown_probability(self, S_target: np.ndarray, fraction: np.ndarray) -> np.ndarray:
        """``P(unknown)`` of target samples in the score's space (:meth:`_score_rows`) pressed to ``fraction`` of their grid."""
        distance = self._nearest(S_target) / getattr(self, "distance_scale_", 1.0)
        return np.asarray(self.unknown_model_.predict_proba(self._unknown_features(distance, fraction))[:, 1])

    def predict(self, feature_model: object, X: np.ndarray, fraction: np.ndarray | float = 1.0, *,
                anytime: bool = False, area: float | None = None, strategy: int = 0) -> Confidence:
        """Calibrated probabilities and the unknown score of target descriptors ``X``.

        ``anytime`` uses the classifier of partial explorations (the posterior after some presses,
        ``fraction`` of the grid, planned over ``area`` m^2, pressed in order ``strategy``); otherwise the
        feature model's own classifier and its temperature.
        """
        X = np.asarray(X, dtype=np.float64)
        fraction = np.broadcast_to(np.asarray(fraction, dtype=np.float64), (len(X),)).copy()
        with single_threaded_blas():
            Z = feature_model.map_target(X)  # type: ignore[attr-defined]
            if anytime and self.anytime_classifier_ is not None:
                if area is None or not area > 0:
                    raise PipelineConfigError("the anytime posterior needs the planned grid's area (m^2)")
                Zc = np.hstack([Z, self._context(fraction, np.full(len(X), float(area)))])
                scores = class_scores(self.anytime_classifier_, Zc)
                log_t = _log_temperature(self.anytime_log_temperature_[int(strategy)], fraction)
            else:
                scores = class_scores(feature_model.classifier_, Z)  # type: ignore[attr-defined]
                log_t = _log_temperature(self.log_temperature_, np.ones(len(X)))
            probabilities = softmax_probabilities(scores, np.exp(log_t))
            unknown = self.unknown_probability(self._score_rows(feature_model, X, Z), fraction)
        return Confidence(probabilities, unknown, unknown > self.rejection_threshold(fraction))

    @property
    def has_anytime(self) -> bool:
        return getattr(self, "anytime_classifier_", None) is not None
