"""The cell's calibration: where the table and the camera are, as the robot measured them.

A skin calibration (:mod:`calibration.model`) describes the skin; a *cell* calibration describes the
robot cell the skin works in: the table plane in the arm's base frame, measured by touching the bare
table (:mod:`calibration.table`), and the depth camera's pose, measured by seeing and touching a ball
(:mod:`calibration.camera`). Sessions read them instead of a configured height or a RANSAC guess, and
instead of the camera's nominal mounting.

The file is versioned JSON (``vtac-cell-calibration``, version 1), written atomically. It names the
cell and the skin it was measured with; :meth:`CellCalibration.load` refuses a file of another cell or
another skin (the table plane is measured through that skin's pads and module positions).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import CalibrationFormatError, SerialMismatchError, UnsupportedVersionError
from calibration.model import utc_now
from outputs import atomic_write_text

FORMAT_NAME = "vtac-cell-calibration"
FORMAT_VERSION = 1


class CellMismatchError(SerialMismatchError):
    """A cell calibration belongs to another cell than the one it is used with."""


@dataclass(frozen=True, eq=False)
class TablePlane:
    """The table top as a plane ``normal . p + offset = 0`` in the base frame (normal up, metres).

    ``points`` are the surface points the fit used (base frame, m); the residuals are their distances
    to the plane.
    """

    normal: np.ndarray  # (3,) unit, z > 0
    offset: float  # m
    points: np.ndarray  # (N, 3) m
    touches: int
    created: str = field(default_factory=utc_now)

    @property
    def residuals(self) -> np.ndarray:
        return self.points @ self.normal + self.offset

    @property
    def residual_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2))) if len(self.points) else 0.0

    @property
    def residual_max_m(self) -> float:
        return float(np.max(np.abs(self.residuals))) if len(self.points) else 0.0

    @property
    def tilt_deg(self) -> float:
        """Angle between the plane's normal and base +z, degrees."""
        return math.degrees(math.acos(min(1.0, float(self.normal[2]))))

    def height_at(self, x: float | np.ndarray, y: float | np.ndarray) -> Any:
        """Table z under base-frame ``(x, y)`` (m)."""
        n = self.normal
        return -(self.offset + n[0] * np.asarray(x) + n[1] * np.asarray(y)) / n[2]

    def to_dict(self) -> dict[str, Any]:
        return {
            "normal": [float(v) for v in self.normal],
            "offset_m": float(self.offset),
            "touches": int(self.touches),
            "residual_rms_m": self.residual_rms_m,
            "residual_max_m": self.residual_max_m,
            "tilt_deg": self.tilt_deg,
            "points": np.round(self.points, 9).tolist(),
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str) -> TablePlane:
        try:
            normal = np.asarray(data["normal"], dtype=np.float64)
            offset = float(data["offset_m"])
            points = np.asarray(data.get("points", []), dtype=np.float64).reshape(-1, 3)
            touches = int(data["touches"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationFormatError(f"{source}: malformed table plane ({exc})") from None
        length = float(np.linalg.norm(normal)) if normal.shape == (3,) else 0.0
        if not (np.isfinite(normal).all() and math.isfinite(offset) and np.isfinite(points).all()) or length < 1e-9:
            raise CalibrationFormatError(f"{source}: the table plane must have a finite, non-zero normal and offset")
        if normal[2] / length < math.cos(math.radians(45.0)):
            raise CalibrationFormatError(f"{source}: the table normal {normal.tolist()} is not upward")
        return cls(normal / length, offset / length, points, touches, str(data.get("created", "")))


def _require_identity(cell: str, skin: str, source: str, expected_cell: str | None, expected_skin: str | None) -> None:
    if expected_cell is not None and cell != expected_cell:
        raise CellMismatchError(f"{source} is for cell {cell!r}, not for cell {expected_cell!r}")
    if expected_skin is not None and skin != expected_skin:
        raise SerialMismatchError(f"{source} was measured with skin {skin!r}, the connected skin is {expected_skin!r}")


@dataclass(frozen=True, eq=False)
class CameraPose:
    """The depth camera's pose ``T_base_camera`` (4, 4; metres) and how it was measured."""

    T_base_camera: np.ndarray
    residual_rms_m: float  # ball centres, camera (mapped) against skin
    places: int
    created: str = field(default_factory=utc_now)

    def to_dict(self) -> dict[str, Any]:
        return {
            "T_base_camera": self.T_base_camera.tolist(),
            "residual_rms_m": float(self.residual_rms_m),
            "places": int(self.places),
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str) -> CameraPose:
        try:
            T = np.asarray(data["T_base_camera"], dtype=np.float64)
            rms, places = float(data["residual_rms_m"]), int(data["places"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationFormatError(f"{source}: malformed camera pose ({exc})") from None
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise CalibrationFormatError(f"{source}: T_base_camera must be a finite 4 x 4 matrix")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
            raise CalibrationFormatError(f"{source}: T_base_camera is not a rigid transform")
        return cls(T, rms, places, str(data.get("created", "")))


@dataclass(frozen=True, eq=False)
class CellCalibration:
    """What a cell calibration file holds: the cell and skin it is for, the table plane, the camera pose."""

    cell: str  # the cell's name (the arm's controller, e.g. ``sim`` or an FRI address the lab names)
    skin_serial: str  # the skin the table and the ball were touched with
    table: TablePlane | None = None
    camera: CameraPose | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "cell": self.cell,
            "skin_serial": self.skin_serial,
            "table": None if self.table is None else self.table.to_dict(),
            "camera": None if self.camera is None else self.camera.to_dict(),
        }

    @classmethod
    def from_dict(
        cls,
        data: Mapping[str, Any],
        *,
        source: str = "cell calibration",
        expected_cell: str | None = None,
        expected_skin: str | None = None,
    ) -> CellCalibration:
        if not isinstance(data, Mapping) or data.get("format") != FORMAT_NAME:
            raise CalibrationFormatError(f"{source}: not a cell calibration (format {FORMAT_NAME!r} expected)")
        version = data.get("version")
        if version != FORMAT_VERSION:
            raise UnsupportedVersionError(f"{source}: cell calibration version {version!r}, this vtac reads {FORMAT_VERSION}")
        cell, skin = data.get("cell"), data.get("skin_serial")
        if not isinstance(cell, str) or not isinstance(skin, str):
            raise CalibrationFormatError(f"{source}: 'cell' and 'skin_serial' must be strings")
        _require_identity(cell, skin, source, expected_cell, expected_skin)
        table, camera = data.get("table"), data.get("camera")
        return cls(
            cell,
            skin,
            None if table is None else TablePlane.from_dict(table, source),
            None if camera is None else CameraPose.from_dict(camera, source),
        )

    def require(self, cell: str, skin_serial: str, source: str) -> None:
        """Refuse this calibration for another cell or skin (naming both)."""
        _require_identity(self.cell, self.skin_serial, source, cell, skin_serial)

    def with_table(self, table: TablePlane) -> CellCalibration:
        return CellCalibration(self.cell, self.skin_serial, table, self.camera)

    def with_camera(self, camera: CameraPose) -> CellCalibration:
        return CellCalibration(self.cell, self.skin_serial, self.table, camera)

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write atomically; an existing file is replaced only with ``overwrite``."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n", overwrite=overwrite)

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], *, expected_cell: str | None = None, expected_skin: str | None = None
    ) -> CellCalibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise CalibrationFormatError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from None
        except UnicodeDecodeError:
            raise CalibrationFormatError(f"{path}: not a text file") from None
        return cls.from_dict(data, source=str(path), expected_cell=expected_cell, expected_skin=expected_skin)


def upward_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane ``normal . p + offset = 0`` (SVD of the centred points), normal turned up."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    if normal[2] < 0:
        normal = -normal
    return normal, -float(normal @ centroid)


def fit_table_plane(points: np.ndarray, touches: int) -> TablePlane:
    """The table plane through the module points of ``touches`` touches (:func:`upward_plane`)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return TablePlane(*upward_plane(points), points, touches)
