"""Camera calibration (hand-eye): where the cell's depth camera is in the arm's base frame.

A ball of known radius is put on the table at several places. At each, the camera sees it (the ball's
centre in the camera frame: a sphere of that radius fitted to the segmented points) and the skin touches
it (its centre in the base frame: the same sphere fitted to where the modules' pads met the ball
unloaded, :mod:`calibration.descent`). The rigid transform that best maps the camera's centres onto the
skin's (Kabsch) is the camera's pose ``T_base_camera``; the residuals say how well the two agree.

The skin finds the ball from the camera's sighting through the camera pose the cell already assumes
(its mounting, to a few centimetres): a guarded descent there, then the skin re-centred over the module
that felt it first.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from calibration.descent import Descent, DescentConfig, ForceReader, SkinDescent
from calibration.errors import InsufficientDataError
from calibration.geometry import held_impedance, rigid_fit
from drivers.arm.base import Arm, ArmState

DEFAULT_BALL_RADIUS_M = 0.04
MODULE_PITCH_M = 0.05 / 6  # the 6 x 6 modules over 5 cm


def fit_sphere(points: np.ndarray, radius: float, start: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` of the sphere of ``radius`` through ``points`` (least squares, Gauss-Newton from
    ``start``) and the rms of the radial residuals (m)."""
    points = np.asarray(points, dtype=np.float64)
    centre = np.asarray(start, dtype=np.float64).copy()
    for _ in range(iterations):
        offsets = points - centre
        distances = np.linalg.norm(offsets, axis=1)
        residual = distances - radius
        jacobian = -offsets / distances[:, None]
        step, *_ = np.linalg.lstsq(jacobian, -residual, rcond=None)
        centre += step
        if float(np.linalg.norm(step)) < 1e-9:
            break
    residual = np.linalg.norm(points - centre, axis=1) - radius
    return centre, float(np.sqrt(np.mean(residual**2)))


def ball_in_camera(points_camera: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """The ball's centre in the camera frame from its segmented points (the visible cap: the centre lies
    one radius behind the surface, away from the camera at the origin)."""
    points = np.asarray(points_camera, dtype=np.float64)
    if len(points) < 20:
        raise InsufficientDataError(f"the camera saw {len(points)} points of the ball; at least 20 are needed")
    near = points.mean(axis=0)
    start = near + radius * near / np.linalg.norm(near)
    return fit_sphere(points, radius, start)


@dataclass(frozen=True)
class CameraCalibrationConfig:
    """Parameters of the hand-eye procedure (metres, newtons)."""

    ball_radius_m: float = DEFAULT_BALL_RADIUS_M
    approach_m: float = 0.02  # skin this far above the ball's expected top before the guarded descent
    search_m: float = 0.06  # how far the guarded descent may go (the expected top is good to a few cm)
    max_module_force_n: float = 3.0  # stop stepping once a module carries this much
    max_total_force_n: float = 20.0
    min_modules: int = 3  # fitted modules (both descents) a ball centre needs
    descent: DescentConfig = field(default_factory=DescentConfig)


@dataclass(frozen=True, eq=False)
class BallSighting:
    """One ball placement: its centre seen by the camera (camera frame) and felt by the skin (base frame)."""

    camera_centre: np.ndarray  # (3,) m
    camera_rms_m: float
    skin_centre: np.ndarray  # (3,) m
    skin_points: np.ndarray  # (M, 3) m, where the modules met the ball
    skin_rms_m: float


@dataclass(frozen=True, eq=False)
class CameraCalibrationResult:
    T_base_camera: np.ndarray  # (4, 4)
    sightings: list[BallSighting]
    presses: int

    @property
    def residuals_m(self) -> np.ndarray:
        """Distance of each skin-felt centre from the camera's, mapped through the fitted pose (m)."""
        T = self.T_base_camera
        seen = np.stack([s.camera_centre for s in self.sightings]) @ T[:3, :3].T + T[:3, 3]
        return np.asarray(np.linalg.norm(seen - np.stack([s.skin_centre for s in self.sightings]), axis=1))


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (degrees) between two poses."""
    delta = np.linalg.inv(T_a) @ T_b
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(delta[:3, :3])) - 1.0) / 2.0))))
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), angle


class CameraCalibration:
    """The hand-eye procedure on a connected arm and skin and a camera source.

    Parameters
    ----------
    capture_points
        ``() -> (N, 3)`` the ball's points in the camera frame (one frame, table removed, segmented).
    T_base_camera_assumed
        Where the cell assumes the camera is (its mounting); only used to find the ball by touch.
    """

    def __init__(
        self,
        arm: Arm,
        read_forces: ForceReader,
        positions_ee: np.ndarray,
        capture_points: Callable[[], np.ndarray],
        T_base_camera_assumed: np.ndarray,
        config: CameraCalibrationConfig | None = None,
        settle: Callable[[float], ArmState] | None = None,
    ) -> None:
        self.arm = arm
        self.capture_points = capture_points
        self.T_assumed = np.asarray(T_base_camera_assumed, dtype=np.float64)
        self.config = config or CameraCalibrationConfig()
        self.descent = SkinDescent(arm, read_forces, positions_ee, self.config.descent, settle)

    def _stop(self, forces: np.ndarray) -> bool:
        c = self.config
        return float(forces.max()) >= c.max_module_force_n or float(forces.sum()) >= c.max_total_force_n

    def touch_ball(self, expected_centre: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The ball's centre in the base frame by touch, starting from an expected centre (m)."""
        c, d = self.config, self.config.descent
        R = c.ball_radius_m
        xy = np.asarray(expected_centre[:2], dtype=np.float64)
        top = float(expected_centre[2]) + R
        height, state = self.descent.find(xy, top + c.approach_m, c.search_m, "the ball")
        # Re-centre the skin over the module that felt the ball: its top then lies within half a pitch of
        # the skin's centre, between the four central modules.
        _, forces = self.descent.read(xy, height)
        first = int(np.argmax(forces))
        xy = self.descent.module_points(state.T_base_ee)[first, :2]
        descents: list[Descent] = [self.descent.step_down(xy, height + d.back_off_m, self._stop)]
        # And once more with the top under a module, so that the crossings ring the top on both grids.
        shifted = xy + 0.5 * MODULE_PITCH_M
        descents.append(self.descent.step_down(shifted, height + d.back_off_m, self._stop))
        points = np.vstack([descent.surface_points(d.fit_force_n)[0] for descent in descents])
        if len(points) < c.min_modules:
            raise InsufficientDataError(
                f"the ball near ({xy[0]:.3f}, {xy[1]:.3f}) m: {len(points)} modules met it, at least {c.min_modules} needed"
            )
        start = np.array([*points[np.argmax(points[:, 2]), :2], points[:, 2].max() - R])
        centre, rms = fit_sphere(points, R, start)
        return centre, points, rms

    def run(self, place: Callable[[int], None], n_positions: int) -> CameraCalibrationResult:
        """``place(k)`` puts the ball at its k-th place (a person, or the simulator); three or more places."""
        if n_positions < 3:
            raise InsufficientDataError(f"a camera pose needs the ball at 3 or more places, got {n_positions}")
        sightings = []
        with held_impedance(self.arm, self.config.descent.stiffness):
            for k in range(n_positions):
                place(k)
                camera_centre, camera_rms = ball_in_camera(self.capture_points(), self.config.ball_radius_m)
                expected = self.T_assumed[:3, :3] @ camera_centre + self.T_assumed[:3, 3]
                skin_centre, points, skin_rms = self.touch_ball(expected)
                sightings.append(BallSighting(camera_centre, camera_rms, skin_centre, points, skin_rms))
        centres = np.stack([s.skin_centre for s in sightings])
        if np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)[1] < 0.01:
            raise InsufficientDataError("the ball's places are (nearly) on one line: spread them over an area")
        T = rigid_fit(np.stack([s.camera_centre for s in sightings]), centres)
        return CameraCalibrationResult(T, sightings, self.descent.readings)


def default_ball_places(centre: tuple[float, float] = (0.55, 0.0)) -> Sequence[tuple[float, float]]:
    """Six places for the ball (base x, y in m) over the exploration area, seen by a camera in front of it."""
    cx, cy = centre
    return [(cx - 0.08, cy - 0.07), (cx + 0.08, cy - 0.07), (cx + 0.08, cy + 0.07), (cx - 0.08, cy + 0.07),
            (cx, cy), (cx - 0.02, cy + 0.10)]
