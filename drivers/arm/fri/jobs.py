"""The motions the FRI thread advances one setpoint per cycle, and the guard every setpoint passes.

A caller's thread submits a job (a move, a press, the retreat after the force limit) to
:class:`~drivers.arm.fri.client.FriArm`'s thread and waits on it; the thread advances it at
every measurement and delivers its outcome once. :class:`CommandGuard` bounds every setpoint
(inside the workspace box, translation and rotation steps per cycle).
"""

from __future__ import annotations

import threading

import numpy as np

from drivers.arm.base import ArmState, PressResult, SafetyLimits, SkinMeasure
from drivers.arm.motion import PressMonitor, TrapezoidProfile, check_pose, rotation_exp, rotation_log

BACKOFF_DISTANCE = 0.005  # m
MAX_SETTLE_TIME = 2.0  # s
SETTLE_TOLERANCE = 0.0002  # m


class CommandGuard:
    """Per-cycle limits on the commanded setpoint (see the module docstring)."""

    def __init__(self, limits: SafetyLimits, max_step: float, max_rotation_step: float) -> None:
        self.limits = limits
        self.max_step = max_step
        self.max_rotation_step = max_rotation_step

    def apply(self, previous: np.ndarray, desired: np.ndarray, cycle_s: float) -> tuple[np.ndarray, bool]:
        """Guarded setpoint and whether it had to be clamped; raises SafetyLimitExceeded outside the workspace."""
        check_pose(desired, self.limits)
        out = desired.copy()
        clamped = False
        step = desired[:3, 3] - previous[:3, 3]
        length = float(np.linalg.norm(step))
        max_step = min(self.max_step, self.limits.max_speed * cycle_s * 1.05)
        if length > max_step:
            out[:3, 3] = previous[:3, 3] + step * (max_step / length)
            clamped = True
        rotvec = rotation_log(previous[:3, :3].T @ desired[:3, :3])
        angle = float(np.linalg.norm(rotvec))
        if angle > self.max_rotation_step:
            out[:3, :3] = previous[:3, :3] @ rotation_exp(rotvec * (self.max_rotation_step / angle))
            clamped = True
        return out, clamped


class Job:
    """A motion advanced by the FRI thread; the caller waits on ``done``."""

    def __init__(self) -> None:
        self.done = threading.Event()
        self.result: object = None
        self.error: BaseException | None = None
        self.t0: float | None = None

    def finish(self, result: object = None, error: BaseException | None = None) -> None:
        if self.done.is_set():  # the outcome is delivered once
            return
        self.result, self.error = result, error
        self.done.set()


class MoveJob(Job):
    def __init__(self, profile: TrapezoidProfile, settle_speed: float) -> None:
        super().__init__()
        self.profile = profile
        self.settle_speed = settle_speed

    def settled(self, state: ArmState, elapsed: float, force: float, speed_sq: float) -> bool:
        """Whether the move is over: slow and on target (or held off it by a contact, or retreating), or out of time."""
        if elapsed < self.profile.duration:
            return False
        error_m = float(np.linalg.norm(self.profile.T_goal[:3, 3] - state.T_base_ee[:3, 3]))
        arrived = error_m < SETTLE_TOLERANCE or force > 0.5 or isinstance(self, RetreatJob)
        return (speed_sq < self.settle_speed**2 and arrived) or elapsed > self.profile.duration + MAX_SETTLE_TIME


class RetreatJob(MoveJob):
    """Backing off after the force limit; when settled it delivers its parent's outcome."""

    def __init__(
        self, profile: TrapezoidProfile, settle_speed: float, parent: Job, result: object, error: BaseException | None
    ) -> None:
        super().__init__(profile, settle_speed)
        self.parent, self.outcome_result, self.outcome_error = parent, result, error

    def finish(self, result: object = None, error: BaseException | None = None) -> None:
        super().finish(result, error)
        self.parent.finish(self.outcome_result, self.outcome_error)


class PressJob(Job):
    def __init__(
        self,
        monitor: PressMonitor,
        setpoint_start: np.ndarray,
        direction: np.ndarray,
        travel: float,
        speed: float,
        acceleration: float,
        skin: SkinMeasure | None,
        settle_speed: float,
    ) -> None:
        super().__init__()
        self.monitor = monitor
        self.setpoint_start = setpoint_start
        self.direction = direction
        self.travel = travel
        self.speed = speed
        self.acceleration = acceleration
        self.skin = skin
        self.settle_speed = settle_speed
        self.times: list[float] = []
        self.depths: list[float] = []
        self.forces: list[float] = []

    def step(
        self, state: ArmState, elapsed: float, setpoint: np.ndarray, speed_sq: float, force: float
    ) -> tuple[np.ndarray, PressResult | None]:
        """This cycle's setpoint (from the current ``setpoint``'s orientation), and the result once a stop condition holds."""
        monitor = self.monitor
        ramp = self.speed / self.acceleration
        s = 0.5 * self.acceleration * elapsed**2 if elapsed < ramp else self.speed * (elapsed - 0.5 * ramp)
        done = s >= self.travel
        s = min(s, self.travel)
        desired = setpoint.copy()
        desired[:3, 3] = self.setpoint_start + s * self.direction
        reason = monitor.check_force(state.wrench)
        if reason is None and monitor.needs_skin and self.skin is not None:
            reason = monitor.check_skin(np.asarray(self.skin()))
        if reason is None:
            reason = monitor.check_motion(state.T_base_ee[:3, 3], elapsed, done, speed_sq < self.settle_speed**2)
        self.times.append(state.time_s)
        self.depths.append(monitor.depth)
        self.forces.append(force)
        if reason is None:
            return desired, None
        trace = {"time_s": np.asarray(self.times), "depth": np.asarray(self.depths), "force": np.asarray(self.forces)}
        return desired, PressResult(reason, monitor.depth, monitor.max_force, elapsed, state, trace)
