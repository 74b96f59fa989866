"""The ``touch-shape`` descriptor: a cloud of either modality as the cell's skin feels it, in metric shape features.

See :mod:`recognition.touch` (the table frame, the virtual exploration) and
:mod:`recognition.shape` (the features).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError
from recognition.geometry import CloudGeometry, PressPolicy, SkinGeometry
from recognition.shape import SHAPE_DIM, shape_features
from recognition.touch import PAD_STIFFNESS, TouchError, VirtualPresses, table_frame, virtual_presses


class TouchShape(CloudDescriptor):
    """Metric touch-shape features of a cloud of either modality (registered as ``touch-shape``).

    A camera cloud (``sensor="camera"``) is brought to the table frame and explored virtually
    with the cell's skin on its grid and the cell's press policy
    (:func:`recognition.touch.virtual_exploration`), at a grid yaw and a pad stiffness drawn for
    it from its own content (so a cloud always gives the same vector, and a dataset of views
    spans the range); a tactile cloud (``sensor="skin"``)
    is only brought to the table frame. Then :func:`shape_features`.

    Parameters
    ----------
    sensor : {"camera", "skin"} or None
        The modality's convention when the cloud has no geometry; ``None`` takes the geometry's.
    grid_step : float
        The exploration grid's step (m), for the virtual exploration.
    pitch, rows, cols, beta : skin layout and contact threshold (m, count, count, N)
    total_force, module_force_max, extra_depth, stiffness_z : the press policy (:class:`~recognition.geometry.PressPolicy`)
    stiffness_range : (float, float)
        Pad stiffnesses (N/m^1.5) drawn from, log-uniformly, for a camera cloud: a skin's exact
        stiffness need not be known.
    report_margin : float
        See :func:`recognition.touch.virtual_exploration`.
    cell : float
        Raster resolution (m).
    """

    name: ClassVar[str] = "touch-shape"
    dim: ClassVar[int] = SHAPE_DIM
    uses_geometry: ClassVar[bool] = True
    role_aware: ClassVar[bool] = True

    def __init__(
        self, sensor: str | None = None, grid_step: float = 0.01, pitch: float = 0.05 / 6, rows: int = 6, cols: int = 6,
        beta: float = 0.8, total_force: float | None = 30.0, module_force_max: float | None = 4.0,
        extra_depth: float | None = 0.03, stiffness_z: float = 1000.0,
        stiffness_range: tuple[float, float] = (0.5 * PAD_STIFFNESS, 2.0 * PAD_STIFFNESS), report_margin: float = 1.1,
        cell: float = 0.002,
    ) -> None:
        self.sensor = sensor
        self.grid_step = grid_step
        self.pitch = pitch
        self.rows = rows
        self.cols = cols
        self.beta = beta
        self.total_force = total_force
        self.module_force_max = module_force_max
        self.extra_depth = extra_depth
        self.stiffness_z = stiffness_z
        self.stiffness_range = stiffness_range
        self.report_margin = report_margin
        self.cell = cell

    def touched(self, points: np.ndarray, geometry: CloudGeometry | None = None) -> np.ndarray:
        """The cloud as this skin feels it, in the table frame, ``(M, 3)``."""
        sensor = (geometry.sensor if geometry is not None and geometry.sensor else None) or self.sensor
        if sensor not in ("camera", "skin"):
            raise DescriptorError("touch-shape: the sensor of the cloud is unknown (give sensor='camera' or 'skin')")
        try:
            local = table_frame(points, geometry, sensor)
            if sensor == "skin":
                return local[local[:, 2] > 0.0]
            felt = self._explore(local).points
        except TouchError as exc:
            raise DescriptorError(f"touch-shape: {exc}") from None
        if self._distinct(felt) >= 3:
            return felt
        # A fragment of an object (a view the segmentation cut short) can be smaller than what one press of the
        # skin resolves: its upper envelope on the module lattice stands in for the virtual presses.
        top = local[local[:, 2] >= local[:, 2].max() - 0.003]
        lattice = np.unique(np.round(top[:, :2] / self.pitch), axis=0) * self.pitch
        return np.column_stack([lattice, np.full(len(lattice), float(np.median(top[:, 2])))])

    def _explore(self, local: np.ndarray) -> VirtualPresses:
        """The virtual exploration of a table-frame camera cloud, at the yaw and pad stiffness drawn from its content."""
        digest = int.from_bytes(np.ascontiguousarray(local[:64]).tobytes()[:8].ljust(8, b"\0"), "little")
        rng = np.random.default_rng([len(local), digest % (2**63)])
        low, high = self.stiffness_range
        return virtual_presses(
            local, skin=SkinGeometry(self.pitch, self.rows, self.cols, self.beta), step=self.grid_step,
            policy=PressPolicy(self.total_force, self.module_force_max, self.extra_depth, self.stiffness_z),
            stiffness=float(np.exp(rng.uniform(np.log(low), np.log(high)))), report_margin=self.report_margin,
            yaw=float(rng.uniform(0.0, 2 * math.pi)),
        )

    def presses(self, points: np.ndarray, geometry: CloudGeometry | None = None) -> VirtualPresses:
        """A camera cloud's virtual exploration press by press (what :meth:`touched` gives, with each point's vertex).

        Raises
        ------
        DescriptorError
            If the cloud is not a camera cloud or cannot be explored.
        """
        sensor = (geometry.sensor if geometry is not None and geometry.sensor else None) or self.sensor
        if sensor != "camera":
            raise DescriptorError("touch-shape: only a camera cloud is explored virtually")
        try:
            return self._explore(table_frame(points, geometry, sensor))
        except TouchError as exc:
            raise DescriptorError(f"touch-shape: {exc}") from None

    def features_of_touched(self, felt: np.ndarray) -> np.ndarray:
        """Features of points already as the skin felt them, in the table frame (a part of an exploration)."""
        distinct = self._distinct(felt)
        if distinct < 3:
            raise DescriptorError(f"touch-shape: fewer than 3 distinct touched places ({distinct} of {len(felt)} points)")
        try:
            return shape_features(felt, pitch=self.pitch, cell=self.cell)
        except TouchError as exc:
            raise DescriptorError(f"touch-shape: {exc}") from None

    def _distinct(self, felt: np.ndarray) -> int:
        return len(np.unique(np.round(felt[:, :2] / (self.pitch / 4)), axis=0))

    def compute(self, points: np.ndarray, geometry: CloudGeometry | None = None) -> np.ndarray:
        felt = self.touched(points, geometry)
        distinct = self._distinct(felt)
        if distinct < 3:
            # Identical or coincident points (a corrupt or degenerate cloud): no outline to describe.
            raise DescriptorError(f"touch-shape: fewer than 3 distinct touched places ({distinct} of {len(felt)} points)")
        try:
            return shape_features(felt, pitch=self.pitch, cell=self.cell)
        except TouchError as exc:
            raise DescriptorError(f"touch-shape: {exc}") from None
