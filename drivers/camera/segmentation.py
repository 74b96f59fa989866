"""The seed's visual pipeline: remove the table plane, keep the object's Euclidean cluster.

Falco et al. segment each camera view by fitting the dominant plane with RANSAC
(the table), dropping its inliers and everything below it, and extracting
Euclidean clusters (connected components under a distance tolerance, as PCL's
``EuclideanClusterExtraction``); the object is the largest cluster. Here, clusters of a few
dozen points or more within ``part_gap`` of it are kept with it: an object of separate parts (a
clamp's handle beside its jaw, the screw inside it) is one object to the skin, which presses all
of them, and the seed's largest cluster alone would describe only its biggest part.

Both steps are seeded and vectorised: RANSAC scores many plane hypotheses at once
on a random subsample and refines the best by least squares on all its inliers;
clustering links occupied voxels of ``cluster_voxel`` side whose centroids are
within ``cluster_tolerance`` (a voxel-level approximation of point-level
clustering, exact up to one voxel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.errors import DeviceError


class SegmentationError(DeviceError):
    """A view holds no table plane or no object cluster."""


@dataclass(frozen=True)
class SegmentationParams:
    plane_threshold: float = 0.005  # m, RANSAC inlier distance (depth noise at 1 m is ~1.7 mm)
    plane_hypotheses: int = 200
    plane_sample: int = 3000  # points used to score hypotheses and refine the best
    plane_normal_hint: tuple[float, float, float] | None = None  # expected table normal, camera frame (reject walls)
    above_margin: float = 0.0015  # m: points closer to the plane than this are table ...
    # ... or closer than this times depth^2 (m^-1): the sensor's depth noise grows with z^2 (about 2.5 sigma).
    above_margin_per_depth2: float = 0.0042
    outlier_radius: float = 0.005  # m: radius outlier removal before clustering (PCL RadiusOutlierRemoval)
    outlier_min_neighbours: int = 5
    cluster_tolerance: float = 0.01  # m, PCL's ClusterTolerance
    cluster_voxel: float = 0.003  # m
    min_cluster_points: int = 50
    # Parts of one object: clusters of at least min_part_points within part_gap (m) of the object's kept points
    # join it (chains of parts too). 0 keeps the seed's largest cluster alone.
    part_gap: float = 0.02
    min_part_points: int = 30


def fit_plane_ransac(points: np.ndarray, params: SegmentationParams, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Dominant plane ``n . p + d = 0`` (unit n) of a cloud by vectorised RANSAC and least-squares refinement.

    All hypotheses are scored at once on a random subsample; the best is refined on
    that subsample's inliers.
    """
    if len(points) < 3:
        raise SegmentationError("too few points to fit a plane")
    sample = points[rng.integers(0, len(points), size=min(params.plane_sample, len(points)))]
    idx = rng.integers(0, len(sample), size=(params.plane_hypotheses, 3))
    a, b, c = sample[idx[:, 0]], sample[idx[:, 1]], sample[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    if params.plane_normal_hint is not None:
        hint = np.asarray(params.plane_normal_hint, dtype=np.float64)
        hint = hint / np.linalg.norm(hint)
        ok &= np.abs(normals @ hint) > 0.8 * np.maximum(norms, 1e-12)
    if not ok.any():
        raise SegmentationError("no plane hypothesis: the view is degenerate")
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    inliers = np.abs(sample @ normals.T + offsets) < params.plane_threshold  # (S, H)
    best = int(np.argmax(inliers.sum(axis=0)))
    n, d = normals[best], offsets[best]
    # Refine by total least squares on the sample's inliers (thousands of points: as good as all of them).
    inlier_points = sample[inliers[:, best]]
    if len(inlier_points) >= 3:
        centroid = inlier_points.mean(axis=0)
        _, _, vt = np.linalg.svd(inlier_points - centroid, full_matrices=False)
        refined = vt[2]
        if refined @ n < 0:
            refined = -refined
        n, d = refined, -float(refined @ centroid)
    return n, float(d)


def _voxelize(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupied voxels: point -> voxel index ``(N,)``, voxel centroids ``(V, 3)``, points per voxel ``(V,)``."""
    keys = np.floor(points / voxel).astype(np.int64)
    # One integer per voxel (coordinates offset to be non-negative, 21 bits each) sorts faster than unique rows.
    keys -= keys.min(axis=0)
    packed = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    _, inverse, counts = np.unique(packed, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, inverse, points)
    centroids /= counts[:, None]
    return inverse, centroids, counts


def _voxel_pairs(centroids: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of voxel centroids within ``radius`` (each unordered pair once) and their distances."""
    from scipy.spatial import cKDTree

    tree = cKDTree(centroids)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    return i, j, np.linalg.norm(centroids[i] - centroids[j], axis=1)


def _components(n: int, i: np.ndarray, j: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Connected-component label per node, relabelled so that 0 is the heaviest component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, weights=weights)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels]


def euclidean_clusters(points: np.ndarray, tolerance: float, voxel: float) -> np.ndarray:
    """Cluster label per point (connected components of voxels within ``tolerance``), ``(N,)`` int, largest first."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    inverse, centroids, counts = _voxelize(points, voxel)
    i, j, _ = _voxel_pairs(centroids, tolerance)
    return _components(len(centroids), i, j, counts)[inverse]


def _within(tree: object, points: np.ndarray, gap: float) -> bool:
    """Whether any of ``points`` lies within ``gap`` of the tree's points (a cKDTree)."""
    distances, _ = tree.query(points, distance_upper_bound=gap)  # type: ignore[attr-defined]
    return bool(np.isfinite(distances).any())


def _with_nearby_parts(
    centroids: np.ndarray, counts: np.ndarray, labels: np.ndarray, keep: np.ndarray, dense: np.ndarray,
    params: SegmentationParams,
) -> np.ndarray:
    """``keep`` (voxels of the largest cluster) grown by every cluster of at least ``min_part_points`` points whose
    voxels come within ``part_gap`` of the kept ones, until none is left (a part beside a part joins too)."""
    from scipy.spatial import cKDTree

    points_per_label = np.bincount(labels, weights=np.where(dense, counts, 0))
    candidates = [c for c in range(1, len(points_per_label)) if points_per_label[c] >= params.min_part_points]
    keep = keep.copy()
    while candidates:
        tree = cKDTree(centroids[keep])
        joined = [c for c in candidates if _within(tree, centroids[dense & (labels == c)], params.part_gap)]
        if not joined:
            break
        for c in joined:
            keep |= dense & (labels == c)
        candidates = [c for c in candidates if c not in joined]
    return keep


def segment_object(
    points: np.ndarray, params: SegmentationParams | None = None, seed: int | np.random.Generator = 0
) -> tuple[np.ndarray, tuple[np.ndarray, float]]:
    """Object points of a view: drop the table plane and what lies below it, keep the largest cluster and its parts.

    ``points`` are in the camera frame (origin at the camera, z the depth): the
    plane's normal is oriented towards the camera, so "above the table" is the
    camera's side, and the table margin grows with depth like the sensor's noise.
    Sparse points that survive the margin (noise) are removed by a radius outlier
    filter before clustering; both work on the ``cluster_voxel`` grid (densities and
    links between voxel centroids), exact up to one voxel.

    Returns
    -------
    object_points : (M, 3), plane : (normal (3,), offset) in the cloud's frame.
    """
    params = params or SegmentationParams()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    points = np.asarray(points, dtype=np.float64)
    n, d = fit_plane_ransac(points, params, rng)
    if d < 0:  # orient the normal towards the origin: the camera is above the table
        n, d = -n, -d
    height = points @ n + d
    margin = np.maximum(params.above_margin, params.above_margin_per_depth2 * points[:, 2] ** 2)
    above = points[height > margin]
    if len(above) < params.min_cluster_points:
        raise SegmentationError("nothing above the table plane")
    # One voxel grid and one neighbour search serve both the outlier filter and the clustering.
    inverse, centroids, counts = _voxelize(above, params.cluster_voxel)
    i, j, distance = _voxel_pairs(centroids, max(params.cluster_tolerance, params.outlier_radius))
    if params.outlier_min_neighbours > 0:
        # Radius outlier removal at voxel level: points within outlier_radius of a voxel, its own included.
        close = distance <= params.outlier_radius
        density = counts + np.bincount(i[close], weights=counts[j[close]], minlength=len(counts))
        density += np.bincount(j[close], weights=counts[i[close]], minlength=len(counts))
        dense = density > params.outlier_min_neighbours
    else:
        dense = np.ones(len(counts), dtype=bool)
    linked = (distance <= params.cluster_tolerance) & dense[i] & dense[j]
    labels = _components(len(counts), i[linked], j[linked], np.where(dense, counts, 0))
    keep = dense & (labels == 0)
    if params.part_gap > 0:
        keep = _with_nearby_parts(centroids, counts, labels, keep, dense, params)
    cluster = above[keep[inverse]]
    if len(cluster) < params.min_cluster_points:
        raise SegmentationError(f"largest cluster has only {len(cluster)} points")
    return cluster, (n, d)
