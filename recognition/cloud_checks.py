"""Whether a cloud has a shape to recognise, checked before it is equalized and described.

Equalization hides degenerate input: MLS grows a disc around every point, so 200 identical
points become a small patch and a line of points a strip, and both then got a confident label.
A cloud is refused (:class:`~recognition.errors.DegenerateCloudError`, naming it) when it has

- fewer than :data:`MIN_POINTS` points (MLS needs a point with three neighbours);
- an extent beyond :data:`MAX_EXTENT_M`: clouds are in metres and the objects span centimetres,
  so this is an outlier (one point at 1e30) or a file in other units;
- all its points within :data:`MIN_SPREAD_M` of one point (coincident) or of one line (collinear).

A flat cloud is not degenerate: a tactile cloud of a flat object is planar.
"""

from __future__ import annotations

import numpy as np

from recognition.errors import DegenerateCloudError

#: the fewest points a cloud needs (MLS fits its surface to a point and three neighbours)
MIN_POINTS = 4
#: metres; far beyond any object on a table, far below a cloud in millimetres or with an outlier at 1e30
MAX_EXTENT_M = 10.0
#: metres; points closer than this to one point or one line have no shape (well below any sensor's resolution)
MIN_SPREAD_M = 1e-6


def check_recognisable(points: np.ndarray, where: str) -> None:
    """Raise :class:`~recognition.errors.DegenerateCloudError` naming ``where`` unless ``points`` has a shape.

    ``points`` is an ``(N, 3)`` array of finite coordinates in metres.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < MIN_POINTS:
        raise DegenerateCloudError(f"{where}: {n} point(s); recognition needs at least {MIN_POINTS}")
    with np.errstate(over="ignore", invalid="ignore"):  # a coordinate near the float limit: the extent is inf
        extent = float(np.max(np.ptp(points, axis=0)))
    if not extent <= MAX_EXTENT_M:
        raise DegenerateCloudError(
            f"{where}: the cloud spans {extent:.3g} m, more than {MAX_EXTENT_M:g} m; clouds are in metres "
            "(an outlier far from the object, or a file in other units?)"
        )
    centred = points - points.mean(axis=0)
    # Standard deviations along the principal axes, largest first (metres).
    spread = np.sqrt(np.clip(np.linalg.eigvalsh(centred.T @ centred / n), 0.0, None))[::-1]
    if spread[0] < MIN_SPREAD_M:
        raise DegenerateCloudError(f"{where}: all {n} points are coincident (within {MIN_SPREAD_M * 1e6:g} um); no shape")
    if spread[1] < MIN_SPREAD_M:
        raise DegenerateCloudError(f"{where}: all {n} points are collinear (within {MIN_SPREAD_M * 1e6:g} um of one line)")
