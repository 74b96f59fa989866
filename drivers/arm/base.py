"""The arm's device protocol, the base class of its backends and the types they share.

The arm carries the skin on its end effector and runs a Cartesian impedance
controller: compliant along base z for exploration, stiff elsewhere. Every backend
(:class:`~drivers.arm.fri.client.FriArm`, the simulated arms, a session's recording and
replaying arms) derives from :class:`ArmBase`, which holds the lifecycle.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, TypeVar, runtime_checkable

import numpy as np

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


@runtime_checkable
class Arm(Protocol):
    """A robot arm under Cartesian impedance control; all backends implement all of it."""

    limits: SafetyLimits

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> Arm: ...

    def __exit__(self, *exc: object) -> None: ...

    def state(self) -> ArmState: ...

    def set_impedance(self, params: ImpedanceParams) -> None: ...

    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        """Move the setpoint to a pose (m/s); returns the measured state once settled."""
        ...

    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        """Move the setpoint along ``direction`` (base frame) at ``speed`` m/s until ``stop`` holds."""
        ...

    def stop(self) -> None: ...

    def recover(self) -> None: ...


_A = TypeVar("_A", bound="ArmBase")


class ArmBase(abc.ABC):
    """Base of the arm backends: the context manager connects and closes; a backend implements the rest.

    ``connect`` is idempotent (a connected arm stays as it is) and ``close`` too (a closed arm stays closed).
    """

    limits: SafetyLimits

    def __enter__(self: _A) -> _A:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link (or start the arm) and make it ready for commands."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop commanding and close the link."""

    @abc.abstractmethod
    def state(self) -> ArmState: ...

    @abc.abstractmethod
    def set_impedance(self, params: ImpedanceParams) -> None: ...

    @abc.abstractmethod
    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState: ...

    @abc.abstractmethod
    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult: ...

    @abc.abstractmethod
    def stop(self) -> None: ...

    @abc.abstractmethod
    def recover(self) -> None: ...
