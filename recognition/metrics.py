"""Statistics of recognition results: accuracy intervals, confusion matrices, calibration and open-set scores.

:func:`bootstrap_ci` (percentile bootstrap over the scored clouds, seeded), :func:`cluster_bootstrap_ci`
(whole objects resampled), :func:`clopper_pearson` (exact binomial), :func:`confusion_matrix`,
:func:`expected_calibration_error` of calibrated probabilities and :func:`auroc` of an unknown-object score.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import beta, rankdata

from recognition.errors import PipelineConfigError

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


def confusion_matrix(labels: Sequence[str], truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Counts ``(L, L)``: row the true label, column the predicted one, in the order of ``labels``."""
    index = {label: i for i, label in enumerate(labels)}
    matrix = np.zeros((len(labels), len(labels)), dtype=np.int64)
    for t, p in zip(truth, predicted, strict=True):
        matrix[index[str(t)], index[str(p)]] += 1
    return matrix


def expected_calibration_error(probabilities: np.ndarray, truth: np.ndarray, bins: int = 10) -> float:
    """Expected calibration error of the top-class probability (equal-width bins over [0, 1]).

    ``truth`` holds each row's true class index into the columns of ``probabilities`` (-1 for a class
    the model lacks: its top class is then wrong). ECE = sum over bins of (share of rows) x |accuracy -
    mean confidence| (Naeini et al. 2015).
    """
    probabilities = np.asarray(probabilities, dtype=np.float64)
    if len(probabilities) == 0:
        return float("nan")
    confidence = probabilities.max(axis=1)
    correct = probabilities.argmax(axis=1) == np.asarray(truth)
    which = np.minimum((confidence * bins).astype(np.int64), bins - 1)
    total = 0.0
    for b in range(bins):
        inside = which == b
        if inside.any():
            total += inside.mean() * abs(correct[inside].mean() - confidence[inside].mean())
    return float(total)


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Area under the ROC curve of a score that should be higher on ``positive`` (ties count half)."""
    positive, negative = np.asarray(positive, dtype=np.float64), np.asarray(negative, dtype=np.float64)
    if len(positive) == 0 or len(negative) == 0:
        return float("nan")
    ranks = rankdata(np.concatenate([positive, negative]))
    return float((ranks[: len(positive)].sum() - len(positive) * (len(positive) + 1) / 2) / (len(positive) * len(negative)))
