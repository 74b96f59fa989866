"""KUKA LWR-IV through the Fast Research Interface 1.x: the remote side, as an :class:`~drivers.arm.base.Arm`.

A dedicated thread owns the UDP socket and answers every measurement datagram of
the KRC with a command datagram within the cycle (echoing its ``sendSeqCount`` as
``reflSeqCount``). Motions (``move_to``, ``press``) are jobs that this thread
advances one setpoint per cycle; the caller's thread only submits them and waits.

Commanding happens only in FRI state CMD with link quality >= OK and the KRC in
Cartesian impedance control; otherwise the thread answers with the measured pose
(bumpless when command mode starts). If the quality falls below OK or the link
goes silent while a job runs, the job fails with :class:`~drivers.errors.ArmFault`
and the arm is faulted until :meth:`FriArm.recover`.

Every setpoint passes the command guard before it is sent: inside the workspace
box, translation step per cycle <= min(``max_step``, ``max_speed * cycle``),
rotation step <= ``max_rotation_step``; larger steps are clamped, a setpoint
outside the box ends the job with :class:`~drivers.errors.SafetyLimitExceeded`.

Measured wrench: ``estExtTcpFT`` is the external wrench at the TCP in the TCP
frame; it is rotated into the base frame for :class:`~drivers.arm.base.ArmState`.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from drivers.arm.base import ArmBase, ArmState, ImpedanceParams, PressResult, SafetyLimits, SkinMeasure, StopCondition
from drivers.arm.config import FriArmConfig
from drivers.arm.fri.jobs import BACKOFF_DISTANCE, MAX_SETTLE_TIME, CommandGuard, Job, MoveJob, PressJob, RetreatJob
from drivers.arm.fri.packets import (
    CART_IMPEDANCE_FLAGS,
    CmdPacket,
    FriControl,
    FriQuality,
    FriState,
    MsrPacket,
    cart_to_pose,
    decode_msr,
    encode_cmd,
    ft_to_wrench,
    impedance_to_fri,
    pose_to_cart,
    seq_newer,
)
from drivers.arm.motion import (
    PressMonitor,
    TrapezoidProfile,
    check_pose,
    check_press,
    check_speed,
    validate_impedance,
)
from drivers.errors import (
    ArmError,
    ArmFault,
    ArmNotConnected,
    ArmTimeout,
    FrameError,
    MotionAborted,
    SafetyLimitExceeded,
)


@dataclass
class FriCounters:
    packets: int = 0  # measurement datagrams accepted
    commands: int = 0  # datagrams sent carrying a commanded setpoint (CMD mode)
    malformed: int = 0  # datagrams that were not measurements
    late: int = 0  # measurements older than one already answered (dropped, not answered)
    gaps: int = 0  # measurements missing according to the sequence counter
    timeouts: int = 0  # receive timeouts
    clamped: int = 0  # setpoints the command guard had to clamp


class FriArm(ArmBase):
    """The KUKA LWR-IV as an :class:`~drivers.arm.base.Arm` over FRI 1.x (see the module docstring)."""

    def __init__(
        self,
        limits: SafetyLimits | None = None,
        impedance: ImpedanceParams | None = None,
        host: str = "0.0.0.0",
        port: int = 49938,
        connect_timeout: float = 5.0,
        max_step: float = 0.0005,
        max_rotation_step: float = 0.002,
        acceleration: float = 0.5,
        settle_speed: float = 0.002,
        link_timeout: float = 0.5,
    ) -> None:
        self.limits = limits or SafetyLimits()
        # Silence while a motion runs that counts as a lost link (the KRC itself stops much sooner).
        self.link_timeout = link_timeout
        self._impedance = impedance or ImpedanceParams()
        validate_impedance(self._impedance)
        self.host, self.port = host, port
        self.connect_timeout = connect_timeout
        self.acceleration = acceleration
        self.settle_speed = settle_speed
        self.guard = CommandGuard(self.limits, max_step, max_rotation_step)
        self.counters = FriCounters()
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._cond = threading.Condition()
        self._state: ArmState | None = None
        self._msr: MsrPacket | None = None
        self._thread_error: BaseException | None = None
        self._job: Job | None = None
        self._setpoint: np.ndarray | None = None
        self._was_commanding = False
        self._mode_request = 0
        self._fault: str | None = None
        self._seq = 0
        self._last_seq: int | None = None
        self._last_packet_wall = 0.0
        self._velocity = np.zeros(3)
        self._prev_position: np.ndarray | None = None
        self._prev_time: float | None = None

    @classmethod
    def from_config(cls, config: FriArmConfig) -> FriArm:
        return cls(
            config.limits,
            config.impedance,
            config.fri_host,
            config.fri_port,
            config.connect_timeout,
            config.max_step,
            config.max_rotation_step,
            config.acceleration,
            config.settle_speed,
            config.link_timeout,
        )

    # ------------------------------------------------------------------------------------------ lifecycle

    def bind(self) -> int:
        """Open and bind the UDP socket (idempotent); returns the local port (useful with ``port=0``)."""
        if self._socket is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.host, self.port))
            sock.settimeout(0.02)
            self._socket = sock
            self.port = sock.getsockname()[1]
        return self.port

    def connect(self) -> None:
        """Bind, start the FRI thread and wait for the first measurement (``connect_timeout``)."""
        if self._thread is not None:
            return
        self.bind()
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="fri-remote", daemon=True)
        self._thread.start()
        with self._cond:
            arrived = self._cond.wait_for(lambda: self._state is not None or self._thread_error is not None, self.connect_timeout)
        if not arrived or self._thread_error is not None:
            self.close()
            raise ArmTimeout(f"no FRI measurement on udp port {self.port} within {self.connect_timeout} s")

    def close(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None
        job = self._job
        if job is not None and not job.done.is_set():
            job.finish(error=ArmNotConnected("FRI link closed"))
        self._job = None
        self._state = None


    # ------------------------------------------------------------------------------------------ status

    def _require_link(self) -> None:
        if self._thread_error is not None:
            raise ArmError(f"FRI thread died: {self._thread_error!r}")
        if self._socket is None or self._state is None:
            raise ArmNotConnected("FRI arm is not connected")

    def state(self) -> ArmState:
        self._require_link()
        assert self._state is not None
        return self._state

    @property
    def fri_state(self) -> FriState:
        return FriState(self._msr.interface.state) if self._msr else FriState.OFF

    @property
    def quality(self) -> FriQuality:
        return FriQuality(self._msr.interface.quality) if self._msr else FriQuality.UNACCEPTABLE

    @property
    def moving(self) -> bool:
        """Whether a motion (move, press or back-off) is being executed."""
        job = self._job
        return job is not None and not job.done.is_set()

    def commanding(self) -> bool:
        msr = self._msr
        return bool(
            msr is not None
            and msr.interface.state == FriState.CMD
            and msr.interface.quality >= FriQuality.OK
            and msr.robot.control == FriControl.CART_IMP
        )

    def request_command_mode(self, timeout: float | None = None) -> None:
        """Ask the KRL program to start command mode (``$FRI_FRM_INT[1] = 1``) and wait until it has."""
        self._require_link()
        self._mode_request = 1
        with self._cond:
            ok = self._cond.wait_for(lambda: self.commanding() or self._thread_error is not None, timeout or self.connect_timeout)
        if not ok or self._thread_error is not None:
            raise ArmTimeout(
                f"KRC did not enter Cartesian impedance command mode (state {self.fri_state.name}, quality {self.quality.name})"
            )

    def request_monitor_mode(self, timeout: float | None = None) -> None:
        """Ask the KRL program to stop command mode (``$FRI_FRM_INT[1] = 0``) and wait until it has."""
        self._require_link()
        self._mode_request = 0
        with self._cond:
            self._cond.wait_for(
                lambda: self.fri_state != FriState.CMD or self._thread_error is not None, timeout or self.connect_timeout
            )

    # ------------------------------------------------------------------------------------------ Arm protocol

    def set_impedance(self, params: ImpedanceParams) -> None:
        validate_impedance(params)
        self._impedance = params  # sent with the next command

    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        target = check_pose(T_base_ee, self.limits)
        check_speed(speed, self.limits)
        self._ready_to_command()
        assert self._setpoint is not None
        job = MoveJob(TrapezoidProfile(self._setpoint.copy(), target, speed, self.acceleration), self.settle_speed)
        return self._run_job(job, timeout + MAX_SETTLE_TIME)  # type: ignore[return-value]

    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        self._ready_to_command()
        assert self._setpoint is not None and self._state is not None
        setpoint_start = self._setpoint[:3, 3].copy()
        d, travel = check_press(stop, speed, direction, self.limits, setpoint_start, skin, skin_available=False)
        monitor = PressMonitor(stop, self._state.T_base_ee[:3, 3], d, travel, self.limits)
        job = PressJob(monitor, setpoint_start, d, travel, speed, self.acceleration, skin, self.settle_speed)
        return self._run_job(job, stop.timeout + 5.0)  # type: ignore[return-value]

    def stop(self) -> None:
        """Halt: the running job fails with MotionAborted, the setpoint holds the measured pose, the arm is faulted."""
        self._fault = "stopped"
        job = self._job
        self._job = None
        if self._state is not None:
            self._setpoint = self._state.T_base_ee.copy()
        if job is not None and not job.done.is_set():
            job.finish(error=MotionAborted("motion aborted: stopped"))

    def recover(self) -> None:
        """Clear a fault; the setpoint restarts from the measured pose."""
        self._require_link()
        self._fault = None
        if self._state is not None:
            self._setpoint = self._state.T_base_ee.copy()

    # ------------------------------------------------------------------------------------------ jobs

    def _ready_to_command(self) -> None:
        self._require_link()
        if self._fault is not None:
            raise ArmFault(f"arm is faulted ({self._fault}); call recover()")
        if self._job is not None and not self._job.done.is_set():
            raise ArmError("another motion is running")
        if not self.commanding():
            self.request_command_mode()
        with self._cond:
            self._cond.wait_for(lambda: self._setpoint is not None, self.connect_timeout)

    def _run_job(self, job: Job, wall_timeout: float) -> object:
        self._job = job
        if not job.done.wait(wall_timeout):
            self._fail_job(ArmTimeout("motion did not finish in time"))
            raise ArmTimeout("motion did not finish in time")
        self._job = None
        if job.error is not None:
            raise job.error
        return job.result

    def _fail_job(self, error: BaseException, fault: str | None = None) -> None:
        job = self._job
        self._job = None
        if fault is not None:
            self._fault = fault
            self._mode_request = 0  # stay in monitor mode until recover() and a new motion ask again
        if job is not None and not job.done.is_set():
            job.finish(error=error)

    def _advance(self, job: Job, state: ArmState, now: float, cycle_s: float) -> np.ndarray:
        """The setpoint a job wants this cycle (before the guard)."""
        assert self._setpoint is not None
        if job.t0 is None:
            job.t0 = now
        elapsed = now - job.t0
        speed_sq = float(self._velocity @ self._velocity)
        force = float(np.linalg.norm(state.wrench[:3]))
        if isinstance(job, MoveJob):
            desired = job.profile.at(elapsed)
            if not isinstance(job, RetreatJob) and force > self.limits.max_force:
                error = SafetyLimitExceeded(f"contact force {force:.1f} N above the limit {self.limits.max_force} N in a move")
                self._back_off(job, state, -state.wrench[:3] / max(force, 1e-9), job.profile.speed, None, error)
                return self._setpoint
            if job.settled(state, elapsed, force, speed_sq):
                job.finish(state)
            return desired
        assert isinstance(job, PressJob)
        desired, result = job.step(state, elapsed, self._setpoint, speed_sq, force)
        if result is None:
            return desired
        if result.reason == "force_limit":
            self._back_off(job, state, job.direction, job.speed, result, None)
            return self._setpoint
        job.finish(result)
        return self._setpoint  # hold where the press ended

    def _back_off(
        self, job: Job, state: ArmState, direction: np.ndarray, speed: float, result: object, error: BaseException | None
    ) -> None:
        """Replace ``job`` by a retreat of BACKOFF_DISTANCE against ``direction`` that delivers ``job``'s outcome."""
        assert self._setpoint is not None
        goal = self._setpoint.copy()
        goal[:3, 3] = state.T_base_ee[:3, 3] - BACKOFF_DISTANCE * direction
        profile = TrapezoidProfile(self._setpoint.copy(), goal, max(speed, 0.02), self.acceleration)
        self._job = RetreatJob(profile, self.settle_speed, job, result, error)

    # ------------------------------------------------------------------------------------------ FRI thread

    def _run(self) -> None:
        assert self._socket is not None
        sock = self._socket
        try:
            while self._running.is_set():
                try:
                    data, address = sock.recvfrom(4096)
                except TimeoutError:
                    self.counters.timeouts += 1
                    if self._job is not None and time.monotonic() - self._last_packet_wall > self.link_timeout:
                        self._fail_job(ArmFault("FRI link silent while commanding"), fault="link lost")
                    continue
                except OSError:
                    if not self._running.is_set():
                        break
                    raise
                try:
                    msr = decode_msr(data)
                except FrameError:
                    self.counters.malformed += 1
                    continue
                seq = msr.header.send_seq
                if self._last_seq is not None:
                    if not seq_newer(seq, self._last_seq):
                        self.counters.late += 1
                        continue
                    self.counters.gaps += ((seq - self._last_seq) & 0xFFFF) - 1
                self._last_seq = seq
                self._last_packet_wall = time.monotonic()
                self.counters.packets += 1
                command = self._on_measurement(msr)
                sock.sendto(encode_cmd(command), address)
        except BaseException as exc:  # report the death of the thread to every waiter
            self._thread_error = exc
            self._fail_job(ArmError(f"FRI thread died: {exc!r}"))
        finally:
            with self._cond:
                self._cond.notify_all()

    def _on_measurement(self, msr: MsrPacket) -> CmdPacket:
        T_meas = cart_to_pose(msr.data.msr_cart_pos)
        R = T_meas[:3, :3]
        wrench_tcp = ft_to_wrench(msr.data.est_ext_tcp_ft)
        wrench = np.concatenate([R @ wrench_tcp[:3], R @ wrench_tcp[3:]])
        now = float(msr.interface.timestamp)
        position = T_meas[:3, 3]
        if self._prev_position is not None and self._prev_time is not None and now > self._prev_time:
            self._velocity = 0.7 * self._velocity + 0.3 * (position - self._prev_position) / (now - self._prev_time)
        self._prev_position, self._prev_time = position, now
        cycle_s = float(msr.interface.desired_cmd_sample_time) or 0.001
        self._msr = msr
        commanding = self.commanding()
        if not commanding:
            # Bumpless start: follow what the KRC itself commands while not commanding.
            self._setpoint = cart_to_pose(msr.data.cmd_cart_pos) if np.any(msr.data.cmd_cart_pos) else T_meas.copy()
            job = self._job
            running = job is not None and not job.done.is_set()
            # Leaving command mode unasked (the KRC's verdict on the link) faults the arm; a requested stop does not.
            unasked = self._was_commanding and self._mode_request == 1
            if unasked or (running and msr.interface.quality < FriQuality.OK):
                self._fail_job(
                    ArmFault(
                        f"FRI left command mode (state {FriState(msr.interface.state).name}, "
                        f"quality {FriQuality(msr.interface.quality).name})"
                    ),
                    fault="link quality",
                )
        self._was_commanding = commanding
        state = ArmState(
            now,
            T_meas,
            wrench,
            (self._setpoint if self._setpoint is not None else T_meas).copy(),
            time.monotonic_ns(),
            self._fault,
        )
        packet = CmdPacket()
        packet.header.send_seq = self._seq = (self._seq + 1) & 0xFFFF
        packet.header.refl_seq = msr.header.send_seq
        packet.krl.ints[0] = self._mode_request
        stiffness, damping = impedance_to_fri(self._impedance.stiffness, self._impedance.damping)
        c = packet.command
        c.flags = int(CART_IMPEDANCE_FLAGS)
        c.cart_stiffness, c.cart_damping = stiffness, damping
        c.jnt_pos = msr.data.msr_jnt_pos.copy()
        if commanding and self._setpoint is not None:
            job = self._job
            if job is not None and job.done.is_set():
                job = None  # finished: hold until the caller collects it
            if job is not None and self._fault is None:
                try:
                    desired = self._advance(job, state, now, cycle_s)
                    self._setpoint, clamped = self.guard.apply(self._setpoint, desired, cycle_s)
                    self.counters.clamped += int(clamped)
                except SafetyLimitExceeded as exc:
                    self._fail_job(exc)
            c.cart_pos = pose_to_cart(self._setpoint)
            self.counters.commands += 1
        else:
            c.cart_pos = msr.data.msr_cart_pos.copy()  # monitor mode: answer with the measured values
        with self._cond:
            self._state = ArmState(
                now,
                T_meas,
                wrench,
                self._setpoint.copy() if self._setpoint is not None else T_meas,
                state.host_time_ns,
                self._fault,
            )
            self._cond.notify_all()
        return packet


def make_fri_arm(config: FriArmConfig) -> FriArm:
    """Registry entry of ``type="fri"``."""
    return FriArm.from_config(config)
