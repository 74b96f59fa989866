"""Global PFH (125) and FPFH (33): PCL's pair features, computed once for the whole cloud.

Pair features (PCL's ``computePairFeatures``): for points ``p1, p2`` with normals
``n1, n2`` the source is the point whose normal makes the smaller angle with the
connecting line; in the Darboux frame ``u = n_s``, ``v = d x u``, ``w = u x v``:
``f1 = atan2(w . n_t, u . n_t)``, ``f2 = v . n_t``, ``f3 = u . d / |d|``.

Global variants, as the seed's comparison set needs one vector per cloud:

``PFH``
    PFH at the centroid with a support that covers the cloud, i.e. the
    histogram of the pair features of all point pairs of the cloud (5 bins per
    feature, PCL's ``f1 + 5 f2 + 25 f3`` layout, summing to 100). All pairs are
    ``O(N^2)``; ``n_pairs`` pairs are drawn at random (seeded) instead.
``FPFH``
    FPFH at the centroid with a support that covers the cloud, as PCL weights
    it: ``sum_k SPFH(p_k) / |p_k - c|^2`` over every point ``p_k``, each of the
    three 11-bin sub-histograms normalised to 100. ``SPFH(p_k)`` pairs ``p_k``
    with its neighbours within the same support (the whole cloud), estimated
    from ``n_partners`` random partners per point.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, as_cloud, finite_or_raise, require_spread
from recognition.normals import ORIENTATIONS, estimate_normals


def pair_features(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PCL's (f1, f2, f3) for rows of point pairs, ``(n, 3)``, and a validity mask (distinct, non-parallel)."""
    d = p2 - p1
    length = np.linalg.norm(d, axis=1)
    valid = length > 0
    length = np.where(valid, length, 1.0)
    angle1 = np.einsum("ij,ij->i", n1, d) / length
    angle2 = np.einsum("ij,ij->i", n2, d) / length
    swap = np.arccos(np.clip(np.abs(angle1), 0, 1)) > np.arccos(np.clip(np.abs(angle2), 0, 1))
    source = np.where(swap[:, None], n2, n1)
    target = np.where(swap[:, None], n1, n2)
    d = np.where(swap[:, None], -d, d)
    f3 = np.where(swap, -angle2, angle1)
    v = np.cross(d, source)
    v_norm = np.linalg.norm(v, axis=1)
    valid &= v_norm > 0
    v = v / np.where(v_norm > 0, v_norm, 1.0)[:, None]
    w = np.cross(source, v)
    f2 = np.einsum("ij,ij->i", v, target)
    f1 = np.arctan2(np.einsum("ij,ij->i", w, target), np.einsum("ij,ij->i", source, target))
    return np.stack([f1, f2, f3], axis=1), valid


def feature_bins(features: np.ndarray, n_bins: int) -> np.ndarray:
    """PCL's binning: f1 in [-pi, pi], f2 and f3 in [-1, 1], ``floor(n * fraction)`` clamped."""
    fractions = np.stack(
        [(features[:, 0] + np.pi) / (2 * np.pi), (features[:, 1] + 1) * 0.5, (features[:, 2] + 1) * 0.5], axis=1
    )
    return np.clip(np.floor(n_bins * fractions).astype(np.int64), 0, n_bins - 1)


class _NormalsMixin:
    normal_radius: float
    normal_orientation: str
    viewpoint: tuple[float, float, float]
    name: ClassVar[str]

    def _cloud_and_normals(self, points: np.ndarray, min_points: int) -> tuple[np.ndarray, np.ndarray]:
        cloud = as_cloud(points, min_points=min_points, what=self.name)
        if self.normal_orientation not in ORIENTATIONS:
            raise DescriptorError(f"{self.name}: unknown normal orientation {self.normal_orientation!r}")
        if not self.normal_radius > 0:
            raise DescriptorError(f"{self.name}: normal radius must be positive, got {self.normal_radius}")
        require_spread(cloud, 2, self.name)
        normals = estimate_normals(cloud, self.normal_radius, self.normal_orientation, self.viewpoint)
        finite = np.isfinite(normals).all(axis=1)
        if finite.sum() < min_points:
            raise DescriptorError(f"{self.name}: only {int(finite.sum())} points have a normal (radius {self.normal_radius:g} m)")
        return cloud[finite], normals[finite]


class PFH(_NormalsMixin, CloudDescriptor):
    """Global PFH (125 bins summing to 100): pair features of point pairs drawn from the whole cloud.

    Parameters
    ----------
    seed : int or None
        Seed of the pair sampler.
    n_pairs : int
        Number of random point pairs.
    normal_radius, normal_orientation, viewpoint
        Normal estimation (see :mod:`recognition.normals`).
    """

    name = "pfh"
    dim = 125
    n_split = 5

    def __init__(
        self,
        seed: int | None = 0,
        n_pairs: int = 20000,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.seed = seed
        self.n_pairs = n_pairs
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint

    def compute(self, points: np.ndarray) -> np.ndarray:
        cloud, normals = self._cloud_and_normals(points, 3)
        rng = np.random.default_rng(self.seed)
        i = rng.integers(0, len(cloud), self.n_pairs)
        j = rng.integers(0, len(cloud), self.n_pairs)
        features, valid = pair_features(cloud[i], normals[i], cloud[j], normals[j])
        if not valid.any():
            raise DescriptorError("pfh: no valid point pair (degenerate cloud)")
        bins = feature_bins(features[valid], self.n_split)
        index = bins[:, 0] + self.n_split * bins[:, 1] + self.n_split**2 * bins[:, 2]
        histogram = np.bincount(index, minlength=self.dim).astype(np.float64)
        return finite_or_raise(histogram * (100.0 / valid.sum()), self.name)


class FPFH(_NormalsMixin, CloudDescriptor):
    """Global FPFH (3 x 11 bins, each summing to 100) at the centroid, support covering the cloud.

    Parameters
    ----------
    seed : int or None
        Seed of the partner sampler.
    n_partners : int
        Random partners per point for its SPFH.
    normal_radius, normal_orientation, viewpoint
        Normal estimation (see :mod:`recognition.normals`).
    """

    name = "fpfh"
    dim = 33
    n_bins = 11

    def __init__(
        self,
        seed: int | None = 0,
        n_partners: int = 32,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.seed = seed
        self.n_partners = n_partners
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint

    def compute(self, points: np.ndarray) -> np.ndarray:
        cloud, normals = self._cloud_and_normals(points, 3)
        n = len(cloud)
        rng = np.random.default_rng(self.seed)
        owner = np.repeat(np.arange(n), self.n_partners)
        partner = rng.integers(0, n, len(owner))
        features, valid = pair_features(cloud[owner], normals[owner], cloud[partner], normals[partner])
        owner, bins = owner[valid], feature_bins(features[valid], self.n_bins)
        per_point = np.bincount(owner, minlength=n).astype(np.float64)
        flat = owner[:, None] * (3 * self.n_bins) + np.arange(3) * self.n_bins + bins
        spfh = np.bincount(flat.ravel(), minlength=n * 3 * self.n_bins).astype(np.float64).reshape(n, 3, self.n_bins)
        spfh *= (100.0 / np.maximum(per_point, 1.0))[:, None, None]
        sq_dist = ((cloud - cloud.mean(axis=0)) ** 2).sum(axis=1)
        weight = np.where((sq_dist > 0) & (per_point > 0), 1.0 / np.where(sq_dist > 0, sq_dist, 1.0), 0.0)
        histogram = np.einsum("i,ikb->kb", weight, spfh)
        totals = histogram.sum(axis=1, keepdims=True)
        if not (totals > 0).all():
            raise DescriptorError("fpfh: no valid point pair (degenerate cloud)")
        return finite_or_raise((histogram * (100.0 / totals)).reshape(-1), self.name)
