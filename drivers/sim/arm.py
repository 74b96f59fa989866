"""Simulated arm: the commands of a Cartesian-impedance arm carrying the skin's pads over a simulated world.

The physics (the impedance dynamics, the pads' contact, the measured state) are those of
:class:`~drivers.sim.arm_physics.SimArmPhysics`; :class:`SimArm` adds the commands of
:class:`~drivers.arm.base.Arm` and of the simulation (``settle``, ``step``, ``teleport``).

Out of contact (every footprint sample above the world's highest surface) the
dynamics are linear per axis, and an unpaced arm *coasts*: it integrates up to
``COAST_CYCLES`` cycles at once (:mod:`drivers.sim.coasting`), checking the
command's stop and settle conditions cycle by cycle on the result (with wrench
noise, a press's force stop on the noise drawn for those cycles, the same draws
as stepping). Simulated times are those of stepping to the bit, states equal to
rounding.

Simulated time advances only while a command runs (``move_to``, ``press``,
``settle``, ``step``); between commands the arm holds its state. Without
``pacing`` it runs as fast as it can (well above real time); with it, every
command is paced to the wall clock. A simulated skin that streams in wall-clock
time samples :meth:`SimArm.module_forces` while commands run: a frame sampled a few
wall milliseconds before a command returned shows the arm up to a few hundred
simulated milliseconds earlier, so a reader that wants the state after a command
must skip the frames that were already in flight when it returned.

Skin stop conditions: running faster than real time, the simulated arm cannot
wait for skin frames, so ``module_force_above`` / ``skin_force_above`` are evaluated
on its own pad forces at every cycle (the noise-free forces the simulated skin
measures), or on ``stop_forces(pad forces)`` when given: the forces as the skin
will report them (:class:`drivers.sim.skin_forces.ReportedForces`, e.g. through an
on-board conversion off the true optics). With ``pacing=True`` and a ``skin``
callable, the callable is used, as on the real arm.

See :mod:`drivers.sim.arm_physics` for the model, the measurement and what is not modelled.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from drivers.arm.base import (
    ArmBase,
    ArmState,
    ImpedanceParams,
    PressReason,
    PressResult,
    SkinMeasure,
    StopCondition,
)
from drivers.arm.motion import (
    PressMonitor,
    TrapezoidProfile,
    check_pose,
    check_press,
    check_speed,
    rotation_exp,
    validate_impedance,
)
from drivers.errors import (
    ArmFault,
    ArmNotConnected,
    ArmTimeout,
    MotionAborted,
    SafetyLimitExceeded,
)
from drivers.sim.arm_physics import SimArmPhysics
from drivers.skin.base import N_MODULES

BACKOFF_DISTANCE = 0.005  # m retreated after the force limit trips
MAX_SETTLE_TIME = 2.0  # s a move may take to settle after its setpoint arrived
SETTLE_TOLERANCE_SQ = 0.0002**2  # m^2: a free move has settled within 0.2 mm of its target
COAST_CYCLES = 256  # unpaced, free-space cycles are integrated up to this many at a time (drivers.sim.coasting)

def _flushes_board(method):  # type: ignore[no-untyped-def]
    """After a command that steps the simulation, publish its last cycle's forces to the force board."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        try:
            return method(self, *args, **kwargs)
        finally:
            self._flush_board()

    return wrapper


class SimArm(SimArmPhysics, ArmBase):
    """A simulated Cartesian-impedance arm with the skin on its flange; implements :class:`~drivers.arm.base.Arm`.

    The parameters are those of :class:`~drivers.sim.arm_physics.SimArmPhysics`.
    """

    def _coast_move(self, profile: TrapezoidProfile, n: int, timeout: float) -> tuple[int, bool]:
        """Coast the cycles after the ``n``-th of a move without rotation: (cycles run, move settled).

        The same checks as :meth:`move_to`'s loop, cycle by cycle; out of contact the
        force limit cannot trip. Raises DeviceTimeout as the loop does.
        """
        elapsed = np.arange(n + 1, n + COAST_CYCLES + 1) * self.cycle_s
        setpoints = profile.positions_at(elapsed)
        count, positions, velocities = self._coast(setpoints)
        if count == 0:
            return 0, False
        elapsed, p, v, sp = elapsed[:count], positions[:count], velocities[:count], setpoints[:count]
        slow = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2] < self.settle_speed**2
        e = sp - p[:, :3]
        on_target = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2] < SETTLE_TOLERANCE_SQ
        settled = ((elapsed >= profile.duration) & slow & on_target) | (elapsed > profile.duration + MAX_SETTLE_TIME)
        ends = np.flatnonzero(settled | (elapsed > timeout))
        run = int(ends[0]) + 1 if len(ends) else count
        self._commit_coast(run, setpoints, positions, velocities)
        if self._stop_event.is_set():
            self._abort("stopped")
        if len(ends) and not settled[run - 1]:
            raise ArmTimeout(f"move did not settle within {timeout} s")
        return run, bool(len(ends))

    def _coast_press(
        self,
        n: int,
        cycles: int,
        setpoint_start: np.ndarray,
        direction: np.ndarray,
        travel: float,
        speed: float,
        monitor: PressMonitor,
        trace: tuple[list[float], list[float], list[float]],
    ) -> tuple[int, PressReason | None]:
        """Coast up to ``cycles`` cycles after the ``n``-th of a press: (cycles run, reason the press ended or None).

        The same setpoint ramp, checks and trace as :meth:`press`'s loop, cycle by cycle;
        without load, only the depth and time conditions can end it, and the force
        conditions on the wrench noise alone (drawn as the loop draws it: six numbers a cycle).
        """
        elapsed = np.arange(n + 1, n + cycles + 1) * self.cycle_s
        ramp = speed / self.acceleration
        travelled = np.where(elapsed < ramp, 0.5 * self.acceleration * elapsed * elapsed, speed * (elapsed - 0.5 * ramp))
        done = travelled >= travel
        travelled[done] = travel
        setpoints = setpoint_start + travelled[:, None] * direction
        count, positions, velocities = self._coast(setpoints)
        if count == 0:
            return 0, None
        v = velocities[:count]
        at_rest = done[:count] & (v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2] < self.settle_speed**2)
        depth_before = monitor.depth
        depths, first, reason = monitor.check_motion_many(positions[:count, :3], elapsed[:count], done[:count], at_rest)
        run = count if first is None else first + 1
        if self._noise_std == (0.0, 0.0):
            forces = None
            monitor.last_force = 0.0  # check_force() of the zero wrench
        else:
            # The measured wrench of these cycles is its noise; a cycle checks the force before the motion.
            generator = self._rng.bit_generator
            saved = generator.state
            noise = self._rng.standard_normal((count, 6)) * self._noise_scale
            forces = np.sqrt(np.einsum("ij,ij->i", noise[:, :3], noise[:, :3]))
            first_force, force_reason = monitor.check_force_many(forces[:run])
            if first_force is not None:
                run, reason = first_force + 1, force_reason
                monitor.depth = float(depths[first_force - 1]) if first_force else depth_before
            if run < count:  # draw exactly what the cycles that ran drew
                generator.state = saved
                self._rng.standard_normal((run, 6))
        times = self._commit_coast(run, setpoints, positions, velocities)
        if self._stop_event.is_set():
            self._abort("stopped")
        trace[0].extend(times.tolist())
        trace[1].extend(depths[:run].tolist())
        trace[2].extend([0.0] * run if forces is None else forces[:run].tolist())
        return run, reason

    # ------------------------------------------------------------------------------------------ lifecycle

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        self._connected = False


    def _require_ready(self) -> None:
        if not self._connected:
            raise ArmNotConnected("simulated arm is not connected")
        if self._fault is not None:
            raise ArmFault(f"arm is faulted ({self._fault}); call recover()")

    # ------------------------------------------------------------------------------------------ Arm protocol

    def set_impedance(self, params: ImpedanceParams) -> None:
        validate_impedance(params)
        with self._lock:
            self._set_gains(params)
            self._impedance = params

    @property
    def impedance(self) -> ImpedanceParams:
        return self._impedance

    @_flushes_board
    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        """Move the setpoint on a straight trapezoidal profile and wait until the TCP settles.

        Raises
        ------
        SafetyLimitExceeded
            Before moving, if the target is outside the workspace or ``speed`` above the
            limit; while moving, if the measured force exceeds the limit (the arm then
            backs off the contact and holds).
        DeviceTimeout
            If the move has not settled within ``timeout`` s of simulated time.
        """
        target = check_pose(T_base_ee, self.limits)
        check_speed(speed, self.limits)
        with self._lock:
            self._require_ready()
            self._stop_event.clear()
            profile = TrapezoidProfile(self._setpoint_pose(), target, speed, self.acceleration)
            rotates = bool(np.abs(target[:3, :3] - self._R_d).max() > 0.0)
            pacer = self._pacer()
            t0 = self._t
            n = 0
            limit_sq = self.limits.max_force**2
            settle_sq = self.settle_speed**2
            may_coast = not rotates
            while True:
                if may_coast and self._can_coast(press=False):
                    run, settled = self._coast_move(profile, n, timeout)
                    n += run
                    if settled:
                        break
                    if run:
                        continue
                n += 1
                elapsed = n * self.cycle_s
                if rotates:
                    setpoint = profile.at(elapsed)
                    self._xd[:3] = setpoint[:3, 3]
                    self._set_setpoint_rotation(setpoint[:3, :3])
                else:
                    profile.position_at(elapsed, out=self._xd[:3])
                self._step()
                if self._stop_event.is_set():
                    self._abort("stopped")
                w = self._wrench
                if w[0] * w[0] + w[1] * w[1] + w[2] * w[2] > limit_sq:
                    force = math.sqrt(float(w[:3] @ w[:3]))
                    self._back_off(-w[:3] / max(force, 1e-9), speed)
                    raise SafetyLimitExceeded(f"contact force {force:.1f} N above the limit {self.limits.max_force} N in a move")
                if elapsed >= profile.duration:
                    v, e = self._v, self._xd - self._x
                    slow = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < settle_sq
                    # Settled: slow and on target, or slow and held off the target by a contact.
                    on_target = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] < SETTLE_TOLERANCE_SQ
                    arrived = on_target or w[0] * w[0] + w[1] * w[1] + w[2] * w[2] > 0.25
                    if (slow and arrived) or elapsed > profile.duration + MAX_SETTLE_TIME:
                        break
                if elapsed > timeout:
                    raise ArmTimeout(f"move did not settle within {timeout} s")
                pacer(self._t - t0)
            return self.state()

    @_flushes_board
    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        """Move the setpoint along ``direction`` at ``speed`` until ``stop`` holds (see the module docstring).

        The force limit (``limits.max_force``) ends every press with reason
        ``"force_limit"``; the arm then backs off 5 mm and holds there, and the
        returned state is the one measured when the limit tripped.
        """
        with self._lock:
            self._require_ready()
            self._stop_event.clear()
            setpoint_start = self._xd[:3].copy()
            d, travel = check_press(stop, speed, direction, self.limits, setpoint_start, skin, skin_available=True)
            monitor = PressMonitor(stop, self._x[:3], d, travel, self.limits)
            skin_callable = skin if self.pacing else None  # unpaced, the skin stops run on the arm's own forces
            pacer = self._pacer()
            t0 = self._t
            self._skin_sample_due = t0  # the first cycle sees a skin sample
            trace: tuple[list[float], list[float], list[float]] = ([], [], [])
            reason = None
            n = 0
            n_max = int(math.ceil(stop.timeout / self.cycle_s)) + 1
            may_coast = skin_callable is None and self._press_may_coast(monitor)
            while n < n_max:
                if may_coast and self._can_coast(press=True):
                    run, reason = self._coast_press(
                        n, min(n_max - n, COAST_CYCLES), setpoint_start, d, travel, speed, monitor, trace
                    )
                    n += run
                    if reason is not None:
                        break
                    if run:
                        continue
                n += 1
                reason = self._press_cycle(n, setpoint_start, d, travel, speed, monitor, skin_callable)
                trace[0].append(self._t)
                trace[1].append(monitor.depth)
                trace[2].append(monitor.last_force)
                if reason is not None:
                    break
                pacer(self._t - t0)
            if reason is None:
                reason = "timeout"
                monitor.depth = float((self._x[:3] - monitor.start_position) @ d)
            return self._press_result(reason, monitor, d, speed, t0, trace)

    def _press_may_coast(self, monitor: PressMonitor) -> bool:
        """Whether an unpaced press may coast: no stop condition can hold without load (skin stops included,
        on the forces the skin reports without load)."""
        if not monitor.unloaded_cannot_stop():
            return False
        if self.stop_forces is not None and monitor.needs_skin:
            return monitor.check_skin(np.asarray(self.stop_forces(np.zeros((N_MODULES, 3))))) is None
        return True

    def _press_cycle(
        self,
        n: int,
        setpoint_start: np.ndarray,
        direction: np.ndarray,
        travel: float,
        speed: float,
        monitor: PressMonitor,
        skin: SkinMeasure | None,
    ) -> PressReason | None:
        """The ``n``-th cycle of a press: the setpoint ramp, one step, then the force, skin and motion checks."""
        elapsed = n * self.cycle_s
        # Setpoint travel with an acceleration ramp, capped at the allowed travel.
        ramp = speed / self.acceleration
        s = 0.5 * self.acceleration * elapsed * elapsed if elapsed < ramp else speed * (elapsed - 0.5 * ramp)
        done = s >= travel
        if done:
            s = travel
        np.add(setpoint_start, np.multiply(direction, s), out=self._xd[:3])
        self._step()
        if self._stop_event.is_set():
            self._abort("stopped")
        reason = monitor.check_force(self._measured())
        if reason is None and monitor.needs_skin:
            if skin is not None:
                reason = monitor.check_skin(np.asarray(skin()))
            elif self.stop_forces is None:
                reason = monitor.check_skin(self._latest_forces[0])
            elif self.stop_period_s is None or self._t >= self._skin_sample_due:
                # A new skin sample: what the skin reports for the pads' forces now (between samples the
                # controller still holds the last one, which did not stop the press).
                period = self.stop_period_s
                if period is not None:
                    self._skin_sample_due += period * max(1, math.ceil((self._t - self._skin_sample_due) / period))
                reason = monitor.check_skin(self._reported_stop_forces())
        if reason is None:
            v = self._v
            at_rest = done and v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < self.settle_speed**2
            reason = monitor.check_motion(self._x[:3], elapsed, done, at_rest)
        return reason

    def _press_result(
        self,
        reason: PressReason,
        monitor: PressMonitor,
        direction: np.ndarray,
        speed: float,
        t0: float,
        trace: tuple[list[float], list[float], list[float]],
    ) -> PressResult:
        """The press's result from the state measured as it ended; backs off first after the force limit."""
        state = self.state()
        duration = self._t - t0
        if reason == "force_limit":
            self._back_off(direction, speed)
        trace_t, trace_depth, trace_force = trace
        return PressResult(
            reason=reason,
            depth=monitor.depth,
            max_force=monitor.max_force,
            duration=duration,
            state=state,
            trace={"time_s": np.asarray(trace_t), "depth": np.asarray(trace_depth), "force": np.asarray(trace_force)},
        )

    def stop(self) -> None:
        """Halt: any running motion ends (``MotionAborted``), the setpoint holds the measured pose, the arm is faulted."""
        self._stop_event.set()
        with self._lock:
            self._hold()
            self._fault = "stopped"

    def recover(self) -> None:
        """Clear a fault; the setpoint is set to the measured pose."""
        with self._lock:
            self._stop_event.clear()
            self._hold()
            self._fault = None

    # ------------------------------------------------------------------------------------------ internals

    def _hold(self) -> None:
        self._xd[:3] = self._x[:3]
        R = rotation_exp(self._x[3:]) @ self._R_d
        self._set_setpoint_rotation(R)

    def _abort(self, why: str) -> None:
        self._hold()
        self._fault = why
        raise MotionAborted(f"motion aborted: {why}")

    def _back_off(self, direction: np.ndarray, speed: float) -> None:
        """Retreat the setpoint ``BACKOFF_DISTANCE`` against ``direction`` from the measured pose, then settle."""
        start = self._setpoint_pose()
        goal = start.copy()
        goal[:3, 3] = self._x[:3] - BACKOFF_DISTANCE * direction
        profile = TrapezoidProfile(start, goal, max(speed, 0.02), self.acceleration)
        n_steps = int(math.ceil((profile.duration + 0.3) / self.cycle_s))
        for n in range(1, n_steps + 1):
            self._xd[:3] = profile.at(n * self.cycle_s)[:3, 3]
            self._step()

    def _pacer(self):  # -> Callable[[float], None]
        if not self.pacing:
            return _no_pacing
        wall0 = time.monotonic()

        def pace(sim_elapsed: float) -> None:
            ahead = sim_elapsed - (time.monotonic() - wall0)
            if ahead > 0.002:
                time.sleep(ahead)

        return pace

    # ------------------------------------------------------------------------------------------ simulation API

    def set_setpoint(self, T_base_ee: np.ndarray) -> None:
        """Set the impedance setpoint directly (the KRC peer applies FRI commands this way; no profile)."""
        with self._lock:
            self._xd[:3] = T_base_ee[:3, 3]
            self._set_setpoint_rotation(np.asarray(T_base_ee[:3, :3], dtype=np.float64))

    @_flushes_board
    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` cycles with the current setpoint."""
        with self._lock:
            for _ in range(n):
                self._step()

    @_flushes_board
    def settle(self, duration: float) -> ArmState:
        """Hold the current setpoint for ``duration`` s of simulated time (paced in real-time mode)."""
        with self._lock:
            self._require_ready()
            pacer = self._pacer()
            t0 = self._t
            for _ in range(int(round(duration / self.cycle_s))):
                self._step()
                pacer(self._t - t0)
            return self.state()

    def teleport(self, T_base_ee: np.ndarray) -> None:
        """Put the arm at rest at a pose (setpoint and measured), forgetting the contact history."""
        T = check_pose(T_base_ee, self.limits)
        with self._lock:
            self._reset_state(T)

    @property
    def time_s(self) -> float:
        return self._t


def _no_pacing(_: float) -> None:
    return None
