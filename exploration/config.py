"""Session configuration: a ``session.toml`` file read with :mod:`tomllib` into frozen dataclasses.

Every field has a default, so an empty file (or no file) is a valid configuration
that explores a simulated object on the simulated devices. Unknown keys are
errors, never ignored. Example::

    seed = 3
    skin = "sim"                    # sim | serial:URL | can:INTERFACE:CHANNEL
    arm = "sim"                     # sim | fri:HOST:PORT
    calibration = "skin-cal.json"   # optional; nominal module grid and device forces if absent
    cell_calibration = "cell.json"  # optional; the table plane measured by `vtac calibrate table`

    [object]                        # simulated devices only
    name = "spanner"
    pose = [0.55, 0.02, 0.3]        # x (m), y (m), yaw (rad) on the table; random for the seed if absent

    [grid]
    bbox_min = [0.45, -0.05]        # metres, base frame; from the visual cloud or the world if absent
    bbox_max = [0.62, 0.06]
    top_z = 0.04                    # highest point of the object (m); approach is planned above it
    step = 0.01
    clearance = 0.02                # approach height above top_z (m)

    [press]
    beta = 0.8                      # contact threshold per module (N)
    extra_depth = 0.03              # further setpoint travel after the first contact (m)
    total_force = 30.0              # or until the skin's total force reaches this (N)
    force_limit = 38.0              # abort above this measured force (N)

    [table]
    height = 0.0                    # known table height (m); else cell_calibration's plane, else RANSAC

    [link]                          # how the skin's link is set up (README: hardware set-up)
    baudrate = 1000000              # serial skins, baud
    bitrate = 1000000               # CAN skins, bit/s (arbitration phase)
    data_bitrate = 2000000          # CAN FD data phase, bit/s: opens the bus as CAN FD
    can_context = "skin"            # section of python-can's config files (skin = "can" then suffices)
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

from exploration.errors import ConfigError


@dataclass(frozen=True)
class ObjectConfig:
    """The object placed on the simulated table (ignored on real devices)."""

    name: str | None = None  # built-in object name or a mesh file; random for the seed if None
    pose: tuple[float, float, float] | None = None  # x (m), y (m), yaw (rad); random for the seed if None


@dataclass(frozen=True)
class GridConfig:
    """Where the skin presses: a grid of skin-centre positions over the object's box.

    The box is the user's (``bbox_min``/``bbox_max``, base frame), or estimated from
    ``visual_cloud`` (a cloud of the object in the base frame), or, on the simulated
    devices, the simulated object's footprint.
    """

    bbox_min: tuple[float, float] | None = None  # metres, base frame
    bbox_max: tuple[float, float] | None = None
    top_z: float | None = None  # highest point of the object, metres; estimated with the box if None
    visual_cloud: str | None = None  # .pcd etc. of the object in the base frame
    margin: float = 0.0  # grow the box by this much on every side, metres
    step: float = 0.01  # grid step, metres (the paper's 1 cm)
    clearance: float = 0.02  # skin surface this far above top_z while travelling, metres
    order: str = "serpentine"  # serpentine (boustrophedon along x rows), raster, or active (coarse to fine)


@dataclass(frozen=True)
class PressConfig:
    """One press per vertex: first module contact >= beta, then a further depth or total force, capped by the limit.

    A module reads beta only once it carries that force itself: on a broad flat contact the press
    force is shared by up to 36 modules, so the default second phase presses on to a total skin
    force of ``total_force`` (36 x 0.8 N = 29 N puts a whole flat skin over beta), or
    ``extra_depth`` of setpoint travel past the first contact, whichever comes first.
    """

    beta: float = 0.8  # contact threshold on a module's force norm, newtons (the paper's 0.8 N)
    extra_depth: float | None = 0.03  # setpoint travel past the first contact, metres
    total_force: float | None = 30.0  # or: stop once the sum of module forces reaches this, newtons
    module_force_max: float | None = 4.0  # or once one module carries this much (a narrow contact), newtons
    force_limit: float = 38.0  # abort and retract above this measured force, newtons
    max_depth: float = 0.08  # give up looking for a contact this far below the approach height, metres
    descent_margin: float = 0.004  # fast guarded descent ends this far above the object's top, metres
    descent_speed: float = 0.05  # m/s, guarded descent from the approach height
    press_speed: float = 0.02  # m/s along -z once near the object
    travel_speed: float = 0.10  # m/s between vertices
    retract_lift: float = 0.02  # an abort retracts at least this far up from where the arm is, metres
    stiffness_z: float = 1000.0  # Cartesian stiffness along z while pressing, N/m (compliant)
    stiffness_xy: float = 2000.0  # N/m
    n_frames: int = 5  # skin frames averaged per contact measurement
    tare_frames: int = 10  # off-contact frames above every vertex when the calibration can tare (>= 10)
    frame_timeout: float = 2.0  # seconds without skin frames before the stream counts as lost
    press_timeout: float = 20.0  # seconds (arm clock) per press phase
    contact_source: str = "skin"  # what detects the first contact: skin (module force) or arm (measured wrench)


@dataclass(frozen=True)
class TableConfig:
    """The table plane filter: known height, else a RANSAC plane fitted to the tactile points."""

    height: float | None = None  # metres, base frame; else the cell calibration's plane, else RANSAC
    # The table plane ``n . p + d = 0`` as (nx, ny, nz, d), normal up, metres: what a cell calibration
    # measured (recorded here by the session, so a replay filters with the same plane).
    plane: tuple[float, float, float, float] | None = None
    # A module pressed on the table sits below its top by its pad's compression (0.38 mm at beta =
    # 0.8 N, 1.1 mm at 4 N), so with a known height only points this little above it count as table:
    # a 2.5 mm hair clip pressed 1.7 mm into its pads still lies above. Metres.
    height_tolerance: float = 0.0003
    tolerance: float = 0.0015  # points within this of a RANSAC plane are table, metres
    ransac_iterations: int = 200
    min_inliers: float = 0.05  # fraction of the points a RANSAC plane must hold to count as the table
    max_tilt_deg: float = 10.0  # a RANSAC plane tilted more than this from horizontal is not the table


@dataclass(frozen=True)
class SimConfig:
    """The simulated cell's physical variations (ignored on hardware)."""

    pad_stiffness_scale: float = 1.0  # multiplies the modules' pad (Hertz) stiffness: 0.5 a softer skin, 2 a firmer one
    skin_seed: int = 0  # which simulated skin the cell carries (serial number SK-5C0000xx, optics); the seed drives noise
    # The cell camera's true mounting off its nominal one (a direction fixed for the cell): a session plans
    # through the nominal pose unless a cell calibration measured the camera (`vtac calibrate camera`).
    camera_error_mm: float = 10.0
    camera_error_deg: float = 1.0
    # How far the simulated devices are from their nominal models (docs/simulated-cell.md): the amounts of a real
    # cell (drivers.sim.imperfections.Imperfections.default()); 0 makes each exact.
    module_offset_mm: float = 2.0  # true module centres off the nominal grid, in plane, up to (mm)
    module_height_mm: float = 0.2  # ... and off the skin plane, within +- (mm)
    mounting_mm: float = 1.0  # the skin's mounting on the flange: translated by (mm)
    mounting_deg: float = 0.5  # ... and tilted by (degrees)
    optics_error: float = 0.05  # the skin's on-board force conversion off its optics (relative, rms)
    pose_noise_mm: float = 0.015  # measured TCP position noise, std per axis (mm)
    pose_noise_deg: float = 0.002  # measured TCP orientation noise, std per axis (degrees)
    latency_ms: float = 1.0  # the measured state's age (ms; one FRI cycle)
    wrench_noise_n: float = 0.1  # measured force noise, std per axis (N)
    wrench_noise_nm: float = 0.01  # measured torque noise, std per axis (N m)
    # Where the simulated arm runs: "auto" (a child process when unpaced), "inprocess", "process", or "fri" (behind
    # the simulated KRC on loopback UDP, through the FRI driver, as a real arm is reached).
    arm_runner: str = "auto"


IMPERFECTIONS = (  # the [sim] fields that are drivers.sim.imperfections.Imperfections' (same names, same units)
    "module_offset_mm", "module_height_mm", "mounting_mm", "mounting_deg", "optics_error", "pose_noise_mm",
    "pose_noise_deg", "latency_ms", "wrench_noise_n", "wrench_noise_nm",
)


@dataclass(frozen=True)
class LinkConfig:
    """The skin link's set-up; None: the driver's default (1 Mbaud serial, 1 Mbit/s classic CAN) or python-can's config."""

    baudrate: int | None = None  # serial, baud
    bitrate: int | None = None  # CAN arbitration phase, bit/s
    data_bitrate: int | None = None  # CAN FD data phase, bit/s (the bus is opened with fd=True)
    can_context: str | None = None  # python-can configuration context: can.Bus(context=...)

    def skin_options(self) -> dict[str, Any]:
        """The :class:`~drivers.skin.config.SkinConfig` fields this set-up gives."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class SessionConfig:
    """Everything that defines an exploration session; recorded verbatim in the session file."""

    skin: str = "sim"  # sim | serial:URL | can:INTERFACE:CHANNEL
    arm: str = "sim"  # sim | fri:HOST:PORT
    calibration: str | None = None  # calibration file of the skin
    cell_calibration: str | None = None  # the cell's calibration file (table plane), `vtac calibrate table`
    seed: int = 0
    pacing: bool = False  # simulated arm at real-time pace
    home: tuple[float, float, float] | None = None  # where the end effector waits before and after, metres
    object: ObjectConfig = field(default_factory=ObjectConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    press: PressConfig = field(default_factory=PressConfig)
    table: TableConfig = field(default_factory=TableConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    link: LinkConfig = field(default_factory=LinkConfig)

    def __post_init__(self) -> None:
        press, grid, table = self.press, self.grid, self.table
        for where, value in _numbers(self):
            if not math.isfinite(value):  # inf passes every range check below, NaN fails them with a wrong message
                raise ConfigError(f"{where} must be a finite number, got {value!r}")
        checks = [
            (isinstance(self.seed, int) and self.seed >= 0, f"seed must be a non-negative integer, got {self.seed!r}"),
            (press.beta > 0, "press.beta must be > 0 N"),
            (press.force_limit > press.beta, "press.force_limit must exceed press.beta"),
            (press.extra_depth is None or press.extra_depth >= 0, "press.extra_depth must be >= 0 m"),
            (press.total_force is None or press.total_force < press.force_limit, "press.total_force must be below force_limit"),
            (press.module_force_max is None or press.module_force_max > press.beta, "press.module_force_max must exceed beta"),
            (press.n_frames >= 1, "press.n_frames must be >= 1"),
            (press.tare_frames >= 10, "press.tare_frames must be >= 10 (a tare needs ten frames)"),
            (min(press.press_speed, press.travel_speed, press.descent_speed) > 0, "speeds must be > 0 m/s"),
            (press.descent_margin >= 0, "press.descent_margin must be >= 0 m"),
            (press.max_depth > 0, "press.max_depth must be > 0 m"),
            (press.contact_source in ("skin", "arm"), "press.contact_source must be 'skin' or 'arm'"),
            (grid.step >= 0.001, "grid.step must be >= 1 mm"),
            (grid.clearance > 0, "grid.clearance must be > 0 m"),
            (grid.order in ("serpentine", "raster", "active"), "grid.order must be 'serpentine', 'raster' or 'active'"),
            ((grid.bbox_min is None) == (grid.bbox_max is None), "give both grid.bbox_min and grid.bbox_max, or neither"),
            (table.tolerance > 0, "table.tolerance must be > 0 m"),
            (table.height_tolerance >= 0, "table.height_tolerance must be >= 0 m"),
            (table.plane is None or _upward_plane(table.plane), "table.plane must be (nx, ny, nz, d) with an upward unit normal"),
            (0.1 <= self.sim.pad_stiffness_scale <= 10.0, "sim.pad_stiffness_scale must be in [0.1, 10]"),
            (0.0 <= self.sim.camera_error_mm <= 50.0, "sim.camera_error_mm must be in [0, 50] mm"),
            (0.0 <= self.sim.camera_error_deg <= 5.0, "sim.camera_error_deg must be in [0, 5] degrees"),
            (all(getattr(self.sim, name) >= 0 for name in IMPERFECTIONS), "sim imperfections must be >= 0"),
            (self.sim.arm_runner in ("auto", "inprocess", "process", "fri"),
             "sim.arm_runner must be 'auto', 'inprocess', 'process' or 'fri'"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dictionary (``None`` values included)."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> SessionConfig:
        """A copy with top-level fields or ``section__field`` keys changed (``press__beta=1.0``)."""
        top: dict[str, Any] = {}
        sections: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            if "__" in key:
                section, name = key.split("__", 1)
                sections.setdefault(section, {})[name] = value
            else:
                top[key] = value
        for section, values in sections.items():
            top[section] = dataclasses.replace(getattr(self, section), **values)
        return dataclasses.replace(self, **top)


def _upward_plane(plane: tuple[float, float, float, float]) -> bool:
    nx, ny, nz, _ = plane
    return abs(math.sqrt(nx * nx + ny * ny + nz * nz) - 1.0) < 1e-6 and nz > math.cos(math.radians(45.0))


def _numbers(config: Any, prefix: str = "") -> list[tuple[str, float]]:
    """Every float of a configuration (in tuples too), with its dotted name."""
    found: list[tuple[str, float]] = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        where = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            found += _numbers(value, f"{where}.")
        elif isinstance(value, float):
            found.append((where, value))
        elif isinstance(value, tuple):
            found += [(f"{where}[{i}]", v) for i, v in enumerate(value) if isinstance(v, float)]
    return found


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check a TOML value against a dataclass field annotation (numbers, strings, tuples, optionals)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], where)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise ConfigError(f"{where}: unsupported field type {annotation!r}")


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}")
    values: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        label = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ConfigError(f"{label}: expected a table")
            values[name] = _build(hint, value, label)  # type: ignore[arg-type]
        else:
            values[name] = _coerce(value, hint, label)
    return cls(**values)


def config_from_dict(data: dict[str, Any]) -> SessionConfig:
    """Build a :class:`SessionConfig` from a (TOML or recorded JSON) dictionary; ``None`` means default."""
    cleaned = _drop_none(data)
    result: SessionConfig = _build(SessionConfig, cleaned, "")
    return result


def _drop_none(data: dict[str, Any]) -> dict[str, Any]:
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in data.items() if v is not None}


def load_config(path: str | os.PathLike[str] | None) -> SessionConfig:
    """Read ``session.toml``; ``None`` gives the default configuration.

    Raises
    ------
    ConfigError
        If the file is not valid TOML or holds an unknown key or a value of the wrong type.
    """
    if path is None:
        return SessionConfig()
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a TOML text file (byte {exc.start} is not UTF-8)") from None
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
