"""The arm's interface, the base class of its backends and the types they share.

The arm carries the skin on its end effector and runs a Cartesian impedance
controller: compliant along base z for exploration, stiff elsewhere. Every backend
(:class:`~drivers.arm.fri.client.FriArm`, the simulated arms, a session's recording and
replaying arms) derives from :class:`ArmBase` (its lifecycle is :class:`~drivers.device.Device`'s).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from drivers.device import Device

# End-effector orientation for exploration: flange z axis along base -z (rotation of pi about base x).
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


def pose(position: tuple[float, float, float] | np.ndarray, rotation: np.ndarray = TOOL_DOWN) -> np.ndarray:
    """A 4x4 pose from a position (m) and a 3x3 rotation (default: tool down)."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class ArmState:
    """What the arm measured (not what was commanded), at one control cycle."""

    time_s: float  # arm clock
    T_base_ee: np.ndarray  # (4, 4) measured end-effector pose, metres
    wrench: np.ndarray  # (6,) measured external wrench at the TCP in the base frame: Fx Fy Fz (N), Tx Ty Tz (N m)
    T_base_ee_commanded: np.ndarray  # (4, 4) current impedance setpoint
    host_time_ns: int = 0  # time.monotonic_ns() on the host when the state was received
    fault: str | None = None


@dataclass(frozen=True)
class ImpedanceParams:
    """Cartesian impedance: stiffness (N/m x3, N m/rad x3) and damping ratios (dimensionless, x6)."""

    stiffness: tuple[float, float, float, float, float, float] = (2000.0, 2000.0, 300.0, 200.0, 200.0, 200.0)
    damping: tuple[float, float, float, float, float, float] = (0.7, 0.7, 0.7, 0.7, 0.7, 0.7)


@dataclass(frozen=True)
class SafetyLimits:
    """Checked before any command leaves the process."""

    workspace_min: tuple[float, float, float] = (0.2, -0.5, 0.0)  # metres, base frame
    workspace_max: tuple[float, float, float] = (0.9, 0.5, 0.6)
    max_speed: float = 0.25  # m/s, TCP translation
    max_force: float = 40.0  # N, norm of the measured external force


SkinMeasure = Callable[[], np.ndarray]  # returns (36, 3) module forces in newtons


@dataclass(frozen=True)
class StopCondition:
    """Declarative reaction of a press: the first condition that holds ends it.

    ``None`` disables a condition. Force thresholds in newtons, depth in metres
    below the pose where the press started, timeout in seconds.
    """

    force_above: float | None = None  # norm of the measured external force
    module_force_above: float | None = None  # any module's force norm (needs a skin measure)
    skin_force_above: float | None = None  # norm of the sum of module forces (needs a skin measure)
    depth: float | None = 0.05
    timeout: float = 10.0


PressReason = Literal["force", "module_force", "skin_force", "depth", "timeout", "force_limit"]


@dataclass(frozen=True)
class PressResult:
    reason: PressReason  # which condition ended the press
    depth: float  # metres travelled along the press direction
    max_force: float  # largest measured external force norm during the press, N
    duration: float  # seconds (arm clock)
    state: ArmState  # measured state when the press ended
    trace: dict[str, np.ndarray] = field(default_factory=dict)  # optional per-cycle records


class ArmBase(Device):
    """A robot arm under Cartesian impedance control, and the base of its backends.

    :class:`~drivers.device.Device` holds the lifecycle (``connect``, ``close``, the context
    manager); a backend implements the motion steps below.
    """

    limits: SafetyLimits

    @abc.abstractmethod
    def state(self) -> ArmState: ...

    @abc.abstractmethod
    def set_impedance(self, params: ImpedanceParams) -> None: ...

    @abc.abstractmethod
    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        """Move the setpoint to a pose (m/s); returns the measured state once settled."""

    @abc.abstractmethod
    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        """Move the setpoint along ``direction`` (base frame) at ``speed`` m/s until ``stop`` holds."""

    @abc.abstractmethod
    def stop(self) -> None: ...

    @abc.abstractmethod
    def recover(self) -> None: ...


#: The arm interface the exploration and the calibrations type against: every backend is an :class:`ArmBase`.
Arm = ArmBase
