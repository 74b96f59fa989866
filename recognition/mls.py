"""The fits of the equalization's moving least squares (:mod:`recognition.equalize`), as matrix products.

Both fits need only weighted sums of the quadratic monomials ``g`` of the neighbours and of their
pairwise products (35 monomials of degree <= 4): with ``B`` the ball indicator and ``W`` the Gaussian
weights over all query-neighbour pairs, ``B g`` gives the planes (centroid and smallest covariance
eigenvector) and ``W (g g^T)`` every query's height-field system. Neighbours may be summarised per
cell of a grid (exact monomial sums per cell: :func:`summarise_monomials`), queries too
(:func:`summarise`, :func:`choose_cell`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

MIN_PLANE_NEIGHBOURS = 3
MIN_POLYNOMIAL_NEIGHBOURS = 6


def group_keys(keys: np.ndarray) -> tuple[np.ndarray, int]:
    """Group integer 3-D keys: (inverse index per row, number of groups)."""
    low = keys.min(axis=0)
    span = keys.max(axis=0) - low + 1
    if float(np.prod(span.astype(np.float64))) <= 8e6:
        flat = ((keys[:, 0] - low[0]) * span[1] + (keys[:, 1] - low[1])) * span[2] + (keys[:, 2] - low[2])
        present = np.zeros(int(np.prod(span)), dtype=np.int64)
        present[flat] = 1
        numbering = np.cumsum(present) - 1
        return numbering[flat], int(present.sum())
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return inverse, int(inverse.max()) + 1


@dataclass(frozen=True)
class Cells:
    """Points grouped per cell of a grid: count and centroid per cell, and the cell of every point."""

    count: np.ndarray  # (M,)
    centroid: np.ndarray  # (M, 3), relative to the cloud centroid
    inverse: np.ndarray  # (N,)


def summarise(rel: np.ndarray, cell: float) -> Cells:
    if cell <= 0:
        n = len(rel)
        return Cells(np.ones(n), rel, np.arange(n))
    inverse, m = group_keys(np.floor(rel / cell).astype(np.int64))
    count = np.bincount(inverse, minlength=m).astype(np.float64)
    centroid = np.stack([np.bincount(inverse, weights=rel[:, k], minlength=m) for k in range(3)], axis=1) / count[:, None]
    return Cells(count, centroid, inverse)


def choose_cell(rel: np.ndarray, candidates: Sequence[float], limit: int) -> Cells:
    """The finest grouping (candidate cell sizes in turn; 0 = every point) with at most ``limit`` cells."""
    cells = summarise(rel, candidates[0])
    for size in candidates[1:]:
        if len(cells.count) <= limit:
            break
        cells = summarise(rel, size)
    return cells


def _unit_orthogonal(normal: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to each normal (the construction of Eigen's ``unitOrthogonal``)."""
    x, y, z = normal[:, 0], normal[:, 1], normal[:, 2]
    use_xy = (np.abs(x) > 1e-6 * np.abs(z)) | (np.abs(y) > 1e-6 * np.abs(z))
    first = np.stack([-y, x, np.zeros_like(x)], axis=1)
    second = np.stack([np.zeros_like(x), -z, y], axis=1)
    out = np.where(use_xy[:, None], first, second)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass(frozen=True)
class Fits:
    valid: np.ndarray  # (Q,) at least 3 neighbours
    mean: np.ndarray  # (Q, 3) the query projected on its plane (relative coordinates)
    u_axis: np.ndarray
    v_axis: np.ndarray
    normal: np.ndarray
    coefficients: np.ndarray  # (Q, 6) of h/r over (u/r, v/r): 1, u, v, u^2, uv, v^2 (zeros: the plane)


# Quadratic monomials of a point: g = (1, x, y, z, xx, xy, xz, yy, yz, zz).
_N_MONOMIALS = 10
_QUADRATIC_PAIRS = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
_EXPONENTS = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2)]


def _product_layout() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 35 distinct monomials of degree <= 4 among the products g_a g_b, as one (a, b) pair each,
    and for every (a, b) the index of its monomial."""
    index: dict[tuple[int, ...], int] = {}
    first_a, first_b = [], []
    where = np.empty((_N_MONOMIALS, _N_MONOMIALS), dtype=np.int64)
    for a in range(_N_MONOMIALS):
        for b in range(_N_MONOMIALS):
            exponent = tuple(x + y for x, y in zip(_EXPONENTS[a], _EXPONENTS[b], strict=True))
            if exponent not in index:
                index[exponent] = len(index)
                first_a.append(a)
                first_b.append(b)
            where[a, b] = index[exponent]
    return np.array(first_a), np.array(first_b), where


_PRODUCT_A, _PRODUCT_B, _PRODUCT_INDEX = _product_layout()  # 35 quartic monomials


def _monomials(points: np.ndarray) -> np.ndarray:
    x = points
    return np.column_stack([np.ones(len(x)), x] + [x[:, a] * x[:, b] for a, b in _QUADRATIC_PAIRS])


def _affine_product(c0: np.ndarray, c: np.ndarray, d0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Coefficients on the quadratic monomials g of ``(c0 + c.x) (d0 + d.x)``, per row."""
    out = np.empty((len(c0), _N_MONOMIALS))
    out[:, 0] = c0 * d0
    out[:, 1:4] = c0[:, None] * d + d0[:, None] * c
    for k, (a, b) in enumerate(_QUADRATIC_PAIRS):
        out[:, 4 + k] = c[:, a] * d[:, a] if a == b else c[:, a] * d[:, b] + c[:, b] * d[:, a]
    return out


def _affine(c0: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.zeros((len(c0), _N_MONOMIALS))
    out[:, 0] = c0
    out[:, 1:4] = c
    return out


def summarise_monomials(rel: np.ndarray, radius: float, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Atoms for :func:`fit_surfaces`: per cell (``cell`` metres; 0 = every point) the centroid and the
    exact sums of the quadratic monomials ``g`` and of their pairwise products, in units of ``radius``."""
    p = rel / radius
    g = _monomials(p)
    products = g[:, _PRODUCT_A] * g[:, _PRODUCT_B]
    if cell <= 0:
        return p, g, products
    inverse, m = group_keys(np.floor(rel / cell).astype(np.int64))
    sums = np.zeros((m, g.shape[1] + products.shape[1]))
    np.add.at(sums, inverse, np.hstack([g, products]))
    g_sum, products_sum = sums[:, : g.shape[1]], sums[:, g.shape[1] :]
    return g_sum[:, 1:4] / g_sum[:, :1], g_sum, products_sum


def _plane_moments(q: np.ndarray, p: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ball membership (neighbour x query), neighbour count, centroid and plane normal of every query.

    ``q`` and the atoms ``p`` are in units of the search radius; ``g`` are the atoms' monomial sums.
    """
    # Pair matrices are laid out (neighbour, query): the products below then run as wide, fast GEMMs.
    in_ball = cdist(p, q, "sqeuclidean") <= 1.0
    moments = (g.T @ in_ball).T
    count = moments[:, 0]
    safe = np.maximum(count, 1.0)
    centroid = moments[:, 1:4] / safe[:, None]
    second = np.empty((len(q), 3, 3))
    for k, (a, b) in enumerate(_QUADRATIC_PAIRS):
        second[:, a, b] = second[:, b, a] = moments[:, 4 + k] / safe
    covariance = second - centroid[:, :, None] * centroid[:, None, :]
    _, vectors = np.linalg.eigh(covariance)
    return in_ball, count, centroid, vectors[:, :, 0]


def fit_surfaces(
    queries: np.ndarray, atoms: tuple[np.ndarray, np.ndarray, np.ndarray], radius: float, order: int
) -> Fits:
    """PCL's per-point plane and weighted polynomial fit for every query, over every input point.

    Coordinates are relative to the cloud centroid and scaled by ``radius``. Both fits only need
    weighted sums of the quadratic monomials ``g`` of the neighbours and of their pairwise products
    (the 35 monomials of degree <= 4): ``B @ g`` and ``W @ (g g^T)`` are two matrix products over all
    query-point pairs,
    and each query's local height-field system follows by expressing its local monomials
    (1, u, v, u^2, uv, v^2) and height f as linear maps of ``g``.
    """
    q = queries / radius
    p, g, pair_products = atoms
    in_ball, count, centroid, normal = _plane_moments(q, p, g)
    valid = count >= MIN_PLANE_NEIGHBOURS
    mean = q - np.einsum("ij,ij->i", q - centroid, normal)[:, None] * normal
    v_axis = _unit_orthogonal(normal)
    u_axis = np.cross(normal, v_axis)
    coefficients = np.zeros((len(q), 6))
    polynomial = valid & (count >= MIN_POLYNOMIAL_NEIGHBOURS)
    if order >= 2 and polynomial.any():
        idx = np.flatnonzero(polynomial)
        m = mean[idx]
        weights = np.exp(-cdist(p, m, "sqeuclidean"))
        weights *= in_ball[:, idx]
        quartic = (pair_products.T @ weights).T
        gram = quartic[:, _PRODUCT_INDEX]
        ua, va, nn = u_axis[idx], v_axis[idx], normal[idx]
        u0 = -np.einsum("ij,ij->i", ua, m)
        v0 = -np.einsum("ij,ij->i", va, m)
        f0 = -np.einsum("ij,ij->i", nn, m)
        one = np.ones(len(idx))
        # Local monomials in PCL-equivalent order-free form: 1, u, v, u^2, uv, v^2.
        local = np.stack(
            [
                _affine(one, np.zeros_like(ua)),
                _affine(u0, ua),
                _affine(v0, va),
                _affine_product(u0, ua, u0, ua),
                _affine_product(u0, ua, v0, va),
                _affine_product(v0, va, v0, va),
            ],
            axis=1,
        )
        height = _affine(f0, nn)
        local_gram = local @ gram
        normal_matrix = local_gram @ local.transpose(0, 2, 1)
        rhs = (local_gram @ height[:, :, None])[:, :, 0]
        with np.errstate(all="ignore"):
            try:
                solved = np.linalg.solve(normal_matrix, rhs[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                solved = np.stack([_solve_or_zero(a, b) for a, b in zip(normal_matrix, rhs, strict=True)])
        ok = np.isfinite(solved).all(axis=1) & (np.abs(solved) < 1e6).all(axis=1)
        coefficients[idx[ok]] = solved[ok]
    return Fits(valid, mean * radius, u_axis, v_axis, normal, coefficients)


def _solve_or_zero(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    # A singular system (e.g. all neighbours collinear): PCL's Cholesky fails too; fall back to the plane.
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.zeros_like(rhs)
