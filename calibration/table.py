"""Table calibration: touch the bare table at three or more places and fit its plane.

At each touch point the arm comes down tool-down above the table, finds it by a guarded descent (the
first module force above ``detect_force_n``), backs off, then steps down, resting and reading the skin
at every step. A module's pad meets the table unloaded where its force would vanish: the zero crossing
of the Hertzian ``F^(2/3)``-versus-height line (:func:`calibration.geometry.hertz_zero_crossings`),
so the surface point does not carry the pad's compression (0.4 mm at 0.8 N, 1.1 mm at 4 N). The module's
surface points of every touch are fitted by one plane; the residuals say how flat the table and how
consistent the touches were.

Only what a real cell reports is read: the arm's measured poses and the skin's module forces.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from calibration.cell import TablePlane, fit_table_plane
from calibration.errors import InsufficientDataError, SerialMismatchError
from calibration.geometry import hertz_zero_crossings, normal_force
from calibration.model import SkinCalibration
from drivers.arm.base import TOOL_DOWN, Arm, ArmState, ImpedanceParams, StopCondition, pose
from drivers.skin.base import DEFAULT_T_EE_SKIN, ForceCalibration, Skin, nominal_module_positions

ForceReader = Callable[[], np.ndarray]  # () -> (36, 3) module forces, N, skin frame


@dataclass(frozen=True)
class TableCalibrationConfig:
    """Parameters of the table touch (metres, seconds, newtons)."""

    start_height_m: float = 0.02  # skin plane above the expected table top where each touch starts
    search_speed: float = 0.005  # m/s, the guarded descent that finds the table
    detect_force_n: float = 0.05  # a module force above this: the table is found
    back_off_m: float = 0.6e-3  # above the coarse contact before the fine steps
    # Set-point steps: against the stiff impedance (5 kN/m) the pads (~150 kN/m together) take only ~3 % of
    # a step, so 0.5 mm of set-point is ~15 um of compression and ~2.4 N more on the skin.
    fine_step_m: float = 0.5e-3
    # Stop stepping down at this summed normal force (the arm's safety limit is 40 N) or once most modules
    # are past the fit's range.
    max_total_force_n: float = 30.0
    max_fine_steps: int = 40
    fit_force_n: tuple[float, float] = (0.03, 1.5)  # module forces used in the Hertz fit
    min_modules: int = 12  # fitted modules a touch needs to count
    # A module point this far off the plane of all touches: that touch met something else (an object, a
    # cable) or the table is not flat there. The module points of a flat table scatter by ~5 um. Metres.
    max_residual_m: float = 0.3e-3
    settle_s: float = 0.15  # rest at each step before reading (impedance settling ~4 / (zeta omega))
    speed: float = 0.03  # m/s for the short moves
    transit_speed: float = 0.1  # m/s between touches
    stiffness: ImpedanceParams = field(
        default_factory=lambda: ImpedanceParams(stiffness=(5000.0, 5000.0, 5000.0, 300.0, 300.0, 300.0))
    )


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
    ) -> None:
        self.arm = arm
        self.read_forces = read_forces
        self.positions_ee = np.asarray(positions_ee, dtype=np.float64)
        self.expected_height_m = float(expected_height_m)
        self.config = config or TableCalibrationConfig()
        self._settle_arm = settle
        self.presses = 0

    def _settle(self) -> ArmState:
        if self._settle_arm is not None:  # a simulated arm advances its clock only while commanded
            return self._settle_arm(self.config.settle_s)
        time.sleep(self.config.settle_s)
        return self.arm.state()

    def _pose(self, xy: tuple[float, float], skin_height: float) -> np.ndarray:
        # The skin's centre over (x, y), its plane ``skin_height`` above the base origin's z.
        centre_ee = self.positions_ee.mean(axis=0)
        target = np.array([xy[0], xy[1], skin_height])
        return pose(target - TOOL_DOWN @ centre_ee, TOOL_DOWN)

    def _read(self, xy: tuple[float, float], height: float) -> tuple[ArmState, np.ndarray]:
        self.arm.move_to(self._pose(xy, height), self.config.speed)
        state = self._settle()
        self.presses += 1
        return state, normal_force(self.read_forces())

    def touch(self, xy: tuple[float, float]) -> TableTouch:
        c = self.config
        top = self.expected_height_m + c.start_height_m
        self.arm.move_to(self._pose(xy, top), c.transit_speed)
        # Coarse: a guarded descent until a module feels the table.
        found = self.arm.press(
            StopCondition(module_force_above=c.detect_force_n, depth=2.0 * c.start_height_m, timeout=60.0),
            speed=c.search_speed,
            skin=self.read_forces,
        )
        if found.reason != "module_force":
            raise InsufficientDataError(
                f"touch at ({xy[0]:.3f}, {xy[1]:.3f}) m: no table within {c.start_height_m * 1e3:.0f} mm of "
                f"z = {self.expected_height_m:.4f} m (the press ended on {found.reason})"
            )
        height = top - found.depth
        height += c.back_off_m
        poses, readings = [], []
        for _ in range(c.max_fine_steps):
            state, forces = self._read(xy, height)
            poses.append(state.T_base_ee)
            readings.append(forces)
            if float(np.median(forces)) > c.fit_force_n[1] or float(forces.sum()) >= c.max_total_force_n:
                break
            height -= c.fine_step_m
        self.arm.move_to(self._pose(xy, top), c.speed)
        T = np.stack(poses)  # (K, 4, 4)
        points = np.einsum("kab,mb->mka", T[:, :3, :3], self.positions_ee) + T[None, :, :3, 3]  # (36, K, 3)
        crossings, residual = hertz_zero_crossings(points[:, :, 2], np.stack(readings).T, c.fit_force_n)
        fitted = np.isfinite(residual)
        if int(fitted.sum()) < c.min_modules:
            raise InsufficientDataError(
                f"touch at ({xy[0]:.3f}, {xy[1]:.3f}) m: {int(fitted.sum())} modules fitted, at least {c.min_modules} "
                "needed (an object under the skin, or the table not flat there)"
            )
        # Where the module met the table: its in-plane position at the last step, at the crossing height.
        surface = points[fitted, -1, :].copy()
        surface[:, 2] = crossings[fitted]
        return TableTouch((float(xy[0]), float(xy[1])), surface, len(poses))

    def run(self, points: Sequence[tuple[float, float]]) -> TableCalibrationResult:
        if len(points) < 3:
            raise InsufficientDataError(f"a table plane needs at least 3 touch points, got {len(points)}")
        xy = np.asarray(points, dtype=np.float64)
        if np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)[-1] < 1e-3:  # spread across the line < ~1 mm
            raise InsufficientDataError("the touch points are collinear: a plane needs three points that span an area")
        previous = getattr(self.arm, "impedance", None)
        self.arm.set_impedance(self.config.stiffness)
        try:
            touches = [self.touch((float(x), float(y))) for x, y in points]
        finally:
            if isinstance(previous, ImpedanceParams):
                self.arm.set_impedance(previous)
        plane = fit_table_plane(np.vstack([t.points for t in touches]), len(touches))
        worst = [float(np.max(np.abs(t.points @ plane.normal + plane.offset))) for t in touches]
        if max(worst) > self.config.max_residual_m:
            bad = touches[int(np.argmax(worst))]
            raise InsufficientDataError(
                f"touch at ({bad.xy[0]:.3f}, {bad.xy[1]:.3f}) m lies {max(worst) * 1e3:.2f} mm off the plane of all "
                f"touches (limit {self.config.max_residual_m * 1e3:.1f} mm): something under the skin there, or "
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
    from calibration.sampling import SkinForceReader

    serial = skin.identify().serial_number
    if calibration is not None:
        if calibration.serial_number != serial:
            raise SerialMismatchError(f"calibration is for skin {calibration.serial_number!r}, the connected skin is {serial!r}")
        if calibration.has_force:
            skin.set_calibration(cast("ForceCalibration", calibration))
        positions = np.asarray(calibration.module_positions_ee, dtype=np.float64)
    else:
        positions = nominal_module_positions() @ DEFAULT_T_EE_SKIN[:3, :3].T + DEFAULT_T_EE_SKIN[:3, 3]
    settle = getattr(arm, "settle", None)  # a simulated arm advances its clock only while commanded
    reader = SkinForceReader(skin, n_frames=frames_per_reading)
    return TableCalibration(arm, reader, positions, expected_height_m, config, settle if callable(settle) else None).run(points)
