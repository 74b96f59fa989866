"""One global SHOT (Tombari et al. 2010) at the cloud centroid, as PCL's ``SHOTEstimation`` computes it.

Local reference frame (PCL's ``SHOTLocalReferenceFrameEstimation``): covariance of
the neighbours about the keypoint weighted by ``R - d``; x = eigenvector of the
largest eigenvalue, z = of the smallest, each sign set by the majority of
neighbours on its positive side (a tie is broken by the 5 neighbours around the
median distance), y = z x x.

Descriptor: 32 volumes (8 azimuth x 2 elevation x 2 radial, split at R/2), each
an 11-bin histogram of ``cos(normal, z_LRF)``; every point votes with
quadrilinear interpolation into the neighbouring cosine bin and the neighbouring
radial, elevation and azimuth volumes; the 352 values are L2-normalised.
"""

from __future__ import annotations

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, as_cloud, finite_or_raise, require_spread
from recognition.normals import ORIENTATIONS, estimate_normals

N_SHAPE_BINS = 10  # PCL's nr_shape_bins; each volume holds nr_shape_bins + 1 = 11 bins
N_VOLUMES = 32
DIM = N_VOLUMES * (N_SHAPE_BINS + 1)
MIN_NEIGHBOURS = 5
RAD_45, RAD_90, RAD_135 = np.pi / 4, np.pi / 2, 3 * np.pi / 4
RAD_PI_7_8 = 7 * np.pi / 8
# Margin on the enclosing radius so that the farthest point is strictly inside the support.
ENCLOSING_MARGIN = 1.0 + 1e-6


def enclosing_radius(points: np.ndarray) -> float:
    """Radius around the centroid that encloses every point (metres)."""
    return float(np.linalg.norm(points - points.mean(axis=0), axis=1).max() * ENCLOSING_MARGIN)


def _disambiguate(axis: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """PCL's sign rule: majority of neighbours on the positive side; ties by the 5 around the median."""
    projections = rel @ axis
    balance = 2 * int((projections >= 0).sum()) - len(rel)
    if balance == 0:
        median = len(rel) // 2
        around = projections[median - 2 : median + 3]
        if int((around > 0).sum()) < 3:
            return -axis
        return axis
    return -axis if balance < 0 else axis


def shot_lrf(keypoint: np.ndarray, neighbours: np.ndarray, radius: float) -> np.ndarray:
    """SHOT local reference frame, rows x, y, z; ``neighbours`` sorted by distance to ``keypoint``.

    Raises
    ------
    DescriptorError
        With fewer than 5 neighbours (other than the keypoint itself) or a degenerate covariance.
    """
    rel = neighbours - keypoint
    keep = np.any(rel != 0.0, axis=1)
    rel = rel[keep]
    if len(rel) < MIN_NEIGHBOURS:
        raise DescriptorError(f"shot: the reference frame needs {MIN_NEIGHBOURS} neighbours, got {len(rel)}")
    weights = radius - np.linalg.norm(rel, axis=1)
    covariance = (rel * weights[:, None]).T @ rel / weights.sum()
    values, vectors = np.linalg.eigh(covariance)
    if not np.isfinite(values).all():
        raise DescriptorError("shot: degenerate neighbourhood covariance")
    x_axis = _disambiguate(vectors[:, 2], rel)
    z_axis = _disambiguate(vectors[:, 0], rel)
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis])


def shot_descriptor(
    keypoint: np.ndarray, surface: np.ndarray, normals: np.ndarray, radius: float
) -> np.ndarray:
    """The 352-value SHOT of ``keypoint`` over the ``surface`` points within ``radius`` (metres)."""
    delta_all = surface - keypoint
    distance_all = np.linalg.norm(delta_all, axis=1)
    inside = np.flatnonzero(distance_all < radius)
    if len(inside) < MIN_NEIGHBOURS:
        raise DescriptorError(f"shot: needs {MIN_NEIGHBOURS} points within the support radius {radius:g} m, got {len(inside)}")
    inside = inside[np.argsort(distance_all[inside], kind="stable")]
    frame = shot_lrf(keypoint, surface[inside], radius)

    delta = delta_all[inside]
    distance = distance_all[inside]
    normal = normals[inside]
    usable = np.isfinite(normal).all(axis=1) & (distance > 1e-15)
    delta, distance, normal = delta[usable], distance[usable], normal[usable]
    if len(distance) == 0:
        raise DescriptorError("shot: no neighbour with a finite normal")

    cosine = np.clip(normal @ frame[2], -1.0, 1.0)
    bin_distance = (1.0 + cosine) * N_SHAPE_BINS / 2
    local = delta @ frame.T
    x, y, z = (np.where(np.abs(local[:, k]) < 1e-30, 0.0, local[:, k]) for k in range(3))

    # Azimuth sector (8), elevation (z > 0) and radial shell (d > R/2), with PCL's bit layout.
    bit4 = (y > 0) | ((y == 0) & (x < 0))
    bit3 = np.where((x > 0) | ((x == 0) & (y > 0)), ~bit4, bit4)
    desc_index = (bit4.astype(np.int64) << 3) + (bit3.astype(np.int64) << 2)
    desc_index <<= 1
    same_sign = (x * y > 0) | (x == 0)
    desc_index += np.where(same_sign, np.where(np.abs(x) >= np.abs(y), 0, 4), np.where(np.abs(x) > np.abs(y), 4, 0))
    desc_index += (z > 0).astype(np.int64)
    half, quarter, three_quarters = radius / 2, radius / 4, 3 * radius / 4
    outer = distance > half
    desc_index += np.where(outer, 2, 0)

    stride = N_SHAPE_BINS + 1
    step = np.floor(bin_distance + 0.5).astype(np.int64)
    volume = desc_index * stride
    frac = bin_distance - step
    weight = 1.0 - np.abs(frac)
    indices: list[np.ndarray] = []
    votes: list[np.ndarray] = []

    # Cosine: the adjacent bin (PCL wraps modulo nr_shape_bins).
    up = frac > 0
    indices.append(volume + np.where(up, (step + 1) % N_SHAPE_BINS, (step - 1 + N_SHAPE_BINS) % N_SHAPE_BINS))
    votes.append(np.abs(frac))

    # Radius: the adjacent shell, except in the innermost and outermost quarters.
    radial = np.where(outer, (distance - three_quarters) / half, (distance - quarter) / half)
    outermost = outer & (distance > three_quarters)
    to_inner = outer & ~outermost
    innermost = ~outer & (distance < quarter)
    to_outer = ~outer & ~innermost
    weight += np.where(outermost, 1 - radial, 0) + np.where(to_inner, 1 + radial, 0)
    weight += np.where(innermost, 1 + radial, 0) + np.where(to_outer, 1 - radial, 0)
    indices.append(np.where(to_inner, (desc_index - 2) * stride + step, (desc_index + 2) * stride + step))
    votes.append(np.where(to_inner, -radial, np.where(to_outer, radial, 0.0)))

    # Elevation: the adjacent hemisphere volume.
    inclination = np.arccos(np.clip(z / distance, -1.0, 1.0))
    lower = (inclination > RAD_90) | ((np.abs(inclination - RAD_90) < 1e-30) & (z <= 0))
    incl_lower = (inclination - RAD_135) / RAD_90
    incl_upper = (inclination - RAD_45) / RAD_90
    lowest = lower & (inclination > RAD_135)
    lower_to_upper = lower & ~lowest
    highest = ~lower & (inclination < RAD_45)
    upper_to_lower = ~lower & ~highest
    weight += np.where(lowest, 1 - incl_lower, 0) + np.where(lower_to_upper, 1 + incl_lower, 0)
    weight += np.where(highest, 1 + incl_upper, 0) + np.where(upper_to_lower, 1 - incl_upper, 0)
    indices.append(np.where(lower_to_upper, (desc_index + 1) * stride + step, (desc_index - 1) * stride + step))
    votes.append(np.where(lower_to_upper, -incl_lower, np.where(upper_to_lower, incl_upper, 0.0)))

    # Azimuth: the adjacent sector, for points off the LRF z axis.
    off_axis = (x != 0) | (y != 0)
    azimuth = np.arctan2(y, x)
    sector = desc_index >> 2
    azimuth_distance = np.clip((azimuth - (-RAD_PI_7_8 + RAD_45 * sector)) / RAD_45, -0.5, 0.5)
    forward = azimuth_distance > 0
    weight += np.where(off_axis, np.where(forward, 1 - azimuth_distance, 1 + azimuth_distance), 0)
    neighbour_sector = np.where(forward, (desc_index + 4) % N_VOLUMES, (desc_index - 4 + N_VOLUMES) % N_VOLUMES)
    indices.append(neighbour_sector * stride + step)
    votes.append(np.where(off_axis, np.abs(azimuth_distance), 0.0))

    indices.append(volume + step)
    votes.append(weight)
    flat_votes = np.concatenate(votes)
    # Neighbours that get no vote may point outside the descriptor (e.g. below volume 0): park them at 0.
    flat_indices = np.where(flat_votes != 0.0, np.concatenate(indices), 0)
    histogram = np.bincount(flat_indices, weights=flat_votes, minlength=DIM)
    if histogram.size != DIM:  # pragma: no cover - a vote outside the 32 volumes would be a bug
        raise DescriptorError("shot: internal error, vote outside the descriptor")
    norm = np.sqrt((histogram**2).sum())
    if not norm > 0:
        raise DescriptorError("shot: empty histogram")
    return histogram / norm


class SHOT(CloudDescriptor):
    """Global SHOT (352 values, unit L2 norm) at the cloud centroid.

    Parameters
    ----------
    shot_radius : float or None
        Support radius in metres; ``None`` = the radius around the centroid that encloses the cloud.
    normal_radius : float
        Radius of the PCA normal estimation, metres (PCL's ``NormalEstimation``).
    normal_orientation : {"centroid", "viewpoint", "up"}
        Sign convention of the normals (see :mod:`recognition.normals`). ``"viewpoint"`` is PCL's
        (toward ``viewpoint``); the default ``"centroid"`` (away from the centroid) is the same for
        visual and tactile clouds of an object, whatever frame each is expressed in.
    viewpoint : tuple of 3 floats
        Viewpoint of the ``"viewpoint"`` convention, metres.
    """

    name = "shot"
    dim = DIM
    min_points = MIN_NEIGHBOURS

    def __init__(
        self,
        shot_radius: float | None = None,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.shot_radius = shot_radius
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint

    def compute(self, points: np.ndarray) -> np.ndarray:
        cloud = as_cloud(points, min_points=self.min_points, what=self.name)
        if self.normal_orientation not in ORIENTATIONS:
            raise DescriptorError(f"shot: unknown normal orientation {self.normal_orientation!r}; expected one of {ORIENTATIONS}")
        if self.shot_radius is not None and not self.shot_radius > 0:
            raise DescriptorError(f"shot: support radius must be positive, got {self.shot_radius}")
        if not self.normal_radius > 0:
            raise DescriptorError(f"shot: normal radius must be positive, got {self.normal_radius}")
        require_spread(cloud, 2, self.name)
        radius = enclosing_radius(cloud) if self.shot_radius is None else float(self.shot_radius)
        normals = estimate_normals(cloud, self.normal_radius, self.normal_orientation, self.viewpoint)
        return finite_or_raise(shot_descriptor(cloud.mean(axis=0), cloud, normals, radius), self.name)
