"""Global spin image (153 = 9 x 17 bins): PCL's ``SpinImageEstimation`` at the centroid, support covering the cloud.

The oriented point is the centroid with the cloud's mean (oriented) normal as
the spin axis (the construction of PCL's global VFH); every point votes at
``alpha`` (distance from the axis) and ``beta`` (signed height along the axis)
with bilinear interpolation into a grid of ``image_width + 1`` alpha bins and
``2 image_width + 1`` beta bins of size ``R / image_width``; the image is
normalised to sum 1 so that clouds of different densities compare.
"""

from __future__ import annotations

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, finite_or_raise
from recognition.descriptors.pfh import _NormalsMixin
from recognition.descriptors.shot import enclosing_radius


class SpinImage(_NormalsMixin, CloudDescriptor):
    """Global spin image (153 values summing to 1).

    Parameters
    ----------
    support_radius : float or None
        Support radius in metres; ``None`` = the radius enclosing the cloud around its centroid.
    image_width : int
        Alpha bins minus one (PCL's default 8 gives 9 x 17 = 153).
    normal_radius, normal_orientation, viewpoint
        Normal estimation (see :mod:`recognition.normals`).
    """

    name = "si"
    dim = 153

    def __init__(
        self,
        support_radius: float | None = None,
        image_width: int = 8,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.support_radius = support_radius
        self.image_width = image_width
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint

    def compute(self, points: np.ndarray) -> np.ndarray:
        if self.image_width != 8:
            raise DescriptorError("si: the registered 153-bin layout needs image_width = 8")
        cloud, normals = self._cloud_and_normals(points, 3)
        centre = cloud.mean(axis=0)
        axis = normals.mean(axis=0)
        if not np.linalg.norm(axis) > 1e-9:
            raise DescriptorError("si: the normals cancel out; no spin axis")
        axis /= np.linalg.norm(axis)
        radius = enclosing_radius(cloud) if self.support_radius is None else float(self.support_radius)
        if not radius > 0:
            raise DescriptorError(f"si: support radius must be positive, got {radius}")
        width = self.image_width
        bin_size = radius / width
        direction = cloud - centre
        beta = direction @ axis
        alpha = np.sqrt(np.maximum((direction**2).sum(axis=1) - beta**2, 0.0))
        inside = (np.linalg.norm(direction, axis=1) < radius)
        alpha, beta = alpha[inside] / bin_size, beta[inside] / bin_size + width
        a0 = np.clip(np.floor(alpha).astype(np.int64), 0, width - 1)
        b0 = np.clip(np.floor(beta).astype(np.int64), 0, 2 * width - 1)
        fa, fb = np.clip(alpha - a0, 0, 1), np.clip(beta - b0, 0, 1)
        n_beta = 2 * width + 1
        image = np.zeros((width + 1) * n_beta)
        for da, db, w in ((0, 0, (1 - fa) * (1 - fb)), (1, 0, fa * (1 - fb)), (0, 1, (1 - fa) * fb), (1, 1, fa * fb)):
            image += np.bincount((a0 + da) * n_beta + (b0 + db), weights=w, minlength=image.size)
        total = image.sum()
        if not total > 0:
            raise DescriptorError("si: no point inside the support")
        return finite_or_raise(image / total, self.name)
