"""The table plane filter: tactile points pressed on the table are not the object.

With a known table plane (a cell calibration's, :mod:`calibration.table`) or height
(configuration), every point below it or at most ``height_tolerance`` above it is
table: a module pressed on the table reads its contact below the table top, by its
pad's compression. Without either, the table is found as a plane by RANSAC: the lowest near-horizontal
plane that holds a sizeable share of the points. The lowest, because the top of a
flat object is a horizontal plane too, and often the larger one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.cell import upward_plane
from exploration.config import TableConfig


@dataclass(frozen=True)
class TableFit:
    """Which points are the object's, and the table plane used.

    ``keep`` is a boolean mask over the input points; the plane is ``normal . p + offset = 0``
    with the normal pointing up (None when no table was found).
    """

    keep: np.ndarray
    normal: np.ndarray | None
    offset: float | None
    method: str  # "plane", "height", "ransac" or "none" (RANSAC found no table)


def ransac_planes(
    points: np.ndarray, tolerance: float, iterations: int, max_tilt_deg: float, rng: np.random.Generator, n_planes: int = 3
) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Up to ``n_planes`` near-horizontal planes, each found on the points the previous left: (normal, offset, inliers)."""
    remaining = np.arange(len(points))
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    planes = []
    for _ in range(n_planes):
        if len(remaining) < 3:
            break
        subset = points[remaining]
        best: np.ndarray | None = None
        for _ in range(iterations):
            sample = subset[rng.choice(len(subset), 3, replace=False)]
            normal = np.cross(sample[1] - sample[0], sample[2] - sample[0])
            length = np.linalg.norm(normal)
            if length < 1e-12:
                continue
            normal = normal / length
            if abs(normal[2]) < cos_tilt:
                continue
            inliers = np.abs((subset - sample[0]) @ normal) <= tolerance
            if best is None or inliers.sum() > best.sum():
                best = inliers
        if best is None or best.sum() < 3:
            break
        normal, offset = upward_plane(subset[best])
        refined = np.abs(subset @ normal + offset) <= tolerance
        planes.append((normal, offset, remaining[refined]))
        remaining = remaining[~refined]
    return planes


def remove_table(points: np.ndarray, config: TableConfig, seed: int = 0) -> TableFit:
    """Separate table points from object points.

    Parameters
    ----------
    points : (N, 3)
        Tactile points, base frame, metres.
    config : TableConfig
        Known height or RANSAC settings; tolerance in metres.
    seed : int
        Seed of the RANSAC sampling (the filter is deterministic for a seed).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return TableFit(np.zeros(0, dtype=bool), None, None, "none")
    if config.plane is not None:
        normal, offset = np.asarray(config.plane[:3], dtype=np.float64), float(config.plane[3])
        return TableFit(points @ normal + offset > config.height_tolerance, normal, offset, "plane")
    if config.height is not None:
        keep = points[:, 2] > config.height + config.height_tolerance
        return TableFit(keep, np.array([0.0, 0.0, 1.0]), -float(config.height), "height")
    rng = np.random.default_rng(seed)
    planes = ransac_planes(points, config.tolerance, config.ransac_iterations, config.max_tilt_deg, rng)
    # A plane is a table candidate if it holds enough points and something stands on it: a flat
    # object explored without touching the table gives one plane, its own top, which must stay.
    supported = [
        p for p in planes if len(p[2]) >= config.min_inliers * len(points) and np.any(points @ p[0] + p[1] > 2 * config.tolerance)
    ]
    if not supported:
        return TableFit(np.ones(len(points), dtype=bool), None, None, "none")
    # The table is the lowest plane: compare the heights of the planes' inliers.
    normal, offset, _ = min(supported, key=lambda p: float(np.median(points[p[2], 2])))
    signed = points @ normal + offset
    return TableFit(signed > config.tolerance, normal, offset, "ransac")
