"""A simulated KUKA KRC speaking FRI 1.x over UDP, driving a :class:`~drivers.sim.arm.SimArm`.

It plays the controller side of the Fast Research Interface: every cycle it
steps the simulated arm, sends a 916-byte measurement datagram to the remote,
and waits for the 376-byte command that answers it (matched by ``reflSeqCount``).
Link quality comes from the answer rate over the last ``quality_window`` cycles
(PERFECT >= 98 %, OK >= 90 %, BAD >= 70 %, else UNACCEPTABLE). It also plays the
KRL program of docs/hardware-arm.md: in monitor mode it waits for the remote's
request (``$FRI_FRM_INT[1] = 1``) and link quality PERFECT, selects Cartesian
impedance (``$stiffness.strategy = 20``) and calls ``friStart()``; it falls back to
monitor mode (``friStop()``) when the remote asks (``$FRI_FRM_INT[1] = 0``) or the
quality drops below OK. In command mode the commanded Cartesian pose becomes the
arm's impedance setpoint and the commanded gains its impedance.

Timing: with ``lockstep=True`` (tests, benchmarks) a cycle advances as soon as the
answer arrives (or after ``answer_timeout`` of wall time, counted as a miss), so
the exchange runs faster than real time while its simulated clock advances by
``cycle_s`` per packet; with ``lockstep=False`` cycles are paced to the wall clock
and an answer later than one cycle is a miss.

Not modelled: joint space (joint positions, torques, Jacobian, mass matrix and
gravity are sent as zeros), the KRC's own safety monitoring (workspace, speed),
drive power-up and brakes, the friOpen/friClose lifecycle beyond MON/CMD, and
network jitter.
"""

from __future__ import annotations

import collections
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from drivers.arm.base import ImpedanceParams
from drivers.arm.fri.packets import (
    CmdFlags,
    FriControl,
    FriQuality,
    FriState,
    MsrPacket,
    cart_to_pose,
    decode_cmd,
    encode_msr,
    impedance_from_fri,
    pose_to_cart,
    wrench_to_ft,
)
from drivers.errors import ConfigError, FrameError
from drivers.sim.arm import SimArm


@dataclass
class KrcCounters:
    sent: int = 0
    answered: int = 0
    missed: int = 0
    malformed: int = 0  # datagrams that were not commands
    stale: int = 0  # commands answering an older measurement
    commands_applied: int = 0
    refl_mismatch: int = 0


def quality_from_rate(rate: float) -> FriQuality:
    if rate >= 0.98:
        return FriQuality.PERFECT
    if rate >= 0.90:
        return FriQuality.OK
    if rate >= 0.70:
        return FriQuality.BAD
    return FriQuality.UNACCEPTABLE


class KrcSim:
    """The KRC side of FRI on loopback UDP (see the module docstring)."""

    def __init__(
        self,
        arm: SimArm,
        remote: tuple[str, int],
        cycle_s: float = 0.001,
        lockstep: bool = True,
        answer_timeout: float = 1.0,
        quality_window: int = 100,
        bind: tuple[str, int] = ("127.0.0.1", 0),
    ) -> None:
        if cycle_s <= 0 or quality_window <= 0:
            raise ConfigError("cycle and quality window must be positive")
        self.arm = arm
        self.remote = remote
        self.cycle_s = float(cycle_s)
        self.lockstep = lockstep
        self.answer_timeout = float(answer_timeout)
        self.counters = KrcCounters()
        self._bind = bind
        self._answers: collections.deque[bool] = collections.deque([False] * quality_window, maxlen=quality_window)
        self._state = FriState.MON
        self._quality = FriQuality.UNACCEPTABLE
        self._control = FriControl.POSITION
        self._forced_quality: FriQuality | None = None
        self._seq = 0
        self._remote_request = 0
        self._last_answer_latency = 0.0
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._changed = threading.Condition()
        self._error: BaseException | None = None
        self._raw_queue: collections.deque[bytes] = collections.deque()

    # ------------------------------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self._bind)
        self._socket = sock
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="krc-sim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> KrcSim:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        if self._socket is None:
            raise ConfigError("KRC simulator not started")
        return self._socket.getsockname()

    @property
    def state(self) -> FriState:
        return self._state

    @property
    def quality(self) -> FriQuality:
        return self._quality

    @property
    def error(self) -> BaseException | None:
        return self._error

    def force_quality(self, quality: FriQuality | None) -> None:
        """Override the measured link quality (None: measure it again), as a degraded network would."""
        self._forced_quality = quality

    def send_raw(self, datagram: bytes) -> None:
        """Queue a datagram to be sent instead of the next cycle's measurement (malformed or stale packets)."""
        self._raw_queue.append(bytes(datagram))

    def wait_for(self, predicate, timeout: float) -> bool:  # predicate: Callable[[KrcSim], bool]
        """Block until ``predicate(self)`` holds (checked every cycle) or ``timeout`` s pass."""
        with self._changed:
            return self._changed.wait_for(lambda: predicate(self) or self._error is not None, timeout)

    # ------------------------------------------------------------------------------------------ loop

    def _run(self) -> None:
        try:
            next_wall = time.monotonic()
            while self._running.is_set():
                self._cycle()
                if not self.lockstep:
                    next_wall += self.cycle_s
                    delay = next_wall - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    else:
                        next_wall = time.monotonic()
        except BaseException as exc:  # report the death of the loop instead of dying silently
            self._error = exc
        finally:
            with self._changed:
                self._changed.notify_all()

    def _cycle(self) -> None:
        assert self._socket is not None
        self._krl_program()
        self.arm.step(1)
        packet = self._measurement()
        sent_seq = packet.header.send_seq
        while self._raw_queue:
            self._socket.sendto(self._raw_queue.popleft(), self.remote)
        self._socket.sendto(encode_msr(packet), self.remote)
        self.counters.sent += 1
        answered = self._await_answer(sent_seq)
        self._answers.append(answered)
        if not answered:
            self.counters.missed += 1
        rate = sum(self._answers) / len(self._answers)
        self._quality = self._forced_quality if self._forced_quality is not None else quality_from_rate(rate)
        with self._changed:
            self._changed.notify_all()

    def _await_answer(self, sent_seq: int) -> bool:
        assert self._socket is not None
        deadline = time.monotonic() + (self.answer_timeout if self.lockstep else self.cycle_s)
        t_sent = time.monotonic()
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._socket.settimeout(remaining)
            try:
                data, _ = self._socket.recvfrom(4096)
            except TimeoutError:
                return False
            try:
                command = decode_cmd(data)
            except FrameError:
                self.counters.malformed += 1
                continue
            if command.header.refl_seq != sent_seq:
                self.counters.stale += 1
                continue
            self.counters.answered += 1
            self._last_answer_latency = time.monotonic() - t_sent
            self._remote_request = int(command.krl.ints[0])
            self._apply(command.command)
            return True

    def _krl_program(self) -> None:
        """The KRL side: friStart on request once quality is PERFECT, friStop on request or bad quality."""
        if self._state == FriState.MON:
            if self._remote_request == 1 and self._quality == FriQuality.PERFECT:
                self._control = FriControl.CART_IMP  # $stiffness.strategy = 20, set while stopped
                self.arm.set_setpoint(self.arm.state().T_base_ee)  # friStart is bumpless: hold the measured pose
                self._state = FriState.CMD
        elif self._state == FriState.CMD:
            if self._quality < FriQuality.OK or self._remote_request != 1:
                self._state = FriState.MON
                self.arm.set_setpoint(self.arm.state().T_base_ee)

    def _apply(self, command) -> None:  # command: RobotCommand
        if self._state != FriState.CMD or self._control != FriControl.CART_IMP:
            return
        flags = CmdFlags(command.flags)
        if CmdFlags.CARTSTIFF in flags and CmdFlags.CARTDAMP in flags:
            stiffness, damping = impedance_from_fri(command.cart_stiffness, command.cart_damping)
            params = ImpedanceParams(stiffness=stiffness, damping=damping)  # type: ignore[arg-type]
            if params != self.arm.impedance:
                try:
                    self.arm.set_impedance(params)
                except ConfigError:
                    pass  # the KRC rejects out-of-range gains and keeps the previous ones
        if CmdFlags.CARTPOS in flags:
            self.arm.set_setpoint(cart_to_pose(command.cart_pos))
            self.counters.commands_applied += 1

    def _measurement(self) -> MsrPacket:
        state = self.arm.state()
        packet = MsrPacket()
        self._seq = (self._seq + 1) & 0xFFFF
        packet.header.send_seq = self._seq
        packet.krl.ints[0] = 1 if self._state == FriState.CMD else 0  # $FRI_TO_INT[1]: command mode active
        i = packet.interface
        i.timestamp = state.time_s
        i.state = int(self._state)
        i.quality = int(self._quality)
        i.desired_msr_sample_time = self.cycle_s
        i.desired_cmd_sample_time = self.cycle_s
        i.answer_rate = sum(self._answers) / len(self._answers)
        i.latency = self._last_answer_latency
        i.miss_rate = 1.0 - i.answer_rate
        i.miss_counter = self.counters.missed
        r = packet.robot
        r.power = 0x7F
        r.control = int(self._control)
        d = packet.data
        d.msr_cart_pos = pose_to_cart(state.T_base_ee)
        d.cmd_cart_pos = pose_to_cart(state.T_base_ee_commanded)
        R = state.T_base_ee[:3, :3]
        wrench_tcp = np.concatenate([R.T @ state.wrench[:3], R.T @ state.wrench[3:]])  # FRI reports it in the TCP frame
        d.est_ext_tcp_ft = wrench_to_ft(wrench_tcp)
        return packet
