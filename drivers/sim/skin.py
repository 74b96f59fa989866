"""The simulated skin: a device that speaks the skin's wire protocol over a pseudo-terminal or a CAN bus.

Module forces come from a force source (the simulated arm's contact model, or
:class:`ScriptedLoad`); the optoelectronic model (:mod:`drivers.skin.optics`) turns
them into counts, with per-channel Gaussian noise, a slow sinusoidal drift of the
offsets (a thermal cycle) and optional dead modules (emitters off: zero counts and
the module-fault status bit). The device firmware is modelled: a sample timer at the
configured rate, start/stop/rate/identify commands with acknowledgements, rates
checked against the link budget, an on-board ("factory") calibration for the forces
payload (the optics' own inverse, or off it by ``factory_error``: :class:`FactoryCalibration`),
and a reboot after a power loss. :class:`ReportedForces` maps true module forces to the forces
the device streams for them, without noise (what a simulated arm's skin stops should see).

Serial: :meth:`SimulatedSkin.start_pty` opens a pseudo-terminal and returns a stable
path (a symlink to the slave tty, re-pointed when the device comes back after a
simulated unplug, as udev's ``/dev/serial/by-id`` links are) that the serial driver
opens like a real port. CAN: :meth:`SimulatedSkin.start_can` uses separate TX and RX
python-can bus objects (the ``virtual`` interface by default, so the reader must live
in the same process).

The serial link buffers what a USB-serial stack would (the pty plus a queue, about
68 KB in all, see ``_LINK_QUEUE_BYTES``); when a host does not read, the oldest queued
frames are dropped (``counters.tx_overflows``), so a host that opens the port late
starts on a contiguous stream, after one partial frame.

Not modelled: the serial line's baud rate (a pty moves bytes as fast as the host reads
them; rates are still checked against the configured link), CAN arbitration, bit
timing and automatic bus-off recovery timing, USB latency, elastomer hysteresis.
Fault injection: :meth:`corrupt_next`, :meth:`drop_next`, :meth:`disconnect` /
:meth:`reconnect`, :meth:`inject_error_frames`, :meth:`bus_off`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import ConfigError, DeviceError, DeviceNotConnected
from drivers.skin.base import COUNTS_MAX, N_MODULES, nominal_module_positions
from drivers.skin.codec import (
    CAN_COMMAND_ID,
    CAN_RESPONSE_ID,
    DEFAULT_BAUDRATE,
    DEFAULT_CAN_BITRATE,
    DEFAULT_CAN_RATE_HZ,
    DEFAULT_SERIAL_RATE_HZ,
    STATUS_MODULE_FAULT,
    STATUS_OVERRUN,
    STATUS_SATURATED,
    AckResult,
    MessageType,
    SerialStreamDecoder,
    StreamContent,
    can_bus_load,
    decode_can_command,
    encode_can_ack,
    encode_can_cycle,
    encode_can_identity,
    encode_frame,
    encode_sample,
    format_serial_number,
    identity_payload,
    serial_max_rate_hz,
)
from drivers.skin.optics import FULL_SCALE_NORMAL_N, FULL_SCALE_SHEAR_N, OptoelectronicModel

if TYPE_CHECKING:
    from drivers.skin.stream import StreamingSkin

log = logging.getLogger(__name__)

ForceSource = Callable[[], np.ndarray]
FIRMWARE_VERSION = (1, 0, 0)
# Wall-clock lag beyond which the firmware skips samples (and flags an overrun). A timer-driven MCU never lags;
# the simulation can when its process is starved, and then sends the late samples in a burst, like a device
# catching up from its own buffer, up to this bound (beyond it, e.g. after a suspended process, it skips).
_MAX_CATCH_UP_S = 5.0
# Host-side buffering of a USB-serial adapter's stream in the kernel (64 KiB tty flip buffers + 4 KiB line
# discipline) minus what a pty itself holds (about 20 KiB): the simulated link queues this much more, so the
# pty tolerates the same host stalls as the real link before bytes are lost.
_LINK_QUEUE_BYTES = 48 * 1024


class ScriptedLoad:
    """A force source: a contact patch that presses, travels across the skin and releases, in a loop.

    The patch is a Gaussian pressure distribution of ``radius_m`` centred on a point
    moving on a circle of ``orbit_m`` around the skin centre; its total normal load
    rises and falls as ``peak_N * sin^2(pi t / period_s)``, with a tangential drag of
    ``drag`` times the normal load along the direction of motion. Forces are in the
    skin frame (pressing is -z). Time from ``clock`` (seconds).
    """

    def __init__(self, peak_N: float = 8.0, period_s: float = 2.0, radius_m: float = 0.008, orbit_m: float = 0.012,
                 drag: float = 0.1, clock: Callable[[], float] = time.monotonic) -> None:
        self.peak_N = peak_N
        self.period_s = period_s
        self.radius_m = radius_m
        self.orbit_m = orbit_m
        self.drag = drag
        self.clock = clock
        self._t0 = clock()
        self._positions = nominal_module_positions()[:, :2]

    def __call__(self) -> np.ndarray:
        t = self.clock() - self._t0
        phase = 2.0 * np.pi * t / (4.0 * self.period_s)
        centre = self.orbit_m * np.array([np.cos(phase), np.sin(phase)])
        heading = np.array([-np.sin(phase), np.cos(phase)])
        load = self.peak_N * np.sin(np.pi * t / self.period_s) ** 2
        weights = np.exp(-np.sum((self._positions - centre) ** 2, axis=1) / (2.0 * self.radius_m**2))
        normal = load * weights / max(weights.sum(), 1e-12)
        normal = np.minimum(normal, FULL_SCALE_NORMAL_N)
        forces = np.zeros((N_MODULES, 3))
        forces[:, 2] = -normal
        forces[:, :2] = self.drag * normal[:, None] * heading[None, :]
        return forces


def no_load() -> np.ndarray:
    """A force source with nothing touching the skin."""
    return np.zeros((N_MODULES, 3))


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


class _PtyLink:
    """The device end of a pseudo-terminal, published under a stable symlink."""

    def __init__(self) -> None:
        self._dir = tempfile.mkdtemp(prefix="vtac-skin-")
        self.path = os.path.join(self._dir, "tty")
        self.master: int | None = None
        self._slave: int | None = None
        self.decoder = SerialStreamDecoder()
        self._queue: deque[bytes] = deque()
        self._queued = 0
        self._head_partial = False  # the first queued entry is the rest of a frame already partly sent
        self.overflowed = 0  # frames dropped because the link's buffers were full

    def open(self) -> None:
        master, slave = os.openpty()
        # Raw mode before anybody opens the slave: no echo of the host's commands, no newline translation.
        tty.setraw(slave)
        os.set_blocking(master, False)
        temporary = self.path + ".new"
        if os.path.lexists(temporary):
            os.unlink(temporary)
        os.symlink(os.ttyname(slave), temporary)
        os.replace(temporary, self.path)
        self.master, self._slave = master, slave
        self.decoder.reset()
        self._queue.clear()
        self._queued = 0
        self._head_partial = False

    def close(self) -> None:
        if os.path.lexists(self.path):
            os.unlink(self.path)
        for fd in (self.master, self._slave):
            if fd is not None:
                os.close(fd)
        self.master = self._slave = None

    def remove(self) -> None:
        self.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def write(self, data: bytes) -> bool:
        """Send ``data`` (one frame) to the host, queueing what the pty does not take yet.

        When the queue is full the oldest queued whole frames are dropped (counted in
        ``overflowed``): the queue always holds the most recent stretch of the stream, so
        a host that opens the port late starts on a contiguous stream.
        """
        if self.master is None:
            return False
        self.flush()
        if not self._queue:
            try:
                written = os.write(self.master, data)
            except BlockingIOError:
                written = 0
            except OSError:
                return False
            if written == len(data):
                return True
            data = data[written:]
            self._head_partial = written > 0
        self._queue.append(data)
        self._queued += len(data)
        while self._queued > _LINK_QUEUE_BYTES and len(self._queue) > 1:
            index = 1 if self._head_partial else 0
            self._queued -= len(self._queue[index])
            del self._queue[index]
            self.overflowed += 1
        return True

    def flush(self) -> None:
        """Move queued bytes into the pty as far as it takes them."""
        while self._queue and self.master is not None:
            head = self._queue[0]
            try:
                written = os.write(self.master, head)
            except (BlockingIOError, OSError):
                return
            self._queued -= written
            if written < len(head):
                self._queue[0] = head[written:]
                self._head_partial = self._head_partial or written > 0
                return
            self._queue.popleft()
            self._head_partial = False

    def wait_input(self, timeout: float) -> bytes:
        """Wait up to ``timeout`` s for host bytes, flushing queued output whenever the pty can take it."""
        if self.master is None:
            time.sleep(max(timeout, 0.0))
            return b""
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = max(deadline - time.monotonic(), 0.0)
            readable, writable, _ = select.select([self.master], [self.master] if self._queue else [], [], remaining)
            if writable:
                self.flush()
            if readable:
                try:
                    return os.read(self.master, 4096)
                except (BlockingIOError, OSError):
                    # EIO: nobody has the slave open besides us; nothing to read.
                    return b""
            if remaining <= 0 or not (readable or writable):
                return b""


class _CanLink:
    """Separate TX and RX python-can buses on one channel."""

    def __init__(self, interface: str, channel: str, bitrate: int) -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.tx: Any = None
        self.rx: Any = None

    def open(self) -> None:
        import can

        self.tx = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        self.rx = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)

    def close(self) -> None:
        for bus in (self.tx, self.rx):
            if bus is not None:
                bus.shutdown()
        self.tx = self.rx = None

    def send(self, arbitration_id: int, data: bytes) -> bool:
        import can

        if self.tx is None:
            return False
        try:
            self.tx.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        except can.CanError:
            return False
        return True

    def send_error_frame(self) -> None:
        import can

        if self.tx is not None:
            self.tx.send(can.Message(is_error_frame=True, is_extended_id=False))

    def commands(self, timeout: float) -> list[bytes]:
        """Command frames addressed to the skin, waiting at most ``timeout`` s for the first frame."""
        if self.rx is None:
            time.sleep(max(timeout, 0.0))
            return []
        out = []
        message = self.rx.recv(max(timeout, 0.0))
        while message is not None:
            if message.arbitration_id == CAN_COMMAND_ID and not message.is_error_frame and not message.is_extended_id:
                out.append(bytes(message.data))
            message = self.rx.recv(0.0)
        return out


class SimulatedSkin:
    """A simulated skin device (production code: the real drivers read it through the real wire).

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
        self.factory_error = _check_factory_error(factory_error)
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
        self._pty: _PtyLink | None = None
        self._can: _CanLink | None = None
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

    @property
    def tty_path(self) -> str | None:
        return self._pty.path if self._pty is not None else None

    @property
    def transport(self) -> str | None:
        return "pty" if self._pty is not None else "can" if self._can is not None else None

    # ------------------------------------------------------------------------------ lifecycle
    def start_pty(self) -> str:
        """Power the device up on a new pseudo-terminal; returns the path to open (stable across reconnects)."""
        if self._thread is not None:
            raise DeviceError("simulated skin already running")
        self._pty = _PtyLink()
        self._pty.open()
        self._power_up()
        self._check_power_up_rate()
        self._start_thread()
        return self._pty.path

    def start_can(self, channel: str, interface: str = "virtual") -> str:
        """Power the device up on a CAN channel (python-can ``interface``); returns the channel."""
        if self._thread is not None:
            raise DeviceError("simulated skin already running")
        import can

        self._can = _CanLink(interface, channel, self.can_bitrate)
        try:
            self._can.open()
        except (can.CanError, OSError, ValueError) as exc:  # unknown interface, missing channel, bad bitrate
            self._can.close()
            self._can = None
            raise DeviceNotConnected(f"cannot open CAN {interface}:{channel}: {exc}") from exc
        self._power_up()
        self._check_power_up_rate()
        self._start_thread()
        return channel

    def _check_power_up_rate(self) -> None:
        """Refuse a power-up rate the link cannot carry (a rate command gets a NACK; a power-up has no one to answer)."""
        if self._link_carries(self.rate_hz, self.content):
            return
        if self._can is not None:
            link, maximum = f"a {self.can_bitrate} bit/s CAN bus", 1.0 / can_bus_load(1.0, self.can_bitrate, worst_case=True)
        else:
            link, maximum = f"a {self.baudrate} baud serial link", serial_max_rate_hz(self.baudrate, self.content)
        self.close()
        raise ConfigError(f"{self.rate_hz} Hz is more than {link} carries ({int(maximum)} Hz at most)")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._pty is not None:
            self._pty.remove()
            self._pty = None
        if self._can is not None:
            self._can.close()
            self._can = None

    def __enter__(self) -> SimulatedSkin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start_thread(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="simulated-skin", daemon=True)
        self._thread.start()

    # -------------------------------------------------------------------------- fault injection
    def corrupt_next(self, n: int = 1) -> None:
        """Serial: flip one bit in each of the next ``n`` frames. CAN: the next ``n`` cycles each meet a bit error
        (an error frame on the bus, then the controller's automatic retransmission)."""
        with self._lock:
            self._corrupt += n

    def drop_next(self, n: int = 1) -> None:
        """Do not send the next ``n`` samples (their sequence numbers are used up: the host sees a gap)."""
        with self._lock:
            self._drop += n

    def disconnect(self, duration_s: float | None = None) -> None:
        """Unplug: the pty disappears (reads fail on the host), CAN goes silent; the device loses power.

        It comes back after ``duration_s`` wall seconds, or on :meth:`reconnect`, and reboots.
        """
        with self._lock:
            self._unplugged = True
            self._reboot_on_return = True
            self._silent_until = float("inf") if duration_s is None else time.monotonic() + duration_s

    def reconnect(self) -> None:
        """Plug the device back in now."""
        with self._lock:
            self._silent_until = 0.0

    def inject_error_frames(self, n: int = 1) -> None:
        """CAN: put ``n`` error frames on the bus (samples are unaffected)."""
        with self._lock:
            self._error_frames += n

    def bus_off(self, duration_s: float) -> None:
        """CAN: the device's controller goes bus-off (after a burst of error frames) for ``duration_s`` wall seconds,
        then recovers and resumes streaming; its sequence keeps counting, so the host sees the gap."""
        with self._lock:
            self._error_frames += 16
            self._silent_until = time.monotonic() + duration_s
            self._reboot_on_return = False

    # ----------------------------------------------------------------------------- sampling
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

    def reported_forces(self, true_forces: np.ndarray) -> np.ndarray:
        """The forces ``(36, 3)`` N this device streams for module forces ``true_forces`` (36, 3) N, without noise or drift."""
        if self._reported is None:
            self._reported = ReportedForces(self.seed, factory_error=self.factory_error, serial_number=self.serial_number,
                                            dead_modules=self.dead_modules)
        return self._reported(true_forces)

    _reported: ReportedForces | None = None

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


def device_identity(seed: int, serial_number: int | None = None) -> tuple[int, OptoelectronicModel]:
    """A simulated device's serial number (default: from its seed) and its optics, which follow from both."""
    number = serial_number if serial_number is not None else 0x5C000000 + (seed & 0xFFFFFF)
    return number, OptoelectronicModel.from_seed(seed, serial_number=format_serial_number(number))


def _check_factory_error(value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and 0 <= value < 0.5):
        raise ConfigError(f"factory_error must be a relative error in [0, 0.5), got {value!r}")
    return float(value)


class FactoryCalibration:
    """A simulated device's on-board force conversion, off its true optics by a per-module gain and crosstalk error.

    ``F = (I + E_m) F_optics(counts)``: the optics' exact inverse (:meth:`OptoelectronicModel.counts_to_force`)
    followed by a 3 x 3 matrix per module whose error entries ``E_m`` are uniform within +- ``error``.
    Over modules and load directions the relative force error is then ``error`` rms
    (``E|E F|^2 = 3 (error^2 / 3) |F|^2``): the conversion a factory calibrated once, before the
    elastomer and the emitters aged. Drawn from the device seed (same seed and error, same matrices).
    A :class:`~drivers.skin.base.ForceCalibration`.
    """

    def __init__(self, model: OptoelectronicModel, gains: np.ndarray) -> None:
        gains = np.asarray(gains, dtype=np.float64)
        if gains.shape != (N_MODULES, 3, 3):
            raise ConfigError(f"factory gains must be ({N_MODULES}, 3, 3), got {gains.shape}")
        self.model = model
        self.gains = gains

    @classmethod
    def from_seed(cls, model: OptoelectronicModel, seed: int, error: float) -> FactoryCalibration:
        rng = np.random.default_rng([int(seed), _FACTORY_STREAM])
        return cls(model, np.eye(3) + rng.uniform(-error, error, (N_MODULES, 3, 3)))

    @property
    def serial_number(self) -> str:
        return self.model.serial_number

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        forces = self.model.counts_to_force(counts)
        return np.einsum("mij,...mj->...mi", self.gains, forces)


_FULL_SCALE = np.array([FULL_SCALE_SHEAR_N, FULL_SCALE_SHEAR_N, FULL_SCALE_NORMAL_N])  # per module: no channel clips inside
_FACTORY_STREAM = 0xFAC  # the factory error's random stream of a device seed (its optics use the seed itself)


class ReportedForces:
    """True module forces -> the forces a simulated device streams for them, without noise or drift.

    ``(36, 3)`` N skin frame in, ``(36, 3)`` N skin frame out: the true optics' counts (clipped as
    by the ADC; rounded too with ``quantize``) converted by the device's on-board calibration (its
    optics' inverse, or :class:`FactoryCalibration` with ``factory_error``); dead modules report
    zero. Inside the optics' full scale (10 N normal, 3 N shear per module) no channel clips and the
    inverse is exact, so without ``quantize`` this is the factory gains applied to the forces (a few
    microseconds); beyond it the counts are computed. The rounding ``quantize`` adds is 0.3 count
    rms, well below the device's count noise (2 counts by default).

    A plain object (picklable): the ``stop_forces`` of :class:`~drivers.sim.arm.SimArm`, so that an
    unpaced arm stops its presses on the forces the skin will report rather than on its own pad
    forces. The arguments are the device's (:class:`SimulatedSkin`): :meth:`from_options` takes the
    keyword arguments a ``SimulatedSkin`` or ``SkinProcess`` was built with.
    """

    def __init__(self, seed: int = 0, *, factory_error: float = 0.0, serial_number: int | None = None,
                 dead_modules: tuple[int, ...] | list[int] = (), quantize: bool = False) -> None:
        factory_error = _check_factory_error(factory_error)
        _, self.model = device_identity(int(seed), serial_number)
        self.calibration: FactoryCalibration | OptoelectronicModel = self.model
        self.gains: np.ndarray | None = None
        if factory_error:
            self.calibration = FactoryCalibration.from_seed(self.model, seed, factory_error)
            self.gains = self.calibration.gains
        self.quantize = bool(quantize)
        self.dead = np.zeros(N_MODULES, dtype=bool)
        self.dead[list(dead_modules)] = True
        self._any_dead = bool(self.dead.any())
        # The per-module gains as one block-diagonal (108, 108) matrix: one matrix-vector product is
        # cheaper than any batched 3 x 3 product numpy has for 36 modules.
        self._block: np.ndarray | None = None
        if self.gains is not None:
            self._block = np.zeros((3 * N_MODULES, 3 * N_MODULES))
            for m in range(N_MODULES):
                self._block[3 * m:3 * m + 3, 3 * m:3 * m + 3] = self.gains[m]

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> ReportedForces:
        """For the device built with ``SimulatedSkin(**options)`` (other keys are ignored)."""
        return cls(int(options.get("seed", 0)), factory_error=float(options.get("factory_error", 0.0)),
                   serial_number=options.get("serial_number"), dead_modules=tuple(options.get("dead_modules", ())))

    def __call__(self, true_forces: np.ndarray) -> np.ndarray:
        forces = np.asarray(true_forces, dtype=np.float64)
        if forces.shape != (N_MODULES, 3):
            raise ConfigError(f"module forces must be ({N_MODULES}, 3), got {forces.shape}")
        if not self.quantize and np.count_nonzero(np.abs(forces) >= _FULL_SCALE) == 0:
            out = forces.copy() if self._block is None else (self._block @ forces.reshape(-1)).reshape(N_MODULES, 3)
            if self._any_dead:
                out[self.dead] = 0.0
            return out
        return self.through_counts(forces)

    def through_counts(self, true_forces: np.ndarray) -> np.ndarray:
        """The full path: counts of the true optics (rounded with ``quantize``), clipped, converted on board."""
        counts = self.model.force_to_counts(true_forces, quantize=False)
        counts[self.dead] = 0.0
        if self.quantize:
            np.rint(counts, out=counts)
        np.clip(counts, 0, COUNTS_MAX, out=counts)
        forces = np.asarray(self.calibration.counts_to_force(counts), dtype=np.float64)
        forces[self.dead] = 0.0
        return forces


@contextlib.contextmanager
def open_simulated_skin(
    force_source: ForceSource | None = None,
    *,
    transport: str = "pty",
    process: bool = False,
    link: dict[str, Any] | None = None,
    **device_options: Any,
) -> Iterator[tuple[StreamingSkin, Any]]:
    """A simulated skin device started on a pty (or a virtual CAN channel), read by the host's real driver.

    Yields ``(skin, device)``: the connected driver (:class:`~drivers.skin.serial_skin.SerialSkin` or
    :class:`~drivers.skin.can_skin.CanSkin`, which know nothing of the simulator) and the device, for
    fault injection and its truth (``device.model``). ``process`` runs the device in a child process
    (:class:`~drivers.sim.skin_process.SkinProcess`; forces from a ``ForceBoard`` or its scripted load).
    ``link``: :class:`~drivers.skin.config.SkinConfig` fields for the driver; ``device_options``:
    :class:`SimulatedSkin` arguments. Both are closed on exit, the driver first.
    """
    from drivers.skin.config import CanSkinConfig, SerialSkinConfig, SkinConfig, make_skin

    options = {"timeout": 2.0, **(link or {})}  # generous: the simulation shares a possibly loaded host
    if process:
        from drivers.sim.skin_process import SkinProcess

        if transport != "pty":
            raise ConfigError("a simulated skin in its own process speaks over a pty only")
        device: Any = SkinProcess(force_source, **device_options)  # type: ignore[arg-type]
    else:
        device = SimulatedSkin(force_source, **device_options)
    with contextlib.ExitStack() as stack:
        stack.callback(device.close)
        if transport == "pty":
            config: SkinConfig = SerialSkinConfig(url=device.start_pty(), **options)
        elif transport == "can":
            channel = options.pop("channel", None) or f"vtac-sim-skin-{id(device):x}"
            device.start_can(channel, "virtual")
            content = options.pop("content", "counts")
            config = CanSkinConfig(interface="virtual", channel=channel, **options)
        else:
            raise ConfigError(f"unknown simulated skin transport {transport!r} (pty or can)")
        skin = make_skin(config)
        if transport == "can" and content != "counts":
            # CAN carries counts only: forces come from the skin's factory calibration on the host.
            skin.set_calibration(device.factory_calibration)
        skin.connect()
        stack.callback(skin.close)
        yield skin, device
