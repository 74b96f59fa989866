"""Stepping the skin down onto a rigid surface and finding where each module's pad meets it unloaded.

The shared measurement of the cell calibrations (:mod:`calibration.table`, :mod:`calibration.camera`):
tool down over a point, a guarded descent until a module feels contact, back off, then set-point steps
against a stiff impedance, resting and reading the skin at every step. A module's pad meets the surface
unloaded where its force would vanish: the zero crossing of its Hertzian ``F^(2/3)``-versus-height line
(:func:`calibration.geometry.hertz_zero_crossings`), so the surface point does not carry the pad's
compression (0.4 mm at 0.8 N, 1.1 mm at 4 N).

Only what a real cell reports is read: the arm's measured poses and the skin's module forces.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calibration.errors import InsufficientDataError
from calibration.geometry import hertz_zero_crossings, normal_force
from drivers.arm.base import TOOL_DOWN, Arm, ArmState, ImpedanceParams, StopCondition, pose

ForceReader = Callable[[], np.ndarray]  # () -> (36, 3) module forces, N, skin frame
StopRule = Callable[[np.ndarray], bool]  # module normal forces (36,) N -> stop stepping down


@dataclass(frozen=True)
class DescentConfig:
    """How the skin is stepped onto a surface (metres, seconds, newtons)."""

    search_speed: float = 0.005  # m/s, the guarded descent that finds the surface
    detect_force_n: float = 0.05  # a module force above this: the surface is found
    back_off_m: float = 0.6e-3  # above the found contact before the steps
    # Set-point steps: against the stiff impedance (5 kN/m) the pads (~150 kN/m together) take only ~3 % of
    # a step, so 0.5 mm of set-point is ~15 um of compression and ~2.4 N more on the skin.
    step_m: float = 0.5e-3
    max_steps: int = 40
    fit_force_n: tuple[float, float] = (0.03, 1.5)  # module forces used in the Hertz fit
    settle_s: float = 0.15  # rest at each step before reading (impedance settling ~4 / (zeta omega))
    speed: float = 0.03  # m/s for the short moves
    transit_speed: float = 0.1  # m/s between touches
    stiffness: ImpedanceParams = field(
        default_factory=lambda: ImpedanceParams(stiffness=(5000.0, 5000.0, 5000.0, 300.0, 300.0, 300.0))
    )


@dataclass(frozen=True, eq=False)
class Descent:
    """One stepped descent: module points ``(36, K, 3)`` (base frame, m) and normal forces ``(36, K)`` (N)."""

    points: np.ndarray
    forces: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.forces.shape[1])

    def surface_points(self, fit_force_n: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Where each fitted module met the surface unloaded: ``(M, 3)`` points and the ``(36,)`` fitted mask.

        The point is the module's in-plane position at the last step, at its zero-crossing height.
        """
        crossings, residual = hertz_zero_crossings(self.points[:, :, 2], self.forces, fit_force_n)
        fitted = np.isfinite(residual)
        surface = self.points[fitted, -1, :].copy()
        surface[:, 2] = crossings[fitted]
        return surface, fitted


class SkinDescent:
    """Steps a skin of module positions ``positions_ee`` (end-effector frame, m) onto surfaces."""

    def __init__(
        self,
        arm: Arm,
        read_forces: ForceReader,
        positions_ee: np.ndarray,
        config: DescentConfig | None = None,
        settle: Callable[[float], ArmState] | None = None,
    ) -> None:
        self.arm = arm
        self.read_forces = read_forces
        self.positions_ee = np.asarray(positions_ee, dtype=np.float64)
        self.config = config or DescentConfig()
        self._settle_arm = settle
        self.readings = 0

    def pose(self, xy: tuple[float, float] | np.ndarray, skin_height: float) -> np.ndarray:
        """Tool down, the skin's centre over ``(x, y)``, the modules' surface at ``skin_height`` (base z, m)."""
        centre_ee = self.positions_ee.mean(axis=0)
        target = np.array([xy[0], xy[1], skin_height])
        return pose(target - TOOL_DOWN @ centre_ee, TOOL_DOWN)

    def module_points(self, T_base_ee: np.ndarray) -> np.ndarray:
        """The modules' points ``(36, 3)`` in the base frame at a measured pose."""
        return self.positions_ee @ T_base_ee[:3, :3].T + T_base_ee[:3, 3]

    def _settle(self) -> ArmState:
        if self._settle_arm is not None:  # a simulated arm advances its clock only while commanded
            return self._settle_arm(self.config.settle_s)
        time.sleep(self.config.settle_s)
        return self.arm.state()

    def read(self, xy: tuple[float, float] | np.ndarray, height: float) -> tuple[ArmState, np.ndarray]:
        """Move to the pose, rest, return the measured state and the module normal forces (36,) N."""
        self.arm.move_to(self.pose(xy, height), self.config.speed)
        state = self._settle()
        self.readings += 1
        return state, normal_force(self.read_forces())

    def find(
        self, xy: tuple[float, float] | np.ndarray, start_height: float, search_depth: float, what: str
    ) -> tuple[float, ArmState]:
        """Guarded descent from ``start_height`` until a module feels contact; returns the skin height there."""
        c = self.config
        self.arm.move_to(self.pose(xy, start_height), c.transit_speed)
        found = self.arm.press(
            StopCondition(module_force_above=c.detect_force_n, depth=search_depth, timeout=60.0),
            speed=c.search_speed,
            skin=self.read_forces,
        )
        if found.reason != "module_force":
            raise InsufficientDataError(
                f"{what} at ({xy[0]:.3f}, {xy[1]:.3f}) m: nothing felt within {search_depth * 1e3:.0f} mm below "
                f"z = {start_height:.4f} m (the press ended on {found.reason})"
            )
        return start_height - found.depth, found.state

    def step_down(self, xy: tuple[float, float] | np.ndarray, height: float, stop: StopRule) -> Descent:
        """Set-point steps from ``height`` down until ``stop`` holds (or ``max_steps``); retracts after."""
        c = self.config
        poses, readings = [], []
        for _ in range(c.max_steps):
            state, forces = self.read(xy, height)
            poses.append(state.T_base_ee)
            readings.append(forces)
            if stop(forces):
                break
            height -= c.step_m
        self.arm.move_to(self.pose(xy, height + c.max_steps * c.step_m), c.speed)
        T = np.stack(poses)  # (K, 4, 4)
        points = np.einsum("kab,mb->mka", T[:, :3, :3], self.positions_ee) + T[None, :, :3, 3]  # (36, K, 3)
        return Descent(points, np.stack(readings).T)
