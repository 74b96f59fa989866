"""Table calibration: touch the bare table at three or more places and fit its plane.

At each touch point the skin is stepped onto the table (:mod:`calibration.descent`): each module's pad
meets the table unloaded at the zero crossing of its Hertzian force-versus-height line, so the surface
point does not carry the pad's compression. The module points of every touch are fitted by one plane;
the residuals say how flat the table and how consistent the touches were.

Only what a real cell reports is read: the arm's measured poses and the skin's module forces.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from calibration.cell import TablePlane, fit_table_plane
from calibration.descent import DescentConfig, ForceReader, SkinDescent
from calibration.errors import InsufficientDataError, SerialMismatchError
from calibration.geometry import held_impedance
from calibration.model import SkinCalibration
from calibration.sampling import SkinForceReader
from calibration.skin_forces import CalibratedSkin
from drivers.arm.base import Arm, ArmState
from drivers.skin.base import DEFAULT_T_EE_SKIN, Skin, nominal_module_positions


@dataclass(frozen=True)
class TableCalibrationConfig:
    """Parameters of the table touch (metres, newtons)."""

    start_height_m: float = 0.02  # skin plane above the expected table top where each touch starts
    # Stop stepping down at this summed normal force (the arm's safety limit is 40 N) or once most modules
    # are past the fit's range.
    max_total_force_n: float = 30.0
    min_modules: int = 12  # fitted modules a touch needs to count
    # A module point this far off the plane of all touches: that touch met something else (an object, a
    # cable) or the table is not flat there. The module points of a flat table scatter by ~5 um. Metres.
    max_residual_m: float = 0.3e-3
    # The same with the skin on its nominal geometry (no geometric calibration): a hand-assembled skin's modules
    # lie up to 0.2 mm off its plane and its mounting is tilted up to 0.5 degrees (+-0.18 mm over the skin), the
    # same at every touch but unknown to the fit. Metres.
    max_residual_nominal_m: float = 0.8e-3
    descent: DescentConfig = field(default_factory=DescentConfig)


@dataclass(frozen=True, eq=False)
class TableTouch:
    """One touch: where, the surface points of its fitted modules (base frame, m), the steps it took."""

    xy: tuple[float, float]
    points: np.ndarray  # (M, 3)
    steps: int


@dataclass(frozen=True, eq=False)
class TableCalibrationResult:
    plane: TablePlane
    touches: list[TableTouch]
    presses: int  # steps read, all touches


def default_touch_points(centre: tuple[float, float] = (0.55, 0.0), half_size: tuple[float, float] = (0.10, 0.14)) -> list[
    tuple[float, float]
]:
    """Four touch points at the corners of a rectangle around ``centre`` (m): the skin stays off an object
    standing in the middle of the exploration area (the simulated default places objects within 5 cm of it)."""
    cx, cy = centre
    hx, hy = half_size
    return [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]


class TableCalibration:
    """Touch the table at ``points`` (base x, y in m) with the skin's module positions ``positions_ee``."""

    def __init__(
        self,
        arm: Arm,
        read_forces: ForceReader,
        positions_ee: np.ndarray,
        expected_height_m: float = 0.0,
        config: TableCalibrationConfig | None = None,
        settle: Callable[[float], ArmState] | None = None,
        measured_geometry: bool = True,
    ) -> None:
        self.arm = arm
        self.config = config or TableCalibrationConfig()
        self.measured_geometry = measured_geometry  # module positions from a geometric calibration, not nominal
        self.expected_height_m = float(expected_height_m)
        self.descent = SkinDescent(arm, read_forces, positions_ee, self.config.descent, settle)

    @property
    def presses(self) -> int:
        return self.descent.readings

    def touch(self, xy: tuple[float, float]) -> TableTouch:
        c, d = self.config, self.config.descent
        height, _ = self.descent.find(xy, self.expected_height_m + c.start_height_m, 2.0 * c.start_height_m, "touch")

        def enough(forces: np.ndarray) -> bool:
            return float(np.median(forces)) > d.fit_force_n[1] or float(forces.sum()) >= c.max_total_force_n

        descent = self.descent.step_down(xy, height + d.back_off_m, enough)
        surface, fitted = descent.surface_points(d.fit_force_n)
        if int(fitted.sum()) < c.min_modules:
            raise InsufficientDataError(
                f"touch at ({xy[0]:.3f}, {xy[1]:.3f}) m: {int(fitted.sum())} modules fitted, at least {c.min_modules} "
                "needed (an object under the skin, or the table not flat there)"
            )
        return TableTouch((float(xy[0]), float(xy[1])), surface, descent.steps)

    def run(self, points: Sequence[tuple[float, float]]) -> TableCalibrationResult:
        if len(points) < 3:
            raise InsufficientDataError(f"a table plane needs at least 3 touch points, got {len(points)}")
        xy = np.asarray(points, dtype=np.float64)
        if np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)[-1] < 1e-3:  # spread across the line < ~1 mm
            raise InsufficientDataError("the touch points are collinear: a plane needs three points that span an area")
        with held_impedance(self.arm, self.config.descent.stiffness):
            touches = [self.touch((float(x), float(y))) for x, y in points]
        plane = fit_table_plane(np.vstack([t.points for t in touches]), len(touches))
        worst = [float(np.max(np.abs(t.points @ plane.normal + plane.offset))) for t in touches]
        limit = self.config.max_residual_m if self.measured_geometry else self.config.max_residual_nominal_m
        if max(worst) > limit:
            bad = touches[int(np.argmax(worst))]
            raise InsufficientDataError(
                f"touch at ({bad.xy[0]:.3f}, {bad.xy[1]:.3f}) m lies {max(worst) * 1e3:.2f} mm off the plane of all "
                f"touches (limit {limit * 1e3:.1f} mm{'' if self.measured_geometry else ', the skin on its nominal geometry'}): "
                "something under the skin there, or "
                "the table is not flat; clear it or touch elsewhere (--at)"
            )
        return TableCalibrationResult(plane, touches, self.presses)


def calibrate_table(
    arm: Arm,
    skin: Skin,
    calibration: SkinCalibration | None,
    points: Sequence[tuple[float, float]],
    expected_height_m: float = 0.0,
    config: TableCalibrationConfig | None = None,
    frames_per_reading: int = 8,
) -> TableCalibrationResult:
    """Touch the table at ``points`` with a connected arm and skin; returns the fitted plane.

    ``calibration`` gives the module positions and, for a skin that streams counts only, the force models;
    without one the skin must stream forces itself and the nominal module grid is used.

    Raises
    ------
    SerialMismatchError
        ``calibration`` is for another skin than the connected one.
    InsufficientDataError
        Fewer than three touch points, or a touch that found no table or too few modules on it.
    """

    serial = skin.identify().serial_number
    if calibration is not None:
        if calibration.serial_number != serial:
            raise SerialMismatchError(f"calibration is for skin {calibration.serial_number!r}, the connected skin is {serial!r}")
        skin = CalibratedSkin(skin, calibration)  # its force models convert counts, when it has them
        positions = np.asarray(calibration.module_positions_ee, dtype=np.float64)
        geometry = calibration.records.get("geometry")
        measured = geometry is not None and geometry.procedure != "nominal"
    else:
        measured = False
        positions = nominal_module_positions() @ DEFAULT_T_EE_SKIN[:3, :3].T + DEFAULT_T_EE_SKIN[:3, 3]
    settle = getattr(arm, "settle", None)  # a simulated arm advances its clock only while commanded
    reader = SkinForceReader(skin, n_frames=frames_per_reading)
    return TableCalibration(
        arm, reader, positions, expected_height_m, config, settle if callable(settle) else None, measured
    ).run(points)
