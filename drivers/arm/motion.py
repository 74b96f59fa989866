"""Backend-independent pieces of arm motion: safety checks, setpoint profiles, press monitoring.

Every arm backend runs the same checks before a command leaves the process and
the same press logic, so a press behaves alike on the simulated arm and the KUKA.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.arm.base import ImpedanceParams, PressReason, SafetyLimits, SkinMeasure, StopCondition
from drivers.errors import ConfigError, SafetyLimitExceeded

# The LWR-IV Cartesian impedance controller accepts these ranges (KUKA FRI documentation).
MAX_TRANSLATIONAL_STIFFNESS = 5000.0  # N/m
MAX_ROTATIONAL_STIFFNESS = 300.0  # N m/rad
DAMPING_RANGE = (0.1, 1.0)


def validate_impedance(params: ImpedanceParams) -> None:
    """Raise :class:`ConfigError` unless the gains are ones the controller accepts."""
    if len(params.stiffness) != 6 or len(params.damping) != 6:
        raise ConfigError("impedance needs six stiffness and six damping values")
    for i, k in enumerate(params.stiffness):
        limit = MAX_TRANSLATIONAL_STIFFNESS if i < 3 else MAX_ROTATIONAL_STIFFNESS
        if not (0.0 < k <= limit):
            raise ConfigError(f"stiffness[{i}] = {k} outside (0, {limit}]")
    for i, d in enumerate(params.damping):
        if not (DAMPING_RANGE[0] <= d <= DAMPING_RANGE[1]):
            raise ConfigError(f"damping[{i}] = {d} outside [{DAMPING_RANGE[0]}, {DAMPING_RANGE[1]}]")


def check_pose(T_base_ee: np.ndarray, limits: SafetyLimits) -> np.ndarray:
    """Validate a commanded pose (shape, rotation, workspace box); returns it as float64."""
    T = np.asarray(T_base_ee, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(f"a pose must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ConfigError("pose rotation is not orthonormal")
    position = T[:3, 3]
    low, high = np.asarray(limits.workspace_min), np.asarray(limits.workspace_max)
    if np.any(position < low) or np.any(position > high):
        raise SafetyLimitExceeded(
            f"target position {np.round(position, 4).tolist()} m outside the workspace box "
            f"{list(limits.workspace_min)}..{list(limits.workspace_max)}"
        )
    return T


def check_speed(speed: float, limits: SafetyLimits) -> float:
    if not math.isfinite(speed) or speed <= 0:
        raise ConfigError(f"speed must be positive, got {speed}")
    if speed > limits.max_speed:
        raise SafetyLimitExceeded(f"speed {speed} m/s above the limit {limits.max_speed} m/s")
    return float(speed)


def check_press(
    stop: StopCondition,
    speed: float,
    direction: tuple[float, float, float],
    limits: SafetyLimits,
    start_position: np.ndarray,
    skin: SkinMeasure | None,
    skin_available: bool,
) -> tuple[np.ndarray, float]:
    """Validate a press; returns the unit direction and the travel allowed (depth or distance to the workspace box)."""
    check_speed(speed, limits)
    d = np.asarray(direction, dtype=np.float64)
    norm = float(np.linalg.norm(d))
    if d.shape != (3,) or not math.isfinite(norm) or norm < 1e-9:
        raise ConfigError(f"press direction must be a non-zero 3-vector, got {direction}")
    d = d / norm
    if stop.force_above is not None and stop.force_above > limits.max_force:
        raise SafetyLimitExceeded(f"stop force {stop.force_above} N above the force limit {limits.max_force} N")
    if (stop.module_force_above is not None or stop.skin_force_above is not None) and skin is None and not skin_available:
        raise ConfigError("skin stop conditions need a skin measure")
    if stop.timeout <= 0:
        raise ConfigError("press timeout must be positive")
    travel = _distance_to_box(start_position, d, limits)
    if stop.depth is not None:
        if stop.depth <= 0:
            raise ConfigError("press depth must be positive")
        if stop.depth > travel + 1e-12:
            raise SafetyLimitExceeded(f"a press of {stop.depth} m would leave the workspace box (room for {travel:.4f} m)")
        travel = stop.depth
    return d, travel


def _distance_to_box(position: np.ndarray, direction: np.ndarray, limits: SafetyLimits) -> float:
    low, high = np.asarray(limits.workspace_min), np.asarray(limits.workspace_max)
    travel = math.inf
    for axis in range(3):
        if direction[axis] > 1e-12:
            travel = min(travel, (high[axis] - position[axis]) / direction[axis])
        elif direction[axis] < -1e-12:
            travel = min(travel, (low[axis] - position[axis]) / direction[axis])
    return max(travel, 0.0)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, radians) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def rotation_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        return np.eye(3)
    # R = I + sin(theta) K + (1 - cos(theta)) K^2 with K the cross-product matrix of the unit axis, written
    # out in scalars: the simulated arm rebuilds its rotation at up to 1 kHz and small-array numpy is slower.
    x, y, z = x / theta, y / theta, z / theta
    s, c = math.sin(theta), 1.0 - math.cos(theta)
    return np.array(
        [
            [1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
            [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
            [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)],
        ]
    )


@dataclass
class TrapezoidProfile:
    """Straight-line setpoint from ``T_start`` to ``T_goal``: trapezoidal speed, rotation interpolated alongside.

    The rotation follows the same normalised progress as the translation; a move
    that is mostly a rotation is slowed to ``angular_speed`` (rad/s).
    """

    T_start: np.ndarray
    T_goal: np.ndarray
    speed: float
    acceleration: float = 0.5  # m/s^2
    angular_speed: float = 0.5  # rad/s

    def __post_init__(self) -> None:
        self._delta = self.T_goal[:3, 3] - self.T_start[:3, 3]
        self._distance = float(np.linalg.norm(self._delta))
        self._rotvec = rotation_log(self.T_start[:3, :3].T @ self.T_goal[:3, :3])
        angle = float(np.linalg.norm(self._rotvec))
        # Express the rotation as an equivalent length so one profile times both.
        self._length = max(self._distance, angle * self.speed / self.angular_speed)
        v, a = self.speed, self.acceleration
        if self._length <= 0.0:
            self.duration = 0.0
            self._t_ramp = 0.0
            self._v_peak = v
            return
        if self._length < v * v / a:  # triangle: never reaches full speed
            self._v_peak = math.sqrt(self._length * a)
            self._t_ramp = self._v_peak / a
            self.duration = 2 * self._t_ramp
        else:
            self._v_peak = v
            self._t_ramp = v / a
            self.duration = self._t_ramp * 2 + (self._length - v * v / a) / v

    def progress(self, t: float) -> float:
        if self._length <= 0.0 or t >= self.duration:
            return 1.0
        if t <= 0.0:
            return 0.0
        a, tr, vp = self.acceleration, self._t_ramp, self._v_peak
        if t < tr:
            s = 0.5 * a * t * t
        elif t < self.duration - tr:
            s = 0.5 * a * tr * tr + vp * (t - tr)
        else:
            rest = self.duration - t
            s = self._length - 0.5 * a * rest * rest
        return min(max(s / self._length, 0.0), 1.0)

    def position_at(self, t: float, out: np.ndarray) -> np.ndarray:
        """The setpoint's position (m) at ``t``, written into ``out`` (3,): what a move without rotation needs."""
        np.multiply(self._delta, self.progress(t), out=out)
        out += self.T_start[:3, 3]
        return out

    def positions_at(self, times: np.ndarray) -> np.ndarray:
        """:meth:`position_at` of many times at once, ``(k, 3)`` m (the same arithmetic, element by element)."""
        t = np.asarray(times, dtype=np.float64)
        if self._length <= 0.0:
            s = np.ones_like(t)
        else:
            a, tr, vp, length = self.acceleration, self._t_ramp, self._v_peak, self._length
            rest = self.duration - t
            distance = np.where(
                t < tr,
                0.5 * a * t * t,
                np.where(t < self.duration - tr, 0.5 * a * tr * tr + vp * (t - tr), length - 0.5 * a * rest * rest),
            )
            s = np.minimum(np.maximum(distance / length, 0.0), 1.0)
            s[t <= 0.0] = 0.0
            s[t >= self.duration] = 1.0  # progress() tests this first
        return s[:, None] * self._delta + self.T_start[:3, 3]

    def at(self, t: float) -> np.ndarray:
        s = self.progress(t)
        T = np.eye(4)
        T[:3, 3] = self.T_start[:3, 3] + s * self._delta
        T[:3, :3] = self.T_start[:3, :3] @ rotation_exp(s * self._rotvec)
        return T


class PressMonitor:
    """Evaluates a :class:`StopCondition` cycle by cycle; backends feed it measurements.

    Depth is the measured travel along the press direction from the measured pose
    at the start; forces are the measured external wrench (``force``, ``force_limit``)
    and the module forces (``module_force``, ``skin_force``).
    """

    def __init__(
        self, stop: StopCondition, start_position: np.ndarray, direction: np.ndarray, travel: float, limits: SafetyLimits
    ) -> None:
        self.stop = stop
        self.start_position = np.asarray(start_position, dtype=np.float64).copy()
        self.direction = np.asarray(direction, dtype=np.float64)
        self.travel = travel
        self.max_force = 0.0
        self.last_force = 0.0  # N, the force of the latest check_force()
        self.depth = 0.0
        self._force_limit = limits.max_force
        self._force_above = stop.force_above
        self._module_above_sq = None if stop.module_force_above is None else stop.module_force_above**2
        self._skin_above = stop.skin_force_above
        self.needs_skin = self._module_above_sq is not None or self._skin_above is not None
        self._ones: tuple[np.ndarray, np.ndarray] | None = None
        self._start_along = float(self.start_position @ self.direction)

    def check_force(self, wrench: np.ndarray) -> PressReason | None:
        force = math.sqrt(float(wrench[0]) ** 2 + float(wrench[1]) ** 2 + float(wrench[2]) ** 2)
        self.last_force = force
        if force > self.max_force:
            self.max_force = force
        if force > self._force_limit:
            return "force_limit"
        if self._force_above is not None and force > self._force_above:
            return "force"
        return None

    def check_force_many(self, forces: np.ndarray) -> tuple[int | None, PressReason | None]:
        """:meth:`check_force` over consecutive cycles of force magnitudes ``forces`` (N): (first cycle that ends
        the press, reason), or (None, None). ``max_force`` and ``last_force`` are left as after that cycle (or the last)."""
        over = forces > self._force_limit
        if self._force_above is not None:
            over |= forces > self._force_above
        ends = np.flatnonzero(over)
        first = int(ends[0]) if len(ends) else None
        self.note_forces(forces if first is None else forces[: first + 1])
        if first is None:
            return None, None
        return first, "force_limit" if forces[first] > self._force_limit else "force"

    def note_forces(self, forces: np.ndarray) -> None:
        """Account for the force magnitudes of consecutive cycles that did not end the press (max and last)."""
        if len(forces):
            self.max_force = max(self.max_force, float(forces.max()))
            self.last_force = float(forces[-1])

    def check_skin(self, module_forces: np.ndarray) -> PressReason | None:
        # Row sums as products with a vector of ones: for (36, 3) arrays at 1 kHz, several times
        # cheaper than sum(axis=...).
        if self._ones is None or len(self._ones[0]) != len(module_forces):
            self._ones = (np.ones(len(module_forces)), np.ones(module_forces.shape[1]))
        if self._module_above_sq is not None:
            squared = module_forces * module_forces
            # A module's squared norm is at most 3 x its largest squared component: below the threshold
            # (most cycles of a press) the row sums are not needed.
            if 3.0 * float(squared.max()) > self._module_above_sq:
                if float((squared @ self._ones[1]).max()) > self._module_above_sq:
                    return "module_force"
        if self._skin_above is not None:
            total = self._ones[0] @ module_forces
            if math.sqrt(float(total[0]) ** 2 + float(total[1]) ** 2 + float(total[2]) ** 2) > self._skin_above:
                return "skin_force"
        return None

    def unloaded_cannot_stop(self) -> bool:
        """True if a zero wrench and zero module forces pass :meth:`check_force` and :meth:`check_skin`."""
        return (
            self._force_limit >= 0.0
            and (self._force_above is None or self._force_above >= 0.0)
            and (self._skin_above is None or self._skin_above >= 0.0)
        )

    def check_motion_many(
        self, positions: np.ndarray, elapsed: np.ndarray, setpoint_done: np.ndarray, at_rest: np.ndarray
    ) -> tuple[np.ndarray, int | None, PressReason | None]:
        """:meth:`check_motion` over consecutive cycles without load: (depths, first cycle that ends the press, reason).

        ``depth`` is left at the depth of that cycle, or of the last one if none ends it.
        """
        d = self.direction
        depths = positions[:, 0] * d[0] + positions[:, 1] * d[1] + positions[:, 2] * d[2] - self._start_along
        deep = setpoint_done & at_rest
        if self.stop.depth is not None:
            deep |= depths >= self.stop.depth
        late = elapsed >= self.stop.timeout
        ends = np.flatnonzero(deep | late)
        if len(ends) == 0:
            self.depth = float(depths[-1])
            return depths, None, None
        first = int(ends[0])
        self.depth = float(depths[first])
        return depths, first, "depth" if deep[first] else "timeout"

    def check_motion(self, position: np.ndarray, elapsed: float, setpoint_done: bool, at_rest: bool) -> PressReason | None:
        """Depth and time conditions.

        ``depth`` also ends a press whose setpoint has run its whole travel (``depth``
        or the workspace boundary) while the arm came to rest short of it, held back
        by a contact: the compliant axis then carries stiffness x remaining travel.
        """
        self.depth = float(position @ self.direction) - self._start_along
        if self.stop.depth is not None and self.depth >= self.stop.depth:
            return "depth"
        if setpoint_done and at_rest:
            return "depth"
        if elapsed >= self.stop.timeout:
            return "timeout"
        return None
