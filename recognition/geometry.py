"""What a cloud's producer knows about its geometry: the sensor, the table plane, the skin and grid.

A cloud from anywhere is just points. A cloud written by ``vtac capture`` or ``vtac explore``
also has a *sidecar*, a small JSON file beside it with the same stem (``003.pcd`` ->
``003.json``, ``cloud.pcd`` -> ``cloud.json``), holding a :class:`CloudGeometry`:

``{"format": "vtac-cloud-geometry", "version": 1, "sensor": "camera" | "skin", "frame": ...,
"up": [x, y, z], "table_offset": d, "sensor_position": [x, y, z], "skin": {...}, "grid_step": s}``

- ``up`` and ``table_offset``: the table plane in the cloud's frame, as the capture removed it
  (camera) or as the session used it (skin): a point's height above the table is
  ``points @ up + table_offset`` (m);
- ``sensor_position``: where the sensor was, in the cloud's frame (the camera's optical centre);
  ``sensor_pose``: the sensor's full pose in the cloud's frame, a 4 x 4 row-major matrix
  (the identity for a camera-frame cloud, ``T_base_camera`` for a base-frame one);
- ``skin`` (tactile clouds): ``pitch`` (m), ``rows``, ``cols``, ``beta`` (N) of the skin that
  touched it; ``grid_step``: the exploration grid's step (m); ``press``: how each press ended
  (:class:`PressPolicy`).

Every field is optional. A recognizer uses what is present and estimates the rest
(:func:`estimate_up_robust` for the up direction of a camera cloud with no table plane).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from outputs import atomic_write_text
from recognition.errors import CloudError

SIDECAR_FORMAT = "vtac-cloud-geometry"
SIDECAR_VERSION = 1


@dataclass(frozen=True)
class SkinGeometry:
    """The tactile skin's layout: ``rows`` x ``cols`` modules ``pitch`` apart (m), contact threshold ``beta`` (N)."""

    pitch: float = 0.05 / 6
    rows: int = 6
    cols: int = 6
    beta: float = 0.8

    @property
    def footprint(self) -> tuple[float, float]:
        """Side lengths of the sensing surface (m) along x (columns) and y (rows)."""
        return (self.cols * self.pitch, self.rows * self.pitch)

    def module_offsets(self) -> np.ndarray:
        """Module centres in the skin frame, ``(rows * cols, 2)`` m, centred on the skin's centre."""
        cols = (np.arange(self.cols) - (self.cols - 1) / 2) * self.pitch
        rows = (np.arange(self.rows) - (self.rows - 1) / 2) * self.pitch
        x, y = np.meshgrid(cols, rows)
        return np.column_stack([x.ravel(), y.ravel()])

    def to_dict(self) -> dict[str, Any]:
        return {"pitch": self.pitch, "rows": self.rows, "cols": self.cols, "beta": self.beta}


@dataclass(frozen=True)
class PressPolicy:
    """How each press ended (``vtac explore``'s ``[press]``): the first of these stop conditions.

    ``None`` switches a condition off. Forces in newtons, ``extra_depth`` in metres of setpoint
    travel past the first contact, ``stiffness_z`` the arm's Cartesian stiffness along z (N/m).
    """

    total_force: float | None = 30.0
    module_force_max: float | None = 4.0
    extra_depth: float | None = 0.03
    stiffness_z: float = 1000.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "total_force": self.total_force, "module_force_max": self.module_force_max,
            "extra_depth": self.extra_depth, "stiffness_z": self.stiffness_z,
        }


@dataclass(frozen=True)
class CloudGeometry:
    """What is known of a cloud's frame (see the module docstring); ``None`` fields are unknown."""

    sensor: str | None = None  # "camera" or "skin"
    frame: str | None = None  # "camera", "base", ...
    up: tuple[float, float, float] | None = None
    table_offset: float | None = None
    sensor_position: tuple[float, float, float] | None = None
    sensor_pose: tuple[tuple[float, ...], ...] | None = None  # 4 x 4, the sensor's pose in the cloud's frame
    skin: SkinGeometry | None = None
    grid_step: float | None = None
    press: PressPolicy | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @classmethod
    def of_camera_view(
        cls, frame: str, table_normal: Any, table_offset: float, T_frame_camera: Any
    ) -> CloudGeometry:
        """A camera cloud's geometry: its frame, the table plane removed from it (unit normal toward the camera, offset)
        and the camera's pose in that frame (4 x 4; the identity for a camera-frame cloud)."""
        pose = np.asarray(T_frame_camera, dtype=np.float64)
        return cls(
            sensor="camera", frame=frame, up=tuple(float(v) for v in table_normal),  # type: ignore[arg-type]
            table_offset=float(table_offset), sensor_position=tuple(float(v) for v in pose[:3, 3]),  # type: ignore[arg-type]
            sensor_pose=tuple(tuple(float(v) for v in row) for row in pose),
        )

    @property
    def has_table(self) -> bool:
        return self.up is not None and self.table_offset is not None

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"format": SIDECAR_FORMAT, "version": SIDECAR_VERSION}
        for key in ("sensor", "frame", "up", "table_offset", "sensor_position", "grid_step"):
            value = getattr(self, key)
            if value is not None:
                data[key] = list(value) if isinstance(value, tuple) else value
        if self.sensor_pose is not None:
            data["sensor_pose"] = [list(row) for row in self.sensor_pose]
        if self.skin is not None:
            data["skin"] = self.skin.to_dict()
        if self.press is not None:
            data["press"] = self.press.to_dict()
        return data

    def identity(self) -> str:
        """A stable text of the fields that change a description (cache keys)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "geometry") -> CloudGeometry:
        if data.get("format") != SIDECAR_FORMAT:
            raise CloudError(f"{where}: not a cloud geometry file (format {data.get('format')!r})")
        version = data.get("version")
        if version != SIDECAR_VERSION:
            raise CloudError(f"{where}: geometry version {version!r} is not the supported {SIDECAR_VERSION}")

        def vector(key: str) -> tuple[float, float, float] | None:
            value = data.get(key)
            if value is None:
                return None
            array = np.asarray(value, dtype=np.float64)
            if array.shape != (3,) or not np.isfinite(array).all():
                raise CloudError(f"{where}: {key} must be three finite numbers, got {value!r}")
            return (float(array[0]), float(array[1]), float(array[2]))

        def number(key: str, low: float = -math.inf, high: float = math.inf) -> float | None:
            value = data.get(key)
            if value is None:
                return None
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not (low <= float(value) <= high):
                raise CloudError(f"{where}: {key} must be a number in [{low}, {high}], got {value!r}")
            return float(value)

        up = vector("up")
        if up is not None:
            norm = math.sqrt(sum(v * v for v in up))
            if norm < 1e-9:
                raise CloudError(f"{where}: up must not be the zero vector")
            up = (up[0] / norm, up[1] / norm, up[2] / norm)
        skin = None
        if isinstance(data.get("skin"), dict):
            s = data["skin"]
            try:
                skin = SkinGeometry(float(s["pitch"]), int(s["rows"]), int(s["cols"]), float(s.get("beta", 0.8)))
            except (KeyError, TypeError, ValueError):
                raise CloudError(f"{where}: skin needs pitch, rows and cols, got {s!r}") from None
            if not (0 < skin.pitch < 0.1 and 1 <= skin.rows <= 64 and 1 <= skin.cols <= 64 and skin.beta > 0):
                raise CloudError(f"{where}: implausible skin geometry {s!r}")
        press = None
        if isinstance(data.get("press"), dict):
            values = data["press"]

            def optional_positive(key: str) -> float | None:
                value = values.get(key)
                if value is None:
                    return None
                if not isinstance(value, (int, float)) or isinstance(value, bool) or not (0 <= float(value) < 1e4):
                    raise CloudError(f"{where}: press.{key} must be a non-negative number, got {value!r}")
                return float(value)

            press = PressPolicy(
                optional_positive("total_force"), optional_positive("module_force_max"), optional_positive("extra_depth"),
                optional_positive("stiffness_z") or 1000.0,
            )
        sensor = data.get("sensor")
        if sensor is not None and sensor not in ("camera", "skin"):
            raise CloudError(f"{where}: sensor must be 'camera' or 'skin', got {sensor!r}")
        return cls(
            sensor=sensor,
            frame=data.get("frame") if isinstance(data.get("frame"), str) else None,
            up=up,
            table_offset=number("table_offset", -100.0, 100.0),
            sensor_position=vector("sensor_position"),
            sensor_pose=_pose(data.get("sensor_pose"), where),
            skin=skin,
            grid_step=number("grid_step", 1e-4, 1.0),
            press=press,
        )


def _pose(value: Any, where: str) -> tuple[tuple[float, ...], ...] | None:
    if value is None:
        return None
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        matrix = np.zeros(0)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all() or not np.allclose(matrix[3], [0, 0, 0, 1]):
        raise CloudError(f"{where}: sensor_pose must be a finite 4 x 4 homogeneous matrix")
    return tuple(tuple(float(v) for v in row) for row in matrix)


def sidecar_path(cloud_path: str | os.PathLike[str]) -> Path:
    """The geometry sidecar of a cloud file: same folder and stem, ``.json``."""
    return Path(cloud_path).with_suffix(".json")


def write_geometry(cloud_path: str | os.PathLike[str], geometry: CloudGeometry, *, overwrite: bool = True) -> Path:
    """Write the sidecar of ``cloud_path`` atomically (:func:`outputs.atomic_write_text`), over a file only with ``overwrite``."""
    path = sidecar_path(cloud_path)
    atomic_write_text(path, json.dumps(geometry.to_dict(), indent=1) + "\n", overwrite=overwrite)
    return path


def read_geometry(cloud_path: str | os.PathLike[str]) -> CloudGeometry | None:
    """The sidecar of ``cloud_path`` if there is one, else ``None``.

    Raises
    ------
    CloudError
        If a sidecar exists but is not a valid geometry file.
    """
    path = sidecar_path(cloud_path)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CloudError(f"{path}: unreadable cloud geometry ({exc})") from None
    if not isinstance(data, dict):
        raise CloudError(f"{path}: a cloud geometry file holds one JSON object")
    return CloudGeometry.from_dict(data, str(path))

