"""Anytime recognition: press orders, and what the first presses of a virtual exploration feel.

A recognition after every press needs a recognizer that has seen what a *part* of an
exploration feels like. The touch-bridge pipelines train on virtual explorations of the visual
clouds (:func:`recognition.touch.virtual_presses`); the same explorations, cut after their first
``k`` presses in the order the cell will press them, are partial explorations labelled by the
visual side alone. :func:`partial_descriptors` makes them; :mod:`recognition.confidence` trains
and calibrates the posterior on them.

Two press orders over a planned grid (:data:`STRATEGIES`):

``grid``
    the serpentine of ``vtac explore``: rows along x one after the other along y, every
    other row reversed.
``active``
    coarse to fine: the vertex nearest the grid's centre first, then each time the vertex
    farthest from every vertex pressed so far (ties to the lowest index). The skin is 5 cm
    wide and a grid step 1 cm, so the first presses of this order already cover the whole
    object at the skin's width, and the later ones fill in between; the shape features of
    the contacts so far settle in a few presses instead of after the last row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from recognition.descriptors.base import DescriptorError
from recognition.errors import PipelineConfigError

STRATEGIES = ("grid", "active")
#: presses before the first anytime decision by default: fewer feel too little of any object to name it
#: (chosen on the tuning benchmark T with the stop probability, docs/anytime.md)
MIN_PRESSES = 5
#: the shortest prefix of a virtual exploration the anytime posterior is trained on (presses)
SHORTEST_PREFIX = 3
#: prefix lengths drawn per visual cloud and strategy for the partial explorations
PREFIXES_PER_ORDER = 3


def press_order(rows: Sequence[int] | np.ndarray, cols: Sequence[int] | np.ndarray, strategy: str) -> np.ndarray:
    """The order of a grid's vertices for ``strategy``, an index array into ``rows``/``cols``.

    Parameters
    ----------
    rows, cols : (V,) int arrays
        Grid indices of every vertex (row along y, column along x), in any order.
    strategy : {"grid", "active"}
        See the module docstring.
    """
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    if rows.shape != cols.shape or rows.ndim != 1:
        raise PipelineConfigError("press_order: rows and cols must be two index arrays of one length")
    if strategy == "grid":
        along = np.where(rows % 2 == 0, cols, -cols)  # every other row reversed
        return np.lexsort((along, rows))
    if strategy != "active":
        raise PipelineConfigError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    xy = np.column_stack([cols, rows]).astype(np.float64)
    centre = (xy.min(axis=0) + xy.max(axis=0)) / 2
    first = int(np.argmin(np.sum((xy - centre) ** 2, axis=1)))
    order = [first]
    nearest = np.sum((xy - xy[first]) ** 2, axis=1)
    for _ in range(len(xy) - 1):
        nearest[order[-1]] = -1.0
        pick = int(np.argmax(nearest))  # the first of equal distances: deterministic
        order.append(pick)
        nearest = np.minimum(nearest, np.sum((xy - xy[pick]) ** 2, axis=1))
    return np.asarray(order, dtype=np.int64)


def grid_indices(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the vertices of a :class:`~recognition.touch.VirtualPresses` grid (vertex ``i * ny + j``)."""
    nx, ny = shape
    cols, rows = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return rows.ravel(), cols.ravel()


@dataclass(frozen=True)
class PartialSet:
    """Descriptors of partial virtual explorations, labelled by the visual clouds they come from.

    Attributes
    ----------
    X : (n, dim) array
        Descriptors of the contacts of the first presses.
    y : (n,) array of str
        The visual cloud's label.
    groups : (n,) int array
        Index of the visual cloud (rows of one cloud are not independent).
    fraction : (n,) float array
        Presses made over presses planned, in (0, 1).
    area : (n,) float array
        The planned grid's area (vertices x step^2, m^2): what the cell knows of the object's size before
        it presses, the same for the real grid (:func:`planned_area`).
    strategy : (n,) int array
        Index into :data:`STRATEGIES` of the order the presses were cut in.
    cloud_area : (n_clouds,) float array
        Each visual cloud's planned grid area (NaN where it could not be explored): the full explorations'.
    """

    X: np.ndarray
    y: np.ndarray
    groups: np.ndarray
    fraction: np.ndarray
    area: np.ndarray
    strategy: np.ndarray
    cloud_area: np.ndarray

    def __len__(self) -> int:
        return len(self.y)


def planned_area(vertices: int, step: float) -> float:
    """The area a grid of ``vertices`` vertices ``step`` apart covers (m^2): the object's box as the plan saw it."""
    return float(vertices) * step * step


def prefix_lengths(n_vertices: int, rng: np.random.Generator, count: int = PREFIXES_PER_ORDER) -> list[int]:
    """Prefix lengths to cut an exploration of ``n_vertices`` at: drawn log-uniformly from SHORTEST_PREFIX to all but one."""
    if n_vertices <= SHORTEST_PREFIX:
        return []
    low, high = np.log(SHORTEST_PREFIX), np.log(n_vertices - 1)
    return sorted({int(round(np.exp(v))) for v in rng.uniform(low, high, count)})


def partial_descriptors(
    descriptor: Any,
    clouds: Sequence[np.ndarray],
    labels: Sequence[str],
    geometries: Sequence[Any] | None = None,
    *,
    seed: int = 0,
    count: int = PREFIXES_PER_ORDER,
) -> PartialSet:
    """Descriptors of the first presses of every visual cloud's virtual exploration, in both strategies' orders.

    Parameters
    ----------
    descriptor : recognition.descriptors.touch_shape.TouchShape
        The pipeline's source-role descriptor (the cell's skin, grid step and press policy).
    clouds, labels, geometries
        The labelled visual clouds and their geometries (``None`` where unknown).
    seed : int
        Seed of the prefix lengths (a cloud's exploration itself is seeded by its content).
    count : int
        Prefix lengths drawn per cloud and strategy.

    Clouds that cannot be explored, and prefixes that feel fewer than three places, give no rows.
    """
    if not hasattr(descriptor, "presses"):
        raise PipelineConfigError(f"descriptor {getattr(descriptor, 'name', descriptor)!r} has no virtual exploration")
    rng = np.random.default_rng(seed)
    X: list[np.ndarray] = []
    y: list[str] = []
    groups: list[int] = []
    fraction: list[float] = []
    area: list[float] = []
    strategies: list[int] = []
    cloud_area = np.full(len(clouds), np.nan)
    geometries = list(geometries) if geometries is not None else [None] * len(clouds)
    step = float(getattr(descriptor, "grid_step", 0.01))
    for index, (cloud, label, geometry) in enumerate(zip(clouds, labels, geometries, strict=True)):
        try:
            presses = descriptor.presses(cloud, geometry)
        except DescriptorError:
            continue
        rows, cols = grid_indices(presses.shape)
        n = len(rows)
        cloud_area[index] = planned_area(n, step)
        for code, strategy in enumerate(STRATEGIES):
            order = press_order(rows, cols, strategy)
            rank = np.empty(n, dtype=np.int64)
            rank[order] = np.arange(n)
            point_rank = rank[presses.press]
            for k in prefix_lengths(n, rng, count):
                felt = presses.points[point_rank < k]
                try:
                    X.append(descriptor.features_of_touched(felt))
                except DescriptorError:
                    continue
                y.append(str(label))
                groups.append(index)
                fraction.append(k / n)
                area.append(cloud_area[index])
                strategies.append(code)
    dim = int(getattr(descriptor, "dim", 0))
    return PartialSet(
        np.asarray(X, dtype=np.float64).reshape(-1, dim) if X else np.zeros((0, dim)),
        np.asarray(y, dtype=str),
        np.asarray(groups, dtype=np.int64),
        np.asarray(fraction, dtype=np.float64),
        np.asarray(area, dtype=np.float64),
        np.asarray(strategies, dtype=np.int64),
        cloud_area,
    )
