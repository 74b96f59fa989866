"""Surface normals by PCA over a radius, with an explicit orientation convention.

The normal of a point is the eigenvector of the smallest eigenvalue of the
covariance of its neighbours within ``radius`` (itself included), as PCL's
``NormalEstimation`` computes it; points with fewer than 3 neighbours get a NaN
normal, as in PCL. The sign of a PCA normal is arbitrary, so one of these
conventions fixes it:

``"viewpoint"``
    PCL's: flip each normal toward ``viewpoint`` (default the origin). A camera
    cloud in the camera frame then gets normals pointing out of the visible
    surfaces, but a tactile cloud in the robot base frame gets normals pointing
    toward the robot base, i.e. into the top of the object: the two modalities
    disagree.
``"centroid"``
    away from the cloud's centroid. It depends on the shape only, not on the
    frame the cloud is expressed in, so visual and tactile clouds of the same
    object get the same (outward) normals. This is the convention the
    recognition pipelines use.
``"up"``
    toward +z of the cloud's own frame (the robot base's up for tactile clouds).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from recognition.errors import RecognitionError

ORIENTATIONS: tuple[str, ...] = ("viewpoint", "centroid", "up")
MIN_NEIGHBOURS = 3


class NormalError(RecognitionError):
    """Normals cannot be estimated (bad radius, unknown orientation, bad cloud)."""


def neighbourhood_moments(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Count, mean and covariance of every point's neighbours within ``radius`` (itself included).

    Returns ``(count (N,), mean (N, 3), covariance (N, 3, 3))``; computed from all pairs at once.
    """
    n = len(points)
    tree = cKDTree(points)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    owner = np.concatenate([np.arange(n), pairs[:, 0], pairs[:, 1]])
    other = np.concatenate([np.arange(n), pairs[:, 1], pairs[:, 0]])
    count = np.bincount(owner, minlength=n).astype(np.float64)
    # Moments about each point itself keep the sums small (no cancellation far from the origin).
    rel = points[other] - points[owner]
    first = np.stack([np.bincount(owner, weights=rel[:, k], minlength=n) for k in range(3)], axis=1)
    second = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            second[:, i, j] = second[:, j, i] = np.bincount(owner, weights=rel[:, i] * rel[:, j], minlength=n)
    mean_rel = first / count[:, None]
    covariance = second / count[:, None, None] - mean_rel[:, :, None] * mean_rel[:, None, :]
    return count, points + mean_rel, covariance


def orient_normals(
    points: np.ndarray,
    normals: np.ndarray,
    orientation: str = "viewpoint",
    viewpoint: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Flip ``normals`` (N, 3) in place of a copy to follow ``orientation`` (see the module docstring)."""
    if orientation == "viewpoint":
        reference = np.asarray(viewpoint, dtype=np.float64).reshape(3) - points
    elif orientation == "centroid":
        reference = points - points.mean(axis=0)
    elif orientation == "up":
        reference = np.broadcast_to(np.array([0.0, 0.0, 1.0]), points.shape)
    else:
        raise NormalError(f"unknown normal orientation {orientation!r}; expected one of {', '.join(ORIENTATIONS)}")
    flip = np.einsum("ij,ij->i", normals, reference) < 0
    out = normals.copy()
    out[flip] *= -1.0
    return out


def estimate_normals(
    points: np.ndarray,
    radius: float = 0.01,
    orientation: str = "viewpoint",
    viewpoint: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Unit normals ``(N, 3)`` by PCA over ``radius`` (metres); NaN rows where fewer than 3 neighbours.

    Raises
    ------
    NormalError
        If ``radius`` is not positive or ``orientation`` is unknown.
    """
    if not radius > 0:
        raise NormalError(f"normal radius must be positive, got {radius}")
    if orientation not in ORIENTATIONS:
        raise NormalError(f"unknown normal orientation {orientation!r}; expected one of {', '.join(ORIENTATIONS)}")
    points = np.asarray(points, dtype=np.float64)
    count, _, covariance = neighbourhood_moments(points, radius)
    _, vectors = np.linalg.eigh(covariance)
    normals = vectors[:, :, 0]
    normals = orient_normals(points, normals, orientation, viewpoint)
    normals[count < MIN_NEIGHBOURS] = np.nan
    return normals
