"""Equalization of visual and tactile clouds (the seed's Algorithm 1): MLS upsampling, then a voxel grid.

What PCL computes (``MovingLeastSquares`` with ``SAMPLE_LOCAL_PLANE``, then ``VoxelGrid``):
for every input point, its neighbours within ``search_radius`` give a plane
(centroid and smallest covariance eigenvector; fewer than 3 neighbours drop the
point) and, with at least 6 neighbours, a weighted least-squares height field
``f(u, v) = c0 + c1 v + c2 v^2 + c3 u + c4 uv + c5 u^2`` over that plane,
weights ``exp(-d^2 / r^2)``. Every lattice point of step ``upsampling_step``
within ``upsampling_radius`` of the point's projection is lifted onto its
polynomial; a voxel grid of ``leaf`` anchored at the origin then keeps the mean
of each occupied voxel.

The lattice is 0.3 mm while the voxels are 5 mm, so almost every sample only
re-confirms a voxel that other samples already fill, and with a 6 cm search
radius PCL's fits are quadratic in the number of points. This module computes
the same result with far less work:

1. **Fits as matrix products, where they differ.** Both fits need only weighted
   sums of the quadratic monomials ``g`` of the neighbours and of their pairwise
   products (35 monomials of degree <= 4): with ``B`` the ball indicator and
   ``W`` the Gaussian weights over all query-neighbour pairs, ``B g`` gives
   the planes and ``W (g g^T)`` every query's height-field system. Up to
   ``EXACT_POINTS`` points every point is a query against every point (PCL's
   computation). Larger clouds summarise neighbours per 5 mm cell (exact
   monomial sums; ball membership and weight per cell) and fit once per cell
   of a query grid (``leaf / 4`` to ``2 leaf``, the finest within the pair
   budget): the fit changes slowly with the query, its weights spanning 6 cm.
2. **Every point keeps its own disc.** Each input point is projected onto its
   query's plane and its disc is lifted onto its query's polynomial, so the
   extent of the union of discs (what decides the border voxels) follows the
   input points as PCL's does. Points whose disc stretches over a steep
   surface (``REFIT_STRETCH``), where the footprint is most sensitive to the
   fit, get their own fit.
3. **Samples where they matter for occupancy.** Discs are sampled on PCL's own
   lattice when the total stays within ``MAX_SAMPLES``; otherwise on a lattice
   of about ``leaf / 4``, refined by sqrt(2) steps where the lifted surface
   stretches, plus the disc's rim (so that no voxel the disc reaches is lost),
   with area weights so that voxel means stay area-weighted as PCL's are.
   Overlapping discs of a dense cloud fill each voxel many times anyway.
   Lifted positions are one matrix product of per-disc quadratic coefficients
   with the lattice's monomials.

Equivalence is checked against pclref on the golden fixtures by voxel IoU
(``tests/recognition/test_equalize_parity.py``).

Memory grows by about 10 KB per input point (the disc samples of every point), so a
cloud of more than ``max_points`` (``MAX_POINTS``, 100,000: about 1 GB) is first
reduced to the centroids of a voxel grid of ``leaf / 8`` (coarsened by halves up to
``leaf`` until at most ``max_points`` remain), with a :class:`PreReductionWarning`;
a cloud still above the cap at ``leaf`` is refused before MLS. The centroids pull
the outline in by up to half a pre-reduction voxel: on a box's surface the occupied
voxels keep an IoU of 0.97 with the unreduced result at ``leaf / 8``, 0.94 at
``leaf / 4``, 0.91 at ``leaf / 2`` (the parity tests ask 0.9 of PCL). Clouds within
the cap are equalized exactly as before.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from recognition.errors import RecognitionError, RecognitionWarning
from recognition.mls import MIN_PLANE_NEIGHBOURS, Fits, choose_cell, fit_surfaces, group_keys, summarise, summarise_monomials

# Budgets of the fast design (see the module docstring).
EXACT_POINTS = 800  # up to this many points, every point gets its own fit over every point (as PCL)
ATOM_CELL = 1.0  # neighbour summary cell, in leaves
QUERY_CELLS = (0.25, 0.5, 1.0, 2.0)  # query cells tried in turn, in leaves
MAX_PAIRS = 2_000_000  # query x neighbour-cell pairs of the fits
MAX_QUERIES_FLOOR = 200
MAX_QUERIES = 2000  # cap on query cells: beyond it, per-query work outweighs the accuracy gained
STRETCH_TOLERANCE = 1.5  # a lifted disc may stretch this much before its lattice is refined
REFIT_STRETCH = 1.5  # discs stretching more than this get their point's own fit
MAX_REFITS = 1500
CLASS_RATIO = np.sqrt(2.0)  # lattice refinement between sample classes
MAX_SAMPLES = 300_000  # below this, every disc uses PCL's own lattice
SAMPLE_SPACING = 0.25  # coarse lattice spacing on the lifted surface, in leaves
RIM_WEIGHT = 1e-6  # rim samples mark occupancy; their area weight is negligible
RIM_SPACING = 0.4  # largest spacing of rim samples, in disc radii (sagitta < 2 % of the radius)
MAX_POINTS = 100_000  # points MLS takes at most (about 10 KB each: 1 GB); above, a voxel pre-reduction
PRE_REDUCTION_CELLS = (0.125, 0.25, 0.5, 1.0)  # pre-reduction voxels tried in turn, in leaves (each nests in the final grid)


class EqualizationError(RecognitionError):
    """A cloud cannot be equalized (empty, non-finite, bad parameters, nothing left after MLS, too big)."""


class PreReductionWarning(RecognitionWarning):
    """A cloud above ``max_points`` was voxel-reduced before MLS (see the module docstring)."""


def _check_points(points: Any, what: str) -> np.ndarray:
    try:
        cloud = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise EqualizationError(f"{what}: not a numeric point array ({exc})") from None
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise EqualizationError(f"{what}: expected an (N, 3) cloud, got shape {cloud.shape}")
    if len(cloud) == 0:
        raise EqualizationError(f"{what}: empty cloud")
    if not np.isfinite(cloud).all():
        raise EqualizationError(f"{what}: cloud has non-finite (NaN/inf) points")
    return cloud




def weighted_voxel_means(points: np.ndarray, weights: np.ndarray | None, leaf: float) -> np.ndarray:
    """Weighted mean of the points of every occupied voxel (``floor(p / leaf)``, anchored at the origin)."""
    points = np.asarray(points, dtype=np.float64)
    return _voxel_means_xyz([np.ascontiguousarray(points[:, k]) for k in range(3)], weights, leaf)


def _voxel_means_xyz(coords: list[np.ndarray], weights: np.ndarray | None, leaf: float) -> np.ndarray:
    """:func:`weighted_voxel_means` of points given as three coordinate arrays (fast contiguous passes)."""
    cells = [np.floor(x * (1.0 / leaf)) for x in coords]
    low = [float(c.min()) for c in cells]
    span = [int(c.max() - lo) + 1 for c, lo in zip(cells, low, strict=True)]
    w = np.ones(len(coords[0])) if weights is None else weights
    if float(np.prod(np.array(span, dtype=np.float64))) <= 4e6:
        # Small bounding box: voxel sums straight into a dense grid.
        ix, iy, iz = ((c - lo).astype(np.int64) for c, lo in zip(cells, low, strict=True))
        flat = (ix * span[1] + iy) * span[2] + iz
        size = span[0] * span[1] * span[2]
        total = np.bincount(flat, weights=w, minlength=size)
        occupied = np.flatnonzero(total)
        sums = [np.bincount(flat, weights=w * x, minlength=size)[occupied] for x in coords]
        return np.stack(sums, axis=1) / total[occupied, None]
    inverse, n = group_keys(np.stack(cells, axis=1).astype(np.int64))
    total = np.bincount(inverse, weights=w, minlength=n)
    means = np.stack([np.bincount(inverse, weights=w * x, minlength=n) for x in coords], axis=1)
    return means / total[:, None]


def voxel_grid(points: np.ndarray, leaf: float = 0.005) -> np.ndarray:
    """PCL's ``VoxelGrid``: the centroid of the points of every occupied ``leaf`` voxel (grid anchored at the origin).

    Raises
    ------
    EqualizationError
        On an empty or non-finite cloud or a non-positive leaf.
    """
    cloud = _check_points(points, "voxel grid")
    if not leaf > 0:
        raise EqualizationError(f"voxel grid: leaf must be positive, got {leaf}")
    return weighted_voxel_means(cloud, None, leaf)


def pre_reduce(cloud: np.ndarray, leaf: float, max_points: int) -> np.ndarray:
    """The cloud itself within ``max_points``; above, the centroids of the finest pre-reduction grid within it.

    Raises
    ------
    EqualizationError
        When even a grid of ``leaf`` leaves more than ``max_points`` points.
    """
    if len(cloud) <= max_points:
        return cloud
    for fraction in PRE_REDUCTION_CELLS:
        reduced = weighted_voxel_means(cloud, None, fraction * leaf)
        if len(reduced) <= max_points:
            warnings.warn(
                PreReductionWarning(
                    f"equalize: {len(cloud)} points, above the cap of {max_points} (max_points): reduced to {len(reduced)} "
                    f"voxel centroids of {fraction * leaf * 1000:g} mm before MLS"
                ),
                stacklevel=3,
            )
            return reduced
    raise EqualizationError(
        f"equalize: {len(cloud)} points still leave {len(reduced)} after a {leaf * 1000:g} mm voxel pre-reduction, "
        f"above the cap of {max_points} points (max_points); crop the cloud or raise the cap"
    )




def _disc_offsets(radius: float, step: float) -> np.ndarray:
    """PCL's upsampling lattice: u, v = -R, -R + s, ... <= R, kept where u^2 + v^2 < R^2."""
    axis = -radius + step * np.arange(int(np.floor(2 * radius / step + 1e-9)) + 1)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    inside = u * u + v * v < radius * radius
    return np.stack([u[inside], v[inside]], axis=1)


def _rim(radius: float, spacing: float) -> np.ndarray:
    count = max(12, int(np.ceil(2 * np.pi * radius / spacing)))
    angles = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    return (radius * (1 - 1e-6)) * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _sample_classes(radius: float, step: float, spacing: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Disc samples per class k (lattice step ``spacing / CLASS_RATIO^k``, down to PCL's ``step``), area weights.

    Coarse classes add the disc's rim (weight ~0) so that the voxels a disc reaches are all marked.
    """
    classes = []
    current = spacing
    while current > step * (1 + 1e-9):
        interior = _disc_offsets(radius, current)
        rim = _rim(radius, min(current, RIM_SPACING * radius))
        weights = np.r_[np.full(len(interior), (current / step) ** 2), np.full(len(rim), RIM_WEIGHT)]
        classes.append((np.vstack([interior, rim]), weights))
        current /= CLASS_RATIO
    exact = _disc_offsets(radius, step)
    classes.append((exact, np.ones(len(exact))))
    return classes


def _disc_lift(
    fits: Fits, owner: np.ndarray, centre: np.ndarray, u_axis: np.ndarray, v_axis: np.ndarray, normal: np.ndarray, radius: float
) -> np.ndarray:
    """Per-disc coefficients ``(discs, xyz, 6)`` of the lifted sample position over (1, du, dv, du^2, du dv, dv^2).

    A disc sample ``s = centre + du u + dv v`` (the point's own plane) is moved along the disc's
    normal onto its query's polynomial surface with one Newton step, in the query's frame: with
    ``(x, y, f)`` the sample's local coordinates there, ``t = (h(x, y) - f) / (n . n_query)``.
    ``x``, ``y``, ``f`` are affine and ``h`` quadratic in ``(du, dv)``, so ``t`` and the lifted
    position are quadratics in ``(du, dv)``; when the disc is the query's own (same plane),
    this is exactly PCL's lift ``centre + du u + dv v + h(du, dv) n``.
    """
    frame = np.stack([fits.u_axis[owner], fits.v_axis[owner], fits.normal[owner]], axis=1)  # rows u, v, n
    c = fits.coefficients[owner]
    w0 = np.einsum("dij,dj->di", frame, centre - fits.mean[owner])
    w1 = np.einsum("dij,dj->di", frame, u_axis)
    w2 = np.einsum("dij,dj->di", frame, v_axis)
    tilt = np.einsum("dj,dj->d", fits.normal[owner], normal)
    # A disc nearly perpendicular to its query's plane (a rare sign of a degenerate fit) keeps the
    # query's frame: it is then the query's own disc, shifted to the point's projection.
    steep = np.abs(tilt) < 0.3
    if steep.any():
        q_frame = frame[steep]
        shift = w0[steep].copy()
        shift[:, 2] = 0.0
        centre = centre.copy()
        u_axis, v_axis, normal = u_axis.copy(), v_axis.copy(), normal.copy()
        centre[steep] = fits.mean[owner][steep] + np.einsum("dij,di->dj", q_frame, shift)
        u_axis[steep], v_axis[steep], normal[steep] = q_frame[:, 0], q_frame[:, 1], q_frame[:, 2]
        w0[steep], w1[steep], w2[steep] = shift, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
        tilt[steep] = 1.0
    x0, x1, x2 = w0[:, 0] / radius, w1[:, 0] / radius, w2[:, 0] / radius
    y0, y1, y2 = w0[:, 1] / radius, w1[:, 1] / radius, w2[:, 1] / radius
    p0 = c[:, 0] + c[:, 1] * x0 + c[:, 2] * y0 + c[:, 3] * x0 * x0 + c[:, 4] * x0 * y0 + c[:, 5] * y0 * y0
    px = c[:, 1] + 2 * c[:, 3] * x0 + c[:, 4] * y0
    py = c[:, 2] + c[:, 4] * x0 + 2 * c[:, 5] * y0
    height = radius * np.stack(
        [
            p0,
            px * x1 + py * y1,
            px * x2 + py * y2,
            c[:, 3] * x1 * x1 + c[:, 4] * x1 * y1 + c[:, 5] * y1 * y1,
            2 * c[:, 3] * x1 * x2 + c[:, 4] * (x1 * y2 + x2 * y1) + 2 * c[:, 5] * y1 * y2,
            c[:, 3] * x2 * x2 + c[:, 4] * x2 * y2 + c[:, 5] * y2 * y2,
        ],
        axis=1,
    )
    offset = np.zeros_like(height)
    offset[:, 0], offset[:, 1], offset[:, 2] = w0[:, 2], w1[:, 2], w2[:, 2]
    t = (height - offset) / tilt[:, None]
    lift = t[:, None, :] * normal[:, :, None]
    lift[:, :, 0] += centre
    lift[:, :, 1] += u_axis
    lift[:, :, 2] += v_axis
    return lift


def _stretch(lift: np.ndarray, disc: float) -> np.ndarray:
    """Upper bound of the surface/plane length ratio over each lifted disc of radius ``disc`` (metres)."""
    # The quadratic part of the lift is along the disc normal only: |grad| at the centre + |Hessian| R.
    normal_part = lift[:, :, 3:]
    t3, t4, t5 = (np.linalg.norm(normal_part[:, :, k], axis=1) for k in range(3))
    u_axis, v_axis = lift[:, :, 1], lift[:, :, 2]
    # Slope of the lifted surface: how far the du/dv directions have been tilted out of the plane.
    gu = np.sqrt(np.maximum((u_axis**2).sum(1) - 1.0, 0.0))
    gv = np.sqrt(np.maximum((v_axis**2).sum(1) - 1.0, 0.0))
    slope = np.hypot(gu, gv) + np.sqrt(4 * t3**2 + 2 * t4**2 + 4 * t5**2) * disc
    return np.sqrt(1.0 + slope * slope)


def _lifts(fits: Fits, owner: np.ndarray, rel: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Disc lifts of every point (see :func:`_disc_lift`) and whether its query has a plane.

    Each point's disc lies on its query's plane, centred on the point's projection, and is lifted by
    its query's polynomial; with every point its own query, this is exactly PCL's disc.
    """
    keep = fits.valid[owner]
    frame = np.stack([fits.u_axis, fits.v_axis], axis=1)[owner]
    along = np.einsum("dij,dj->di", frame, rel - fits.mean[owner])
    centre = fits.mean[owner] + np.einsum("dij,di->dj", frame, along)
    lift = _disc_lift(fits, owner, centre, fits.u_axis[owner], fits.v_axis[owner], fits.normal[owner], radius)
    return lift, keep


def equalize(
    points: np.ndarray,
    search_radius: float = 0.06,
    polynomial_order: int = 2,
    upsampling_step: float = 0.0003,
    upsampling_radius: float = 0.005,
    leaf: float = 0.005,
    *,
    max_samples: int = MAX_SAMPLES,
    max_points: int = MAX_POINTS,
) -> np.ndarray:
    """MLS surface upsampling followed by a voxel grid, equivalent to PCL's (see the module docstring).

    Parameters
    ----------
    points : (N, 3) array
        Cloud in metres.
    search_radius : float
        MLS neighbourhood radius r, metres; the weights are ``exp(-d^2 / r^2)``.
    polynomial_order : int
        0 or 1: project on the local plane; 2: quadratic height field.
    upsampling_step, upsampling_radius : float
        Lattice step and disc radius of SAMPLE_LOCAL_PLANE upsampling, metres.
    leaf : float
        Voxel size of the grid (anchored at the origin), metres.
    max_samples : int
        Budget of disc samples above which the lattice is coarsened (plus the disc rim).
    max_points : int
        Cap on the points MLS takes; a bigger cloud is voxel-reduced first (:func:`pre_reduce`).

    Returns
    -------
    (M, 3) array
        The mean of every occupied voxel.

    Raises
    ------
    EqualizationError
        On empty or non-finite input, bad parameters, when no point has the 3 neighbours MLS needs, or
        when a voxel pre-reduction cannot bring the cloud within ``max_points``.
    """
    cloud = _check_points(points, "equalize")
    _check_parameters(search_radius, polynomial_order, upsampling_step, upsampling_radius, leaf, max_points)
    cloud = pre_reduce(cloud, leaf, int(max_points))
    origin = cloud.mean(axis=0)
    owner, lift = _lifted_discs(cloud - origin, search_radius, polynomial_order, upsampling_radius, leaf)
    lift[:, :, 0] += origin
    return _sampled_voxels(owner, lift, upsampling_step, upsampling_radius, leaf, max_samples)


def _check_parameters(
    search_radius: float, polynomial_order: int, upsampling_step: float, upsampling_radius: float, leaf: float,
    max_points: int,
) -> None:
    for name, value in (("search_radius", search_radius), ("upsampling_step", upsampling_step),
                        ("upsampling_radius", upsampling_radius), ("leaf", leaf)):  # fmt: skip
        if not (np.isfinite(value) and value > 0):
            raise EqualizationError(f"equalize: {name} must be positive, got {value}")
    if polynomial_order not in (0, 1, 2):
        raise EqualizationError(f"equalize: polynomial_order must be 0, 1 or 2, got {polynomial_order}")
    if upsampling_step > upsampling_radius:
        raise EqualizationError("equalize: upsampling_step must not exceed upsampling_radius")
    if isinstance(max_points, bool) or not isinstance(max_points, int | np.integer) or max_points < 1:
        raise EqualizationError(f"equalize: max_points must be a positive integer, got {max_points!r}")


def _lifted_discs(
    rel: np.ndarray, search_radius: float, polynomial_order: int, upsampling_radius: float, leaf: float
) -> tuple[np.ndarray, np.ndarray]:
    """The fit owning each kept point's disc, and the disc's quadratic lift coefficients (origin-relative)."""
    n = len(rel)
    # Fits at every point when affordable (PCL's computation); otherwise at the cells of a query grid,
    # against neighbours summarised per cell of a coarser grid (exact monomial sums per cell).
    if n <= EXACT_POINTS:
        queries = summarise(rel, 0.0)
        atoms = summarise_monomials(rel, search_radius, 0.0)
    else:
        atoms = summarise_monomials(rel, search_radius, ATOM_CELL * leaf)
        limit = min(MAX_QUERIES, max(MAX_QUERIES_FLOOR, MAX_PAIRS // len(atoms[0])))
        queries = choose_cell(rel, [cell * leaf for cell in QUERY_CELLS], limit)
    fits = fit_surfaces(queries.centroid, atoms, search_radius, polynomial_order)

    owner = queries.inverse
    r = search_radius
    lift, keep = _lifts(fits, owner, rel, r)
    if n > EXACT_POINTS:
        # Where a disc stretches over a steep surface its footprint is sensitive to the fit: those
        # points get their own fit (PCL's), as queries against the same neighbour summary.
        steep = np.flatnonzero(keep & (_stretch(lift, upsampling_radius) > REFIT_STRETCH))[:MAX_REFITS]
        if len(steep):
            own = fit_surfaces(rel[steep], atoms, r, polynomial_order)
            fits = Fits(*(np.concatenate([getattr(fits, f), getattr(own, f)]) for f in Fits.__dataclass_fields__))
            owner = owner.copy()
            owner[steep] = len(queries.count) + np.arange(len(steep))
            lift, keep = _lifts(fits, owner, rel, r)
    if not keep.any():
        raise EqualizationError(
            f"equalize: no point has {MIN_PLANE_NEIGHBOURS} neighbours within {search_radius:g} m; nothing to resample"
        )
    owner = owner[keep]
    lift = lift[keep]
    return owner, lift


def _sampled_voxels(
    owner: np.ndarray, lift: np.ndarray, upsampling_step: float, upsampling_radius: float, leaf: float, max_samples: int
) -> np.ndarray:
    """Samples of every lifted disc, averaged per voxel with their area weights."""
    exact = _disc_offsets(upsampling_radius, upsampling_step)
    if len(owner) * len(exact) <= max_samples:
        classes = [(exact, np.ones(len(exact)))]
        disc_class = np.zeros(len(owner), dtype=np.int64)
    else:
        spacing = max(upsampling_step, SAMPLE_SPACING * leaf)
        classes = _sample_classes(upsampling_radius, upsampling_step, spacing)
        stretch = _stretch(lift, upsampling_radius)
        refine = np.log(np.maximum(stretch / STRETCH_TOLERANCE, 1.0)) / np.log(CLASS_RATIO)
        disc_class = np.clip(np.ceil(refine).astype(np.int64), 0, len(classes) - 1)

    coords: list[list[np.ndarray]] = [[], [], []]
    sample_weights: list[np.ndarray] = []
    for k, (offsets, weights) in enumerate(classes):
        members = np.flatnonzero(disc_class == k)
        if len(members) == 0:
            continue
        du, dv = offsets[:, 0], offsets[:, 1]
        monomials = np.stack([np.ones_like(du), du, dv, du * du, du * dv, dv * dv])
        for axis in range(3):
            coords[axis].append((lift[members, axis, :] @ monomials).reshape(-1))  # (discs * samples,)
        sample_weights.append(np.tile(weights, len(members)))
    return _voxel_means_xyz([np.concatenate(c) for c in coords], np.concatenate(sample_weights), leaf)


class Equalizer(TransformerMixin, BaseEstimator):
    """Equalization as a scikit-learn transformer: a list of clouds in, a list of equalized clouds out.

    Parameters are those of :func:`equalize` (metres); ``enabled=False`` passes clouds through unchanged.
    ``fit`` learns nothing.
    """

    def __init__(
        self,
        search_radius: float = 0.06,
        polynomial_order: int = 2,
        upsampling_step: float = 0.0003,
        upsampling_radius: float = 0.005,
        leaf: float = 0.005,
        enabled: bool = True,
        max_points: int = MAX_POINTS,
    ) -> None:
        self.search_radius = search_radius
        self.polynomial_order = polynomial_order
        self.upsampling_step = upsampling_step
        self.upsampling_radius = upsampling_radius
        self.leaf = leaf
        self.enabled = enabled
        self.max_points = max_points

    def fit(self, X: Any = None, y: Any = None) -> Equalizer:
        """No-op."""
        return self

    def transform_one(self, points: np.ndarray) -> np.ndarray:
        """Equalize one ``(N, 3)`` cloud."""
        if not self.enabled:
            return _check_points(points, "equalize").copy()
        return equalize(
            points,
            search_radius=self.search_radius,
            polynomial_order=self.polynomial_order,
            upsampling_step=self.upsampling_step,
            upsampling_radius=self.upsampling_radius,
            leaf=self.leaf,
            max_points=self.max_points,
        )

    def transform(self, X: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Equalize every cloud of the list."""
        if isinstance(X, np.ndarray) and X.ndim == 2 and X.shape[1] == 3:
            raise EqualizationError("equalize: transform takes a list of clouds; wrap a single cloud in a list")
        return [self.transform_one(cloud) for cloud in X]

    def __sklearn_tags__(self):  # type: ignore[no-untyped-def]
        tags = super().__sklearn_tags__()
        tags.input_tags.two_d_array = False
        tags.requires_fit = False
        return tags
