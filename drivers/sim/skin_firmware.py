"""The simulated skin device's firmware: its state at power-up, its sampling, its sample timer and its commands.

The optoelectronic model (:mod:`drivers.skin.optics`) turns the module forces of a force source
(:mod:`drivers.sim.skin_forces`) into counts, with per-channel Gaussian noise, a slow sinusoidal drift of the
offsets (a thermal cycle) and optional dead modules (emitters off: zero counts and the module-fault status
bit). The firmware: a sample timer at the configured rate, start/stop/rate/identify commands with
acknowledgements, rates checked against the link budget, an on-board ("factory") calibration for the forces
payload, and a reboot after a power loss. :class:`~drivers.sim.skin.SimulatedSkin` adds the links' lifecycle
and the fault injection.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import ConfigError, DeviceError
from drivers.sim.skin_forces import FactoryCalibration, ForceSource, ScriptedLoad, check_factory_error, device_identity
from drivers.sim.skin_links import CanLink, PtyLink
from drivers.skin.base import COUNTS_MAX, N_MODULES
from drivers.skin.can_codec import CAN_RESPONSE_ID, decode_can_command, encode_can_ack, encode_can_cycle, encode_can_identity
from drivers.skin.codec import encode_frame, encode_sample, identity_payload
from drivers.skin.frames import (
    DEFAULT_BAUDRATE,
    DEFAULT_CAN_BITRATE,
    DEFAULT_CAN_RATE_HZ,
    DEFAULT_SERIAL_RATE_HZ,
    STATUS_MODULE_FAULT,
    STATUS_OVERRUN,
    STATUS_SATURATED,
    AckResult,
    MessageType,
    StreamContent,
    can_bus_load,
    serial_max_rate_hz,
)

log = logging.getLogger("drivers.sim.skin")

FIRMWARE_VERSION = (1, 0, 0)
# Wall-clock lag beyond which the firmware skips samples (and flags an overrun). A timer-driven MCU never lags;
# the simulation can when its process is starved, and then sends the late samples in a burst, like a device
# catching up from its own buffer, up to this bound (beyond it, e.g. after a suspended process, it skips).
_MAX_CATCH_UP_S = 5.0


@dataclass
class SimCounters:
    samples: int = 0  # samples taken while streaming
    sent: int = 0  # samples handed to the link
    dropped: int = 0  # samples not sent by fault injection
    tx_overflows: int = 0  # frames lost because the host did not read (pty buffer full)
    corrupted: int = 0
    overruns: int = 0  # samples skipped because the simulation fell behind the wall clock
    commands: int = 0
    reboots: int = 0


class SimSkinFirmware:
    """The state and firmware of a simulated skin device (:class:`~drivers.sim.skin.SimulatedSkin` adds its links
    and fault injection).

    Parameters
    ----------
    force_source
        ``() -> (36, 3)`` module forces in newtons, skin frame; called once per sample in
        the device thread. Default :class:`ScriptedLoad`.
    seed
        Manufacturing variation of the optics (and the serial number).
    noise_counts
        Standard deviation of the Gaussian count noise per channel.
    drift_counts
        Amplitude of the slow offset drift (counts), a sinusoid of ``drift_period_s``.
    dead_modules
        Modules whose emitters are off (zero counts, module-fault status).
    rate_hz
        Sample rate at power-up; default from the link budget of the transport.
    clock_scale
        The device's time runs this many times faster than the wall clock: frames keep
        their device-time spacing but arrive that much faster (a time-compressed run).
    autostart
        Stream at power-up without waiting for a start command.
    factory_error
        The on-board force conversion is off the true optics by this relative amount
        (:class:`FactoryCalibration`, drawn from ``seed``): streamed forces are off, counts
        are those of the true optics. 0 (default): the exact inverse.
    """

    def __init__(
        self,
        force_source: ForceSource | None = None,
        *,
        seed: int = 0,
        noise_counts: float = 2.0,
        drift_counts: float = 0.0,
        drift_period_s: float = 600.0,
        dead_modules: tuple[int, ...] | list[int] = (),
        rate_hz: int | None = None,
        content: StreamContent = StreamContent.COUNTS,
        serial_number: int | None = None,
        noise_seed: int | None = None,
        clock_scale: float = 1.0,
        autostart: bool = True,
        baudrate: int = DEFAULT_BAUDRATE,
        can_bitrate: int = DEFAULT_CAN_BITRATE,
        factory_error: float = 0.0,
    ) -> None:
        if not (math.isfinite(clock_scale) and clock_scale > 0):
            raise ConfigError(f"clock_scale must be a finite number > 0, got {clock_scale!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        for name, value in (("noise_counts", noise_counts), ("drift_counts", drift_counts)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 counts, got {value!r}")
        if not (math.isfinite(drift_period_s) and drift_period_s > 0):
            raise ConfigError(f"drift_period_s must be a finite number > 0 s, got {drift_period_s!r}")
        if rate_hz is not None and not 1 <= rate_hz <= 2000:
            raise ConfigError(f"rate_hz must be in 1..2000 Hz, got {rate_hz!r}")
        if any(not 0 <= m < N_MODULES for m in dead_modules):
            raise ConfigError(f"dead modules must be in 0..{N_MODULES - 1}")
        self.force_source: ForceSource = force_source if force_source is not None else ScriptedLoad()
        self.seed = seed
        self.serial_number, self.model = device_identity(seed, serial_number)
        # What the firmware converts counts with: the optics' exact inverse, or a factory calibration off it.
        self.factory_error = check_factory_error(factory_error)
        self.factory_calibration: Any = self.model
        if factory_error:
            self.factory_calibration = FactoryCalibration.from_seed(self.model, seed, factory_error)
        self.noise_counts = noise_counts
        self.drift_counts = drift_counts
        self.drift_period_s = drift_period_s
        self.dead_modules = tuple(sorted(set(dead_modules)))
        self.clock_scale = clock_scale
        self.autostart = autostart
        self.baudrate = baudrate
        self.can_bitrate = can_bitrate
        self.counters = SimCounters()
        self._requested_rate = rate_hz
        self._power_up_content = content
        # The noise's seed: the device's own (its seed makes its identity and optics) unless given apart, so
        # that one simulated skin can be read in sessions of different seeds.
        noise = seed if noise_seed is None else noise_seed
        self._rng = np.random.default_rng(noise + 1)
        drift_rng = np.random.default_rng(noise + 2)
        self._drift_phase = drift_rng.uniform(0, 2 * np.pi, (N_MODULES, 4))
        self._dead_mask = np.zeros(N_MODULES, dtype=bool)
        self._dead_mask[list(self.dead_modules)] = True
        self._pty: PtyLink | None = None
        self._can: CanLink | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._corrupt = 0
        self._drop = 0
        self._error_frames = 0
        self._silent_until = 0.0  # wall time until which the device is unplugged / bus-off
        self._reboot_on_return = False
        self._unplugged = False
        self.error: BaseException | None = None  # why the device thread died, if it did
        self._power_up()

    # ------------------------------------------------------------------------------- state
    def _power_up(self) -> None:
        self.rate_hz = self._requested_rate or (DEFAULT_CAN_RATE_HZ if self._can is not None else DEFAULT_SERIAL_RATE_HZ)
        self.content = self._power_up_content
        self.streaming = self.autostart
        self.sequence = 0
        self._tick = 0
        self._anchor_wall = time.monotonic()
        self._anchor_device_us = 0

    def sample(self, device_time_s: float) -> tuple[np.ndarray, int, np.ndarray]:
        """Counts ``(36, 4)`` uint16, status bits and on-board forces ``(36, 3)`` N for the current load."""
        forces = np.asarray(self.force_source(), dtype=np.float64)
        if forces.shape != (N_MODULES, 3):
            raise DeviceError(f"force source returned shape {forces.shape}, expected ({N_MODULES}, 3)")
        counts = self.model.force_to_counts(forces, quantize=False)
        if self.drift_counts:
            counts = counts + self.drift_counts * np.sin(2 * np.pi * device_time_s / self.drift_period_s + self._drift_phase)
        if self.noise_counts:
            counts = counts + self._rng.normal(0.0, self.noise_counts, counts.shape)
        counts[self._dead_mask] = 0.0
        quantized = np.clip(np.rint(counts), 0, COUNTS_MAX).astype(np.uint16)
        status = 0
        if np.any((quantized == 0) | (quantized == COUNTS_MAX)):
            status |= STATUS_SATURATED
        if self._dead_mask.any():
            status |= STATUS_MODULE_FAULT
        onboard = self.factory_calibration.counts_to_force(quantized)
        onboard[self._dead_mask] = 0.0
        return quantized, status, onboard

    # -------------------------------------------------------------------------------- firmware
    def _run(self) -> None:
        try:
            self._firmware_loop()
        except Exception as exc:  # report, do not die silently: the host then sees a silent device
            log.exception("simulated skin died")
            self.error = exc

    def _period_wall(self) -> float:
        return 1.0 / (self.rate_hz * self.clock_scale)

    def _firmware_loop(self) -> None:
        overrun_pending = False
        while not self._stop.is_set():
            now = time.monotonic()
            if self._handle_power(now):
                continue
            deadline = self._anchor_wall + (self._tick + 1) * self._period_wall()
            self._service_commands(deadline - now)
            now = time.monotonic()
            if now < deadline:
                continue
            if now - deadline > _MAX_CATCH_UP_S:
                # The process was starved: a timer-driven MCU would not be, but a simulation can be. Skip ahead.
                skipped = int((now - deadline) / self._period_wall())
                self._tick += skipped
                if self.streaming:
                    self.sequence = (self.sequence + skipped) & 0xFFFF
                    self.counters.overruns += skipped
                    overrun_pending = True
            self._tick += 1
            if self.streaming:
                self._emit_sample(overrun_pending)
                overrun_pending = False

    def _handle_power(self, now: float) -> bool:
        """True while the device is unplugged or bus-off (nothing else happens)."""
        with self._lock:
            silent_until = self._silent_until
            errors, self._error_frames = self._error_frames, 0
        if errors and self._can is not None:
            for _ in range(errors):
                self._can.send_error_frame()
        if self._unplugged and self._pty is not None and self._pty.master is not None:
            self._pty.close()  # the tty vanishes: the host's reads fail
        if now < silent_until:
            self._stop.wait(min(silent_until - now, 0.01))
            return True
        if self._unplugged or self._reboot_on_return:
            with self._lock:
                self._unplugged = False
                reboot, self._reboot_on_return = self._reboot_on_return, False
            if reboot:
                if self._pty is not None and self._pty.master is None:
                    self._pty.open()
                self.counters.reboots += 1
                self._power_up()
                return True
        if silent_until:
            with self._lock:
                self._silent_until = 0.0
            # Bus-off recovery: resume on the sample timer, which kept running (and kept numbering samples).
            tick = int((now - self._anchor_wall) / self._period_wall())
            if self.streaming and tick > self._tick:
                self.sequence = (self.sequence + tick - self._tick) & 0xFFFF
            self._tick = max(tick, self._tick)
        return False

    def _emit_sample(self, overrun: bool) -> None:
        counters = self.counters
        counters.samples += 1
        device_time_us = self._anchor_device_us + int(round(self._tick * 1e6 / self.rate_hz))
        device_time_s = device_time_us * 1e-6
        sequence = self.sequence
        self.sequence = (sequence + 1) & 0xFFFF
        with self._lock:
            drop = self._drop > 0
            if drop:
                self._drop -= 1
            corrupt = self._corrupt > 0 and not drop
            if corrupt:
                self._corrupt -= 1
        if drop:
            counters.dropped += 1
            return
        counts, status, onboard = self.sample(device_time_s)
        if overrun:
            status |= STATUS_OVERRUN
        if self._pty is not None:
            frame = encode_sample(sequence, device_time_us, status, counts, onboard, self.content)
            if corrupt:
                frame = self._flip_bit(frame)
                counters.corrupted += 1
            overflowed = self._pty.overflowed
            if self._pty.write(frame):
                counters.sent += 1
            else:
                counters.tx_overflows += 1
            counters.tx_overflows += self._pty.overflowed - overflowed
        elif self._can is not None:
            faults = self._dead_mask.tolist()
            frames = encode_can_cycle(sequence, device_time_us, status, counts, faults)
            if corrupt:
                counters.corrupted += 1
                self._can.send_error_frame()  # a receiver flagged a bit error in the first frame; it is resent
            sent_all = True
            for arbitration_id, data in frames:
                sent_all &= self._can.send(arbitration_id, data)
            if sent_all:
                counters.sent += 1
            else:
                counters.tx_overflows += 1

    def _flip_bit(self, frame: bytes) -> bytes:
        corrupted = bytearray(frame)
        position = int(self._rng.integers(0, len(frame) - 1))  # never the delimiter
        corrupted[position] ^= 1 << int(self._rng.integers(0, 8))
        return bytes(corrupted)

    # ------------------------------------------------------------------------------- commands
    def _service_commands(self, timeout: float) -> None:
        if self._pty is not None:
            data = self._pty.wait_input(timeout)
            if data:
                for message in self._pty.decoder.feed(data):
                    if message.msg_type >= 0x80:
                        self._execute(message.msg_type, getattr(message, "payload", b""))
        elif self._can is not None:
            for data in self._can.commands(timeout):
                try:
                    command, payload = decode_can_command(data)
                except DeviceError:
                    continue
                self._execute(command, payload)
        else:
            self._stop.wait(max(timeout, 0.0))

    def _execute(self, command: int, payload: bytes) -> None:
        self.counters.commands += 1
        result = AckResult.OK
        if command == MessageType.START_STREAM and len(payload) == 1 and payload[0] in {int(c) for c in StreamContent}:
            content = StreamContent(payload[0])
            if self._can is not None and content != StreamContent.COUNTS:
                result = AckResult.BAD_ARGUMENT  # CAN carries counts only
            elif not self._link_carries(self.rate_hz, content):
                result = AckResult.BAD_ARGUMENT
            else:
                self.content = content
                if not self.streaming:
                    self._restart_timer()
                self.streaming = True
        elif command == MessageType.STOP_STREAM and not payload:
            self.streaming = False
        elif command == MessageType.SET_RATE and len(payload) == 2:
            rate = int.from_bytes(payload, "little")
            if not 1 <= rate <= 2000 or not self._link_carries(rate, self.content):
                result = AckResult.BAD_ARGUMENT
            elif rate != self.rate_hz:
                self.rate_hz = rate
                self._restart_timer()
        elif command == MessageType.IDENTIFY and not payload:
            self._send_identity()
            return
        elif command in (MessageType.START_STREAM, MessageType.SET_RATE, MessageType.STOP_STREAM):
            result = AckResult.BAD_ARGUMENT
        else:
            result = AckResult.UNKNOWN_COMMAND
        self._send_ack(command, result)

    def _restart_timer(self) -> None:
        # A new sample schedule from now on; the device clock itself stays continuous.
        self._anchor_device_us = self._now_us()
        self._anchor_wall = time.monotonic()
        self._tick = 0

    def _link_carries(self, rate_hz: int, content: StreamContent) -> bool:
        if self._can is not None:
            return can_bus_load(rate_hz, self.can_bitrate, worst_case=True) <= 1.0
        return rate_hz <= serial_max_rate_hz(self.baudrate, content)

    def _send_ack(self, command: int, result: int) -> None:
        if self._pty is not None:
            self._pty.write(encode_frame(int(MessageType.ACK), self.sequence, self._now_us(), bytes([command & 0xFF, result])))
        elif self._can is not None:
            self._can.send(CAN_RESPONSE_ID, encode_can_ack(command, result))

    def _send_identity(self) -> None:
        if self._pty is not None:
            payload = identity_payload(self.serial_number, FIRMWARE_VERSION, N_MODULES, 4, self.rate_hz, int(self.content))
            self._pty.write(encode_frame(int(MessageType.IDENTITY), self.sequence, self._now_us(), payload))
        elif self._can is not None:
            self._can.send(CAN_RESPONSE_ID, encode_can_identity(self.serial_number, FIRMWARE_VERSION))

    def _now_us(self) -> int:
        return self._anchor_device_us + int(round((time.monotonic() - self._anchor_wall) * self.clock_scale * 1e6))
