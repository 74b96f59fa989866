"""Ensemble of Shape Functions (ESF, Wohlkinger & Vincze 2011), computed as PCL's ``ESFEstimation``.

The cloud is centred on its centroid and scaled so that the farthest point lies
32 grid units away; a 64^3 occupancy grid marks the 3x3x3 block around every
point's cell. 20000 random point triples are drawn; each of the three sides is
walked cell by cell with 3-D Bresenham and classified IN (every visited cell
but at most one occupied), OUT (at most 7 occupied) or MIXED. Ten 64-bin
histograms follow (A3, D3 and D2 split by IN/OUT/MIXED plus the D2 occupancy
ratio), weighted as PCL weights them and normalised to sum 1.

PCL reseeds ``rand`` from the clock on every call; here the triples come from a
seeded generator, so the same cloud and seed give the same vector.
"""

from __future__ import annotations

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, as_cloud, finite_or_raise, require_spread

GRID = 64
HALF = 32
BINS = 64
N_TRIPLES = 20000
# Heron's area^2 threshold (grid units^4) below which PCL redraws a triple.
MIN_AREA_SQUARED = 0.001
# Histogram weights in PCL's output order: A3 in/out/mix, D3 in/out/mix, D2 in/out/mix, D2 ratio.
HISTOGRAM_WEIGHTS = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 1.0, 0.5, 2.0, 2.0, 1.0])
# Upper bound on drawn triples before a cloud is declared degenerate (PCL would loop forever).
MAX_DRAWS = 2_000_000

LINE_IN, LINE_OUT, LINE_MIXED = 0, 1, 2


def _bresenham_offsets() -> np.ndarray:
    """``table[L * 64 + m, k]``: secondary-axis offset after ``k`` driving steps of a line of length L, |delta| m.

    PCL's integer Bresenham (error ``2m - L`` stepped by ``2m``, corrected by ``2L``) moves the
    secondary axis to ``ceil((2 m k - L) / (2 L))`` at step ``k``; the driving axis itself
    (``m == L``) gives ``k``. Rows with ``L = 0`` stay at the start cell.
    """
    lengths = np.arange(GRID)[:, None, None]
    deltas = np.arange(GRID)[None, :, None]
    # Steps past the last visited cell repeat it, so padded columns never leave the grid.
    steps = np.minimum(np.arange(GRID)[None, None, :], np.maximum(lengths, 1) - 1)
    numerator = 2 * deltas * steps - lengths
    denominator = 2 * np.maximum(lengths, 1)
    table = -((-numerator) // denominator)
    table = np.where(lengths == 0, 0, table)
    return table.reshape(GRID * GRID, GRID).astype(np.int32)


_OFFSETS = _bresenham_offsets()
_STRIDES = np.array([GRID * GRID, GRID, 1], dtype=np.int32)
# Flat-index steps per axis, rows ``[sign * 4096 + L * 64 + m]`` (sign 1 = negative delta): walking a
# line is then three row gathers and adds.
_STEPS = [np.concatenate([_OFFSETS * stride, -_OFFSETS * stride]).astype(np.int32) for stride in _STRIDES]
# Contiguous copies per line-length bucket (8, 16, ..., 64 steps).
_BUCKET_STEPS = [tuple(np.ascontiguousarray(s[:, :width]) for s in _STEPS) for width in range(8, GRID + 1, 8)]
_CHUNK_CELLS = 1 << 16  # cells per chunk: the temporaries stay in cache
_BYTE_SUM = np.uint64(0x0101010101010101)  # (word * this) >> 56 = sum of the word's 8 bytes (each <= 1)


def grid_cells(scaled: np.ndarray) -> np.ndarray:
    """PCL's cell of a scaled coordinate: ``floor(v) + 32`` for ``v < 0``, else ``ceil(v) + 31``."""
    cells = np.where(scaled < 0, np.floor(scaled) + HALF, np.ceil(scaled) + HALF - 1)
    return cells.astype(np.int32)


def occupancy_grid(cells: np.ndarray) -> np.ndarray:
    """Flattened 64^3 grid (x-major) with the 3x3x3 block around every cell marked, clipped to the grid."""
    padded = GRID + 2
    grid = np.zeros(padded**3, dtype=np.uint8)
    flat = (cells[:, 0] + 1) * padded * padded + (cells[:, 1] + 1) * padded + (cells[:, 2] + 1)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                grid[flat + (dx * padded * padded + dy * padded + dz)] = 1
    return np.ascontiguousarray(grid.reshape(padded, padded, padded)[1:-1, 1:-1, 1:-1]).reshape(-1)


def walk_lines(lut: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Occupied and visited cell counts of every line, walked as PCL's ``lci`` walks them.

    PCL visits ``max(L, 1)`` cells (``L`` the largest axis delta): the start cell and the
    Bresenham steps up to, but excluding, the end cell. All lines are walked at once, sorted into
    buckets of similar length (so that little padding is evaluated) and cut into cache-sized
    chunks. Padded steps repeat the last visited cell, whose count is then taken off again.
    """
    delta = end - start
    magnitude = np.abs(delta)
    length = magnitude.max(axis=1)
    visited = np.maximum(length, 1)
    bucket = ((visited - 1) >> 3).astype(np.int8)
    order = np.argsort(bucket, kind="stable")  # radix sort for int8
    rows = (length[:, None] * GRID + magnitude + (delta < 0) * (GRID * GRID))[order]
    start_flat = (start[:, 0] * (GRID * GRID) + start[:, 1] * GRID + start[:, 2])[order]
    visited_sorted = visited[order]
    occupied_sorted = np.empty(len(start), dtype=np.int64)
    bounds = np.r_[0, np.cumsum(np.bincount(bucket, minlength=len(_BUCKET_STEPS)))]
    for b, (steps_x, steps_y, steps_z) in enumerate(_BUCKET_STEPS):
        width = steps_x.shape[1]
        chunk = max(1, _CHUNK_CELLS // width)
        for low in range(bounds[b], bounds[b + 1], chunk):
            sel = slice(low, min(low + chunk, bounds[b + 1]))
            r = rows[sel]
            flat = np.take(steps_x, r[:, 0], axis=0)
            flat += np.take(steps_y, r[:, 1], axis=0)
            flat += np.take(steps_z, r[:, 2], axis=0)
            flat += start_flat[sel, None]
            inside = np.take(lut, flat)
            # Rows are multiples of 8 cells of 0/1 bytes: sum 8 at a time as the bytes of a uint64.
            words = inside.view(np.uint64)
            counts = ((words * _BYTE_SUM) >> np.uint64(56)).sum(axis=1)
            occupied_sorted[sel] = counts - (width - visited_sorted[sel]) * inside[:, -1]
    occupied = np.empty_like(occupied_sorted)
    occupied[order] = occupied_sorted
    return occupied, visited.astype(np.int64)


def classify_lines(occupied: np.ndarray, visited: np.ndarray) -> np.ndarray:
    """IN if at most one visited cell is empty, else OUT if at most 7 are occupied, else MIXED."""
    return np.where(occupied >= visited - 1, LINE_IN, np.where(occupied <= 7, LINE_OUT, LINE_MIXED))


def _round(values: np.ndarray) -> np.ndarray:
    # PCL rounds half up (floor(x + 0.5)).
    return np.floor(values + 0.5).astype(np.int64)


def _draw_triples(points: np.ndarray, rng: np.random.Generator, n_triples: int) -> tuple[np.ndarray, ...]:
    """Valid triples as PCL accepts them: distinct indices, Heron area^2 > 0.001.

    Returns the index triples ``(n, 3)``, their angle bins ``(n, 3)`` (angles at p1, p3, p2,
    folded to [0, pi/2]), the side lengths ``a = |p1p2|``, ``b = |p1p3|``, ``c = |p2p3|`` and
    the area^2, all in grid units.
    """
    n = len(points)
    coords = [np.ascontiguousarray(points[:, k]) for k in range(3)]
    chunks: list[tuple[np.ndarray, ...]] = []
    have = 0
    drawn = 0
    while have < n_triples:
        if drawn >= MAX_DRAWS:
            raise DescriptorError(
                f"esf: only {have} of {n_triples} non-degenerate triangles in {drawn} random triples; "
                "the cloud is (nearly) collinear or coincident"
            )
        batch = max(4096, int((n_triples - have) * 1.25))
        drawn += batch
        idx = rng.integers(0, n, size=(batch, 3), dtype=np.int32)
        idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
        i1, i2, i3 = idx[:, 0], idx[:, 1], idx[:, 2]
        # Component arrays: v21 = p2 - p1, v31 = p3 - p1, v23 = p2 - p3.
        p1 = [x[i1] for x in coords]
        p2 = [x[i2] for x in coords]
        p3 = [x[i3] for x in coords]
        v21 = [q - p for p, q in zip(p1, p2, strict=True)]
        v31 = [q - p for p, q in zip(p1, p3, strict=True)]
        v23 = [p - q for p, q in zip(p2, p3, strict=True)]
        # Heron's area^2 as PCL thresholds it, evaluated as |v21 x v31|^2 / 4: the same value without
        # Heron's float cancellation, which lets rounding noise pass for a triangle on collinear points.
        cx = v21[1] * v31[2] - v21[2] * v31[1]
        cy = v21[2] * v31[0] - v21[0] * v31[2]
        cz = v21[0] * v31[1] - v21[1] * v31[0]
        area_sq = 0.25 * (cx * cx + cy * cy + cz * cz)
        a = np.sqrt(v21[0] * v21[0] + v21[1] * v21[1] + v21[2] * v21[2])
        b = np.sqrt(v31[0] * v31[0] + v31[1] * v31[1] + v31[2] * v31[2])
        c = np.sqrt(v23[0] * v23[0] + v23[1] * v23[1] + v23[2] * v23[2])
        with np.errstate(divide="ignore", invalid="ignore"):  # degenerate rows are dropped below
            cosines = np.abs(
                np.stack(
                    [
                        (v21[0] * v31[0] + v21[1] * v31[1] + v21[2] * v31[2]) / (a * b),
                        (v23[0] * v31[0] + v23[1] * v31[1] + v23[2] * v31[2]) / (c * b),
                        (v23[0] * v21[0] + v23[1] * v21[1] + v23[2] * v21[2]) / (c * a),
                    ],
                    axis=1,
                )
            )
        # PCL redraws when rounding pushes |cos| past 1 (acos gives NaN): the same triples are dropped here.
        ok = np.flatnonzero((area_sq > MIN_AREA_SQUARED) & (cosines <= 1.0).all(axis=1))
        bins = _round(np.arccos(cosines[ok]) * np.float32((BINS - 1) / (np.pi / 2)))
        chunks.append((idx[ok], bins, a[ok], b[ok], c[ok], area_sq[ok]))
        have += len(ok)
    return tuple(np.concatenate(parts)[:n_triples] for parts in zip(*chunks, strict=True))


def scale_to_grid(points: np.ndarray) -> np.ndarray:
    """Centre on the centroid and scale so that the farthest point is 32 grid units away."""
    centred = points - points.mean(axis=0)
    radius = np.linalg.norm(centred, axis=1).max()
    if not radius > 0:
        raise DescriptorError("esf: all points coincide")
    # float32 as PCL computes (its cell rule and the triangle tests run on float coordinates)
    return (centred * (HALF / radius)).astype(np.float32)


def esf_histogram(points: np.ndarray, rng: np.random.Generator, n_triples: int = N_TRIPLES) -> np.ndarray:
    """The 640-bin ESF of a validated cloud (see the module docstring)."""
    scaled = scale_to_grid(points)
    cells = grid_cells(scaled)
    lut = occupancy_grid(cells)
    triples, angle_bins, a, b, c, area_sq = _draw_triples(scaled, rng, n_triples)
    d3 = np.sqrt(np.sqrt(area_sq))

    # Lines in PCL's order per triple: p1->p2 (side a), p1->p3 (side b), p2->p3 (side c).
    c1, c2, c3 = cells[triples[:, 0]], cells[triples[:, 1]], cells[triples[:, 2]]
    occupied, visited = walk_lines(lut, np.concatenate([c1, c1, c2]), np.concatenate([c2, c3, c3]))
    line_class = classify_lines(occupied, visited)
    n = len(triples)
    occupied3 = occupied.reshape(3, n)
    visited3 = visited.reshape(3, n)
    occupied_sum = occupied3.sum(axis=0)
    visited_sum = visited3.sum(axis=0)
    triangle_class = np.where(occupied_sum <= 21, LINE_OUT, np.where(visited_sum - occupied_sum < 4, LINE_IN, LINE_MIXED))

    # Histogram rows: A3 in/out/mix 0-2, D3 in/out/mix 3-5, D2 in/out/mix 6-8, D2 ratio 9 (classes are 0/1/2).
    # A3: each angle weighted by the visited length of the opposite side / 32;
    # th1 (at p1) faces side c, th2 (at p3) faces side a, th3 (at p2) faces side b.
    a3_index = (triangle_class[:, None] * BINS + angle_bins).ravel()
    a3_weight = np.stack([visited3[2], visited3[0], visited3[1]], axis=1).ravel() / 32.0
    # D3: sqrt(area) binned by its maximum; D2: side lengths binned by their maximum, by line class.
    d3_index = (3 + triangle_class) * BINS + _round(d3 * ((BINS - 1) / d3.max()))
    d2 = np.concatenate([a, b, c])
    d2_index = (6 + line_class) * BINS + _round(d2 * ((BINS - 1) / d2.max()))
    mixed = line_class == LINE_MIXED
    ratio_index = 9 * BINS + _round(occupied[mixed] / visited[mixed] * (BINS - 1))
    counts = np.bincount(np.concatenate([d3_index, d2_index, ratio_index]), minlength=10 * BINS)
    hist = (counts + np.bincount(a3_index, weights=a3_weight, minlength=10 * BINS)).reshape(10, BINS)

    vector = (hist * HISTOGRAM_WEIGHTS[:, None]).reshape(-1)
    total = vector.sum()
    if not total > 0:
        raise DescriptorError("esf: empty histogram")
    return vector / total


class ESF(CloudDescriptor):
    """ESF global descriptor (640 bins summing to 1), as PCL's ``ESFEstimation``.

    Parameters
    ----------
    seed : int or None
        Seed of the triple sampler; the same cloud and seed give the same vector.
        ``None`` draws fresh entropy on every call (like PCL's clock reseeding).
    n_triples : int
        Number of random point triples (PCL: 20000).
    """

    name = "esf"
    dim = 640
    min_points = 3

    def __init__(self, seed: int | None = 0, n_triples: int = N_TRIPLES) -> None:
        self.seed = seed
        self.n_triples = n_triples

    def compute(self, points: np.ndarray) -> np.ndarray:
        cloud = as_cloud(points, min_points=self.min_points, what=self.name)
        require_spread(cloud, 2, self.name)
        rng = np.random.default_rng(self.seed)
        return finite_or_raise(esf_histogram(cloud, rng, self.n_triples), self.name)
