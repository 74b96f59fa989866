"""Metric shape features both sensors measure alike (the ``touch-shape`` descriptor's).

A tactile cloud is a set of module centres at the heights the skin was pressed to; a visual
cloud, explored virtually (:func:`recognition.touch.virtual_exploration`), is the same kind of
set. :func:`shape_features` describes such a set in the table frame with quantities in metres
that do not depend on the object's position or its yaw on the table:

- the touched region (every point painted as its module's ``pitch`` x ``pitch`` square on a
  raster): its area, principal extents (length, width), convex-hull solidity, perimeter,
  number of holes (rings and frames), and the histogram of its points' distances from its
  centroid and between pairs of its points, in fixed metric bins;
- the height above the table: robust maximum, median, spread, the histogram in fixed metric
  bins (thin plates to tall boxes), the share of the region within 2 mm of the top (a plateau),
  and the slope and residual of a plane fitted to the heights (wedges and domes).

Sizes are logarithms of metres (a scale change is a shift, and objects that differ only in size
stay apart by the same amount at every scale).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from recognition.touch import TouchError

#: height bin edges above the table (m)
HEIGHT_EDGES = np.array([0.0, 0.002, 0.004, 0.007, 0.010, 0.015, 0.020, 0.030, 0.045, 0.070, np.inf])
#: radial bin edges from the region's centroid (m)
RADIAL_EDGES = np.array([0.0, 0.01, 0.02, 0.03, 0.045, 0.06, 0.08, 0.10, 0.13, np.inf])
#: pairwise distance bin edges (m)
PAIR_EDGES = np.array([0.0, 0.01, 0.02, 0.035, 0.05, 0.07, 0.10, 0.14, 0.20, np.inf])
_PAIRS = 4000


def _log(value: float, floor: float = 1e-4) -> float:
    return math.log(max(value, floor))


def _region(points: np.ndarray, pitch: float, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Raster of the region the modules covered (each point a pitch x pitch square) and its cell centres."""
    xy = points[:, :2]
    half = pitch / 2
    origin = xy.min(axis=0) - half - 2 * cell
    shape = tuple(np.ceil((xy.max(axis=0) - origin + half + 2 * cell) / cell).astype(int) + 1)
    mask = np.zeros(shape, dtype=bool)
    index = np.floor((xy - origin) / cell).astype(np.int64)
    mask[index[:, 0], index[:, 1]] = True
    radius = max(0, int(round(half / cell)))
    if radius:
        mask = ndimage.binary_dilation(mask, structure=np.ones((2 * radius + 1, 2 * radius + 1), dtype=bool))
    ij = np.argwhere(mask)
    return mask, origin + (ij + 0.5) * cell


def shape_features(points_table: np.ndarray, *, pitch: float = 0.05 / 6, cell: float = 0.002, seed: int = 0) -> np.ndarray:
    """Metric features of a touch-like cloud in the table frame (see the module docstring), ``(dim,)``.

    Raises
    ------
    TouchError
        With fewer than 3 points.
    """
    cloud = np.asarray(points_table, dtype=np.float64)
    if len(cloud) < 3:
        raise TouchError(f"needs at least 3 touched points, got {len(cloud)}")
    mask, cells = _region(cloud, pitch, cell)
    area = len(cells) * cell * cell
    centred = cells - cells.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov(centred.T))
    along = centred @ vectors[:, ::-1]
    length, width = (float(np.ptp(along[:, k])) + cell for k in (0, 1))
    try:
        hull_area = float(ConvexHull(cells).volume) if len(cells) >= 3 else area
    except QhullError:
        hull_area = area
    solidity = min(1.0, area / max(hull_area, area, 1e-12))
    boundary = mask & ~ndimage.binary_erosion(mask)
    perimeter = float(boundary.sum()) * cell
    holes_mask = ndimage.binary_fill_holes(mask) & ~mask
    labelled, n_holes = ndimage.label(holes_mask)
    hole_sizes = ndimage.sum(holes_mask, labelled, range(1, n_holes + 1)) * cell * cell if n_holes else np.zeros(0)
    real_holes = int((hole_sizes >= 4 * cell * cell * 4).sum())  # ignore pinholes of the raster (< 16 mm^2)
    hole_area = float(hole_sizes.sum())
    radial = np.linalg.norm(centred, axis=1)
    radial_hist = np.histogram(radial, RADIAL_EDGES)[0] / len(radial)
    rng = np.random.default_rng(seed)
    a, b = rng.integers(0, len(cells), (2, _PAIRS))
    pairs = np.linalg.norm(cells[a] - cells[b], axis=1)
    pair_hist = np.histogram(pairs, PAIR_EDGES)[0] / _PAIRS

    z = cloud[:, 2]
    top = float(np.percentile(z, 98))
    height_hist = np.histogram(np.clip(z, 0.0, None), HEIGHT_EDGES)[0] / len(z)
    plateau = float(np.mean(z >= top - 0.002))
    design = np.column_stack([cloud[:, 0] - cloud[:, 0].mean(), cloud[:, 1] - cloud[:, 1].mean(), np.ones(len(z))])
    coefficients, *_ = np.linalg.lstsq(design, z, rcond=None)
    slope = float(np.hypot(coefficients[0], coefficients[1]))
    residual = float(np.std(z - design @ coefficients))
    features = [
        _log(area, 1e-6), _log(length), _log(width), width / max(length, 1e-9), solidity,
        _log(perimeter), perimeter / max(math.sqrt(area), 1e-9),
        float(min(real_holes, 3)), hole_area / max(area + hole_area, 1e-12),
        _log(top), _log(float(np.median(z))), _log(float(np.std(z)), 1e-5), plateau, min(slope, 2.0), _log(residual, 1e-5),
        _log(top * area, 1e-8),
    ]
    return np.concatenate([np.asarray(features), height_hist, radial_hist, pair_hist])


#: length of :func:`shape_features`' vector
SHAPE_DIM = 16 + (len(HEIGHT_EDGES) - 1) + (len(RADIAL_EDGES) - 1) + (len(PAIR_EDGES) - 1)
