"""The skin calibration as data: one versioned JSON file per skin, keyed by its serial number.

A :class:`SkinCalibration` holds everything the rest of the system needs to turn a skin's raw
stream into geometry and forces:

- the nominal grid (rows, columns, pitch, origin) the skin was built to;
- ``T_ee_skin``, the skin's mounting on the end effector (4 x 4, metres);
- per-module positions and outward normals in the end-effector frame (``(36, 3)`` each);
- per-module force models (raw counts minus tare -> ``(Fx, Fy, Fz)`` newtons in the skin frame) with their
  fit statistics and flags (dead, saturated);
- the tare (per-module zero counts);
- for each part, when and by which procedure it was determined.

It implements the drivers' ``ForceCalibration`` protocol (``serial_number`` and ``counts_to_force``), so a
driver receives it as plain data without importing this package. Files are only ever written by this
package (:meth:`SkinCalibration.save`, atomic) and read with :meth:`SkinCalibration.load`, which refuses a
file of an unknown format version or one made for another skin.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import (
    CalibrationFormatError,
    NotCalibratedError,
    SerialMismatchError,
    UnsupportedVersionError,
)
from calibration.force_model import ModuleForceModel, model_from_dict, model_to_dict, polynomial_features
from drivers.skin.base import (
    COUNTS_MAX,
    DEFAULT_T_EE_SKIN,
    MODULE_PITCH_M,
    N_CHANNELS,
    N_COLS,
    N_ROWS,
)
from outputs import atomic_write_text

FORMAT_NAME = "vtac-skin-calibration"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
CALIBRATION_DIR_ENV = "VTAC_CALIBRATION_DIR"
_MAX_REACH_M = 1.0  # metres from the flange: the skin's modules and its mounting lie within centimetres of it


def utc_now() -> str:
    """The current time as an ISO-8601 UTC string (seconds), the format of every date in the file."""
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def default_calibration_dir() -> Path:
    """Where calibration files live unless a path is given: ``$VTAC_CALIBRATION_DIR`` or ``~/.local/share/vtac/calibration``."""
    explicit = os.environ.get(CALIBRATION_DIR_ENV)
    if explicit:
        return Path(explicit)
    return Path.home() / ".local" / "share" / "vtac" / "calibration"


def calibration_path(serial_number: str, directory: str | os.PathLike[str] | None = None) -> Path:
    """The conventional file of a skin: ``<directory>/<serial_number>.json``."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in serial_number)
    return Path(directory if directory is not None else default_calibration_dir()) / f"{safe}.json"


# --------------------------------------------------------------------------------------------------------------
# Parts of the calibration


@dataclass(frozen=True)
class GridSpec:
    """The grid the skin was built to.

    Module ``i = row * cols + col`` is nominally at ``origin + ((col - (cols-1)/2) pitch, (row - (rows-1)/2) pitch, 0)``
    in the skin frame (metres); ``origin`` is the grid centre (the skin frame's origin, so zero by construction).
    """

    rows: int = N_ROWS
    cols: int = N_COLS
    pitch_m: float = MODULE_PITCH_M
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise CalibrationFormatError(f"grid must have at least one row and column, got {self.rows} x {self.cols}")
        if not (math.isfinite(self.pitch_m) and self.pitch_m > 0):
            raise CalibrationFormatError(f"grid pitch_m must be a finite length > 0 m, got {self.pitch_m!r}")
        if len(self.origin_m) != 3 or not all(math.isfinite(v) for v in self.origin_m):
            raise CalibrationFormatError(f"grid origin_m must be 3 finite coordinates (m), got {self.origin_m!r}")

    def module_positions(self) -> np.ndarray:
        """Nominal module centres in the skin frame, ``(rows*cols, 3)`` metres."""
        rows, cols = np.divmod(np.arange(self.rows * self.cols), self.cols)
        local = np.column_stack(
            [(cols - (self.cols - 1) / 2) * self.pitch_m, (rows - (self.rows - 1) / 2) * self.pitch_m, np.zeros(rows.size)]
        )
        return local + np.asarray(self.origin_m, dtype=float)




@dataclass(frozen=True)
class ProcedureRecord:
    """When and how one part of the calibration was determined."""

    date: str  # ISO-8601 UTC
    procedure: str  # e.g. "nominal", "force-fit", "tare", "pin-and-plate"
    details: dict[str, Any] = field(default_factory=dict)  # JSON-serialisable parameters and results


# --------------------------------------------------------------------------------------------------------------
# The calibration


@dataclass(frozen=True, eq=False)
class SkinCalibration:
    """Calibration of one skin; implements the drivers' ``ForceCalibration`` protocol.

    Parameters
    ----------
    serial_number : str
        The skin this calibration belongs to (from ``Skin.identify()``).
    grid : GridSpec
        The nominal grid.
    T_ee_skin : ndarray (4, 4)
        Mounting of the skin frame on the end effector, metres.
    module_positions_ee : ndarray (36, 3)
        Module centres in the end-effector frame, metres.
    module_normals_ee : ndarray (36, 3)
        Outward unit normals of the sensing surface at each module, end-effector frame.
    force_models : tuple of ModuleForceModel or None
        One per module, or ``None`` when the forces are not calibrated.
    tare_counts : ndarray (36, 4) or None
        Per-module zero, raw counts, subtracted before the force model.
    records : dict
        Part name (``"geometry"``, ``"force"``, ``"tare"``) -> :class:`ProcedureRecord`.
    """

    serial_number: str
    grid: GridSpec
    T_ee_skin: np.ndarray
    module_positions_ee: np.ndarray
    module_normals_ee: np.ndarray
    force_models: tuple[ModuleForceModel, ...] | None = None
    tare_counts: np.ndarray | None = None
    records: dict[str, ProcedureRecord] = field(default_factory=dict)
    created: str = field(default_factory=utc_now)

    def __post_init__(self) -> None:
        n = self.grid.rows * self.grid.cols
        _check_shape("T_ee_skin", self.T_ee_skin, (4, 4))
        rotation = self.T_ee_skin[:3, :3]
        # A mounting is a rigid motion: anything else (a singular matrix) would scale or fold the module positions.
        with np.errstate(over="ignore", invalid="ignore"):  # entries near the float limit: simply not a rotation
            orthonormal = np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
        if not (np.allclose(self.T_ee_skin[3], [0.0, 0.0, 0.0, 1.0]) and orthonormal and np.linalg.det(rotation) > 0):
            raise CalibrationFormatError("T_ee_skin is not a rigid transform (a rotation and a translation)")
        _check_shape("module_positions_ee", self.module_positions_ee, (n, 3))
        _check_shape("module_normals_ee", self.module_normals_ee, (n, 3))
        # The skin sits on the flange: a module or mounting a metre away is a damaged file, not a calibration.
        reach = max(float(np.abs(self.module_positions_ee).max()), float(np.abs(self.T_ee_skin[:3, 3]).max()))
        if reach > _MAX_REACH_M:
            raise CalibrationFormatError(f"module positions or mounting {reach:.3g} m from the flange (at most {_MAX_REACH_M} m)")
        if not np.allclose(np.linalg.norm(self.module_normals_ee, axis=1), 1.0, atol=1e-6):
            raise CalibrationFormatError("module_normals_ee are not unit vectors")
        if self.tare_counts is not None:
            _check_shape("tare_counts", self.tare_counts, (n, N_CHANNELS))
            if np.any((self.tare_counts < 0) | (self.tare_counts > COUNTS_MAX)):
                raise CalibrationFormatError(f"tare_counts outside the ADC's 0..{COUNTS_MAX} counts")
        if self.force_models is not None and len(self.force_models) != n:
            raise CalibrationFormatError(f"force_models has {len(self.force_models)} entries, expected {n}")
        if not self.serial_number:
            raise CalibrationFormatError("serial_number is empty")

    # ----------------------------------------------------------------------------------------------------------
    # ForceCalibration protocol

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        """Forces ``(..., 36, 3)`` newtons in the skin frame from raw counts ``(..., 36, 4)``.

        Applies the tare, then each module's model. Modules that are not usable (dead, saturated, not
        calibrated) report zero force; :attr:`usable_modules` says which.
        """
        if self.force_models is None or self.tare_counts is None:
            raise NotCalibratedError(
                f"skin {self.serial_number}: the calibration has no force models (run `vtac calibrate force`)"
            )
        counts = np.asarray(counts, dtype=float)
        if counts.shape[-2:] != (self.n_modules, N_CHANNELS):
            raise CalibrationFormatError(f"counts must have shape (..., {self.n_modules}, {N_CHANNELS}), got {counts.shape}")
        exponents, coefficients, offset, scale, low, high = self._stacked_models()
        z = np.clip((counts - self.tare_counts - offset) / scale, low, high)
        features = polynomial_features(z, exponents)  # (..., 36, F)
        return np.einsum("...mf,maf->...ma", features, coefficients)

    def _stacked_models(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # All modules share the union of their monomials (zero coefficients where a module has none), so one
        # vectorised evaluation serves a whole frame or a whole recording.
        cached = self.__dict__.get("_stacked")
        if cached is not None:
            return cached  # type: ignore[no-any-return]
        assert self.force_models is not None
        union = sorted(
            {tuple(int(v) for v in row) for m in self.force_models for row in m.exponents},
            key=lambda r: (sum(r), [-v for v in r]),
        )
        exponents = np.array(union, dtype=int)
        index = {row: k for k, row in enumerate(union)}
        coefficients = np.zeros((self.n_modules, 3, len(union)))
        offset = np.zeros((self.n_modules, N_CHANNELS))
        scale = np.ones((self.n_modules, N_CHANNELS))
        low = np.full((self.n_modules, N_CHANNELS), -np.inf)
        high = np.full((self.n_modules, N_CHANNELS), np.inf)
        for m, model in enumerate(self.force_models):
            if not model.usable:
                continue
            for k, row in enumerate(model.exponents):
                coefficients[m, :, index[tuple(int(v) for v in row)]] = model.coefficients[:, k]
            offset[m] = model.input_offset
            scale[m] = model.input_scale
            if model.input_min is not None and model.input_max is not None:
                low[m], high[m] = model.input_min, model.input_max
        stacked = (exponents, coefficients, offset, scale, low, high)
        object.__setattr__(self, "_stacked", stacked)  # frozen dataclass: derived cache only
        return stacked

    # ----------------------------------------------------------------------------------------------------------
    # Derived views

    @property
    def n_modules(self) -> int:
        return self.grid.rows * self.grid.cols

    @property
    def has_force(self) -> bool:
        return self.force_models is not None and self.tare_counts is not None

    def require_usable_forces(self, source: str = "calibration") -> None:
        """Raise :class:`NotCalibratedError` if the file has force models but none of them is usable.

        Such a calibration turns every frame into zero force: a session with it finds no contact.
        """
        if self.force_models is not None and not any(m.usable for m in self.force_models):
            raise NotCalibratedError(
                f"{source}: none of the {self.n_modules} modules of skin {self.serial_number} has a usable force model "
                "(refit it with vtac calibrate force)"
            )

    @property
    def usable_modules(self) -> np.ndarray:
        """``(36,)`` bool: modules whose forces are calibrated and trusted (all True without force models)."""
        if self.force_models is None:
            return np.ones(self.n_modules, dtype=bool)
        return np.array([m.usable for m in self.force_models])

    def module_positions_skin(self) -> np.ndarray:
        """Module centres in the skin frame, ``(36, 3)`` metres."""
        return transform_points(np.linalg.inv(self.T_ee_skin), self.module_positions_ee)

    def nominal_positions_ee(self) -> np.ndarray:
        """Where the nominal grid puts the modules in the end-effector frame with this ``T_ee_skin``."""
        return transform_points(self.T_ee_skin, self.grid.module_positions())

    # ----------------------------------------------------------------------------------------------------------
    # Updating parts (each returns a new calibration; the file is only changed by save)

    def with_force(
        self, force_models: Sequence[ModuleForceModel], tare_counts: np.ndarray, record: ProcedureRecord
    ) -> SkinCalibration:
        records = {**self.records, "force": record, "tare": ProcedureRecord(record.date, "force-recording-zero", {})}
        return dataclasses.replace(
            self, force_models=tuple(force_models), tare_counts=np.asarray(tare_counts, float), records=records
        )

    def with_tare(self, tare_counts: np.ndarray, record: ProcedureRecord) -> SkinCalibration:
        return dataclasses.replace(
            self, tare_counts=np.asarray(tare_counts, dtype=float), records={**self.records, "tare": record}
        )

    def with_geometry(
        self, T_ee_skin: np.ndarray, module_positions_ee: np.ndarray, module_normals_ee: np.ndarray, record: ProcedureRecord
    ) -> SkinCalibration:
        return dataclasses.replace(
            self,
            T_ee_skin=np.asarray(T_ee_skin, dtype=float),
            module_positions_ee=np.asarray(module_positions_ee, dtype=float),
            module_normals_ee=np.asarray(module_normals_ee, dtype=float),
            records={**self.records, "geometry": record},
        )

    # ----------------------------------------------------------------------------------------------------------
    # Serialisation

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "serial_number": self.serial_number,
            "created": self.created,
            "grid": {
                "rows": self.grid.rows,
                "cols": self.grid.cols,
                "pitch_m": self.grid.pitch_m,
                "origin_m": list(self.grid.origin_m),
            },
            "T_ee_skin": self.T_ee_skin.tolist(),
            "module_positions_ee": self.module_positions_ee.tolist(),
            "module_normals_ee": self.module_normals_ee.tolist(),
            "tare_counts": None if self.tare_counts is None else self.tare_counts.tolist(),
            "force_models": None if self.force_models is None else [model_to_dict(m) for m in self.force_models],
            "records": {name: dataclasses.asdict(r) for name, r in self.records.items()},
        }

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], expected_serial: str | None = None, source: str = "calibration"
    ) -> SkinCalibration:
        if not isinstance(data, Mapping) or data.get("format") != FORMAT_NAME:
            raise CalibrationFormatError(
                f"{source}: not a vtac skin calibration (format tag {data.get('format')!r})"
                if isinstance(data, Mapping)
                else f"{source}: not a vtac skin calibration"
            )
        version = data.get("version")
        if isinstance(version, bool) or not isinstance(version, int) or version not in SUPPORTED_VERSIONS:  # True == 1
            given = f"{version!r} (a {type(version).__name__}, not an integer)" if not isinstance(version, int) else str(version)
            raise UnsupportedVersionError(
                f"{source}: calibration format version {given} is not supported (this vtac reads {list(SUPPORTED_VERSIONS)})"
            )
        serial = data.get("serial_number")
        if not isinstance(serial, str):
            raise CalibrationFormatError(f"{source}: serial_number missing")
        if expected_serial is not None and serial != expected_serial:
            raise SerialMismatchError(f"{source} is for skin {serial!r}, not for skin {expected_serial!r}")
        try:
            g = data["grid"]
            grid = GridSpec(int(g["rows"]), int(g["cols"]), float(g["pitch_m"]), tuple(float(v) for v in g["origin_m"]))  # type: ignore[arg-type]
            if (g["rows"], g["cols"]) != (N_ROWS, N_COLS) or isinstance(g["rows"], bool) or isinstance(g["cols"], bool):
                raise CalibrationFormatError(f"grid is {g['rows']!r} x {g['cols']!r} modules; the skin has {N_ROWS} x {N_COLS}")
            models = data.get("force_models")
            tare = data.get("tare_counts")
            return cls(
                serial_number=serial,
                grid=grid,
                T_ee_skin=_array(data["T_ee_skin"]),
                module_positions_ee=_array(data["module_positions_ee"]),
                module_normals_ee=_array(data["module_normals_ee"]),
                force_models=None if models is None else tuple(model_from_dict(m) for m in models),
                tare_counts=None if tare is None else _array(tare),
                records={
                    k: ProcedureRecord(str(v["date"]), str(v["procedure"]), dict(v.get("details", {})))
                    for k, v in data.get("records", {}).items()
                },
                created=str(data.get("created", "")),
            )
        except CalibrationFormatError as exc:
            raise CalibrationFormatError(f"{source}: {exc}") from exc
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise CalibrationFormatError(f"{source}: malformed calibration ({type(exc).__name__}: {exc})") from exc

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = True) -> Path:
        """Write the calibration atomically (:func:`outputs.atomic_write_text`), over a file only with ``overwrite``."""
        path = Path(path)
        text = _compact_number_lists(json.dumps(self.to_dict(), indent=1, allow_nan=False))
        atomic_write_text(path, text + "\n", overwrite=overwrite)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], expected_serial: str | None = None) -> SkinCalibration:
        """Read a calibration file; a file for another skin or of an unknown version raises, never loads.

        Raises
        ------
        CalibrationFormatError
            Not a calibration file, or malformed.
        UnsupportedVersionError
            A format version this code does not know.
        SerialMismatchError
            ``expected_serial`` is given and the file is for another skin.
        OSError
            The file cannot be read.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"), parse_constant=_no_constant, parse_float=_finite_float)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationFormatError(f"{path}: not JSON ({exc})") from exc
        except ValueError as exc:  # NaN, Infinity or 1e999: Python's json reads them, the file's writer never writes them
            raise CalibrationFormatError(f"{path}: {exc}") from exc
        return cls.from_dict(data, expected_serial=expected_serial, source=str(path))


def nominal_calibration(serial_number: str, T_ee_skin: np.ndarray | None = None, grid: GridSpec | None = None) -> SkinCalibration:
    """The calibration a skin has before any procedure: nominal grid, nominal mounting, flat surface, no force models."""
    grid = grid or GridSpec()
    T = np.array(DEFAULT_T_EE_SKIN if T_ee_skin is None else T_ee_skin, dtype=float)
    positions = transform_points(T, grid.module_positions())
    normals = np.tile(T[:3, 2], (grid.rows * grid.cols, 1))
    return SkinCalibration(
        serial_number=serial_number,
        grid=grid,
        T_ee_skin=T,
        module_positions_ee=positions,
        module_normals_ee=normals,
        records={"geometry": ProcedureRecord(utc_now(), "nominal", {})},
    )


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4 x 4 transform to ``(N, 3)`` points."""
    points = np.asarray(points, dtype=float)
    return points @ T[:3, :3].T + T[:3, 3]


# --------------------------------------------------------------------------------------------------------------
# JSON helpers


_NUMBER_LIST = re.compile(r"\[\s*((?:-?[0-9][0-9.eE+-]*|null)(?:,\s*(?:-?[0-9][0-9.eE+-]*|null))*)\s*\]")


def _compact_number_lists(text: str) -> str:
    """Put every innermost list of numbers on one line (a 36 x 3 array reads as 36 rows, not 108 lines)."""
    return _NUMBER_LIST.sub(lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)


def _check_shape(name: str, array: np.ndarray, shape: tuple[int, ...]) -> None:
    array = np.asarray(array)
    if array.shape != shape:
        raise CalibrationFormatError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise CalibrationFormatError(f"{name} has non-finite values")


def _no_constant(token: str) -> float:
    raise ValueError(f"{token} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is beyond the range of a float")
    return value


def _array(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=float)


