"""Common ground of the point-cloud descriptors: the error type, input checks, the transformer base."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from recognition.errors import RecognitionError


class DescriptorError(RecognitionError):
    """A descriptor cannot be computed for a cloud (empty, too few points, degenerate, non-finite)."""


def as_cloud(points: Any, *, min_points: int = 1, what: str = "descriptor") -> np.ndarray:
    """Validate a cloud and return it as a contiguous ``(N, 3)`` float64 array.

    Raises
    ------
    DescriptorError
        If the array is not ``(N, 3)``, holds NaN/inf, or has fewer than ``min_points`` points.
    """
    try:
        cloud = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DescriptorError(f"{what}: not a numeric point array ({exc})") from None
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise DescriptorError(f"{what}: expected an (N, 3) cloud, got shape {cloud.shape}")
    if len(cloud) == 0:
        raise DescriptorError(f"{what}: empty cloud")
    if not np.isfinite(cloud).all():
        bad = int((~np.isfinite(cloud).all(axis=1)).sum())
        raise DescriptorError(f"{what}: cloud has {bad} non-finite (NaN/inf) points")
    if len(cloud) < min_points:
        raise DescriptorError(f"{what}: needs at least {min_points} points, got {len(cloud)}")
    return np.ascontiguousarray(cloud)


def spread_rank(cloud: np.ndarray, tolerance: float = 1e-5) -> int:
    """Number of directions in which the cloud has extent (0 coincident, 1 collinear, 2 planar, 3 solid).

    ``tolerance`` is relative to the largest singular value of the centred cloud: thinner than
    that, float32 grid coordinates (ESF) or covariances (SHOT, normals) resolve only rounding noise.
    """
    centred = cloud - cloud.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[0] <= 1e-12:
        return 0
    return int((singular > tolerance * singular[0]).sum())


def require_spread(cloud: np.ndarray, rank: int, what: str) -> None:
    """Raise :class:`DescriptorError` unless the cloud spans at least ``rank`` directions."""
    names = {0: "coincident", 1: "collinear", 2: "planar"}
    found = spread_rank(cloud)
    if found < rank:
        raise DescriptorError(f"{what}: all points are {names[found]}; the descriptor is undefined")


def finite_or_raise(vector: np.ndarray, what: str) -> np.ndarray:
    """Never hand back a NaN vector silently."""
    if not np.isfinite(vector).all():
        raise DescriptorError(f"{what}: the descriptor is not finite for this cloud (degenerate geometry)")
    return vector


class CloudDescriptor(TransformerMixin, BaseEstimator):
    """A scikit-learn transformer from a list of clouds to a ``(n_clouds, dim)`` matrix.

    Subclasses store their parameters in ``__init__`` only and implement :meth:`compute`.
    ``fit`` learns nothing; ``get_params()`` lists everything that affects the output.
    """

    name: ClassVar[str] = ""
    dim: ClassVar[int] = 0
    #: takes a ``sensor`` ("camera" or "skin"), which a role-aware pipeline sets from the clouds' role
    role_aware: ClassVar[bool] = False

    def fit(self, X: Iterable[np.ndarray] | None = None, y: Any = None) -> CloudDescriptor:
        """No-op: descriptors learn nothing from data."""
        return self

    def compute(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Descriptor of one ``(N, 3)`` cloud in metres, shape ``(dim,)``."""
        raise NotImplementedError

    def transform(self, X: Sequence[np.ndarray]) -> np.ndarray:
        """Descriptors of a list of clouds, ``(len(X), dim)`` float64."""
        if isinstance(X, np.ndarray) and X.ndim == 2 and X.shape[1] == 3:
            raise DescriptorError(f"{self.name}: transform takes a list of clouds; wrap a single cloud in a list")
        rows = [self.compute(cloud) for cloud in X]
        if not rows:
            return np.zeros((0, self.dim))
        return np.vstack(rows)

    def __sklearn_tags__(self):  # type: ignore[no-untyped-def]
        tags = super().__sklearn_tags__()
        tags.input_tags.two_d_array = False
        tags.requires_fit = False
        return tags
