"""Modality-aware descriptors ``modal-clue`` (642) and ``modal-concat`` (994), the descriptors of ``tl-cmr-plus``.

Each cloud, after the seed's equalization, is expressed in its up frame (:mod:`recognition.modality`:
visual clouds from the camera at their origin, tactile clouds from the base frame's +z), optionally
reduced to what a skin pressing from above could feel, and its normals point toward +z of that frame,
i.e. toward the sensor in both modalities. The sensor is the only modality-specific parameter; it says
which frame convention the cloud comes in, which the role of the clouds gives (source clouds: camera;
target: skin; see :meth:`recognition.composition.NamedPipeline.make_descriptor`). Without a sensor the
descriptor refuses to describe (it cannot know the frame) rather than describe one modality as the other.

Beside the fusion of ESF and SHOT (the seed's CLUE SVD, or ESF alone) come the metric footprint extents
(length, width in metres), which :class:`recognition.improved.PlusTransferClassifier` keeps out of the transfer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, as_cloud, finite_or_raise
from recognition.descriptors.clue import clue_from
from recognition.descriptors.esf import ESF
from recognition.descriptors.shot import SHOT
from recognition.equalize import voxel_grid
from recognition.modality import SENSORS, dilate_by_modules, estimate_up, rotation_to_z, touchable_mask

FUSIONS = ("clue", "esf")


def modal_points(
    points: np.ndarray, sensor: str, *, align: bool = True, touch: bool = False, footprint: float = 0.05,
    depth: float = 0.003, touch_cell: float = 0.005, dilation: float = 0.0, leaf: float = 0.005,
) -> np.ndarray:
    """A cloud in its up frame (``align``), reduced to its touchable part (``touch``); see :mod:`recognition.modality`.

    Without ``align`` the cloud stays in its own frame (``touch`` then needs the skin's frame).
    """
    cloud = as_cloud(points, min_points=3, what="modal")
    if align:
        rotation = rotation_to_z(estimate_up(cloud, sensor))  # type: ignore[arg-type]
        cloud = (cloud - cloud.mean(axis=0)) @ rotation.T
    if touch:
        if not align and sensor != "skin":
            raise DescriptorError("modal: touch simulation needs the up frame (align=True) for camera clouds")
        keep = touchable_mask(cloud, footprint=footprint, depth=depth, cell=touch_cell)
        if keep.sum() >= 10:
            cloud = cloud[keep]
    if dilation > 0 and sensor == "camera":
        if not align:
            raise DescriptorError("modal: module dilation needs the up frame (align=True)")
        # back to the equalized density: the added cells are finer than the equalization's voxels
        cloud = voxel_grid(dilate_by_modules(cloud, radius=dilation, cell=min(0.0025, dilation)), leaf)
    return cloud


def footprint_extents(points_up: np.ndarray) -> np.ndarray:
    """Length and width (m) of an up-frame cloud's footprint: its extents along its principal axes in the x-y plane.

    Unlike ESF (scaled to the farthest point) these are metric, and they are what both
    sensors measure alike of a flat object: the size of its top.
    """
    xy = points_up[:, :2] - points_up[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    projected = xy @ vt.T
    return np.ptp(projected, axis=0)


class ModalDescriptor(CloudDescriptor):
    """ESF and SHOT of a cloud in its up frame, normals toward the sensor, fused to 640 values, then its footprint (2, m).

    Output (642): the fusion (640) followed by :func:`footprint_extents` (length, width in
    metres), which :class:`PlusTransferClassifier` keeps out of the transfer (``extent_dims``).

    Parameters
    ----------
    sensor : {"camera", "skin"} or None
        Frame convention of the clouds this object describes: ``"camera"`` (sensor at the
        origin) or ``"skin"`` (robot base frame, +z up). ``None`` refuses to describe.
    align, touch, footprint, depth, touch_cell, dilation
        See :func:`modal_points` (metres); ``dilation`` (camera clouds only) is the half-width of
        the skin modules' reach beyond the outline (:func:`recognition.modality.dilate_by_modules`).
    fusion : {"clue", "esf"}
        ``"clue"``: :func:`recognition.descriptors.clue.clue_from` with ``scaling`` and
        ``shot_weight``; ``"esf"``: ESF alone.
    seed, normal_radius, shot_radius
        ESF and SHOT parameters.
    """

    name = "modal-clue"
    dim = 642
    role_aware = True

    def __init__(
        self,
        sensor: str | None = None,
        align: bool = True,
        touch: bool = False,
        footprint: float = 0.05,
        depth: float = 0.003,
        touch_cell: float = 0.005,
        dilation: float = 0.0,
        fusion: str = "clue",
        scaling: str = "unit",
        shot_weight: float = 0.7,
        seed: int | None = 0,
        normal_radius: float = 0.01,
        shot_radius: float | None = None,
    ) -> None:
        self.sensor = sensor
        self.align = align
        self.touch = touch
        self.footprint = footprint
        self.depth = depth
        self.touch_cell = touch_cell
        self.dilation = dilation
        self.fusion = fusion
        self.scaling = scaling
        self.shot_weight = shot_weight
        self.seed = seed
        self.normal_radius = normal_radius
        self.shot_radius = shot_radius

    def _normal_convention(self) -> dict[str, Any]:
        if self.align or self.sensor == "skin":
            return {"normal_orientation": "up"}
        return {"normal_orientation": "viewpoint", "viewpoint": (0.0, 0.0, 0.0)}

    def parts(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ESF (640), SHOT (352) and footprint extents (2, m) of the modality-processed cloud."""
        if self.sensor not in SENSORS:
            raise DescriptorError(
                f"{self.name}: sensor must be one of {', '.join(SENSORS)} (source clouds 'camera', target clouds 'skin'), "
                f"got {self.sensor!r}; describe clouds through a role-aware pipeline (NamedPipeline.make_descriptor)"
            )
        cloud = modal_points(points, self.sensor, align=self.align, touch=self.touch, footprint=self.footprint,
                             depth=self.depth, touch_cell=self.touch_cell, dilation=self.dilation)
        esf = ESF(seed=self.seed).compute(cloud)
        shot = SHOT(shot_radius=self.shot_radius, normal_radius=self.normal_radius, **self._normal_convention()).compute(cloud)
        return esf, shot, footprint_extents(cloud)

    def compute(self, points: np.ndarray) -> np.ndarray:
        if self.fusion not in FUSIONS:
            raise DescriptorError(f"{self.name}: unknown fusion {self.fusion!r}; expected one of {', '.join(FUSIONS)}")
        esf, shot, extents = self.parts(points)
        vector = esf if self.fusion == "esf" else clue_from(esf, shot, self.scaling, self.shot_weight)
        return finite_or_raise(np.concatenate([vector, extents]), self.name)


class ModalConcat(ModalDescriptor):
    """ESF (640), SHOT (352) and the footprint extents (2, m) of the modality-processed cloud (for studies of fusions)."""

    name = "modal-concat"
    dim = 994

    def compute(self, points: np.ndarray) -> np.ndarray:
        esf, shot, extents = self.parts(points)
        return finite_or_raise(np.concatenate([esf, shot, extents]), self.name)
