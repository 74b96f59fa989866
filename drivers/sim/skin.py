"""The simulated skin: a device that speaks the skin's wire protocol over a pseudo-terminal or a CAN bus.

Module forces come from a force source (the simulated arm's contact model, or
:class:`~drivers.sim.skin_forces.ScriptedLoad`); the optoelectronic model (:mod:`drivers.skin.optics`) turns
them into counts, with per-channel Gaussian noise, a slow sinusoidal drift of the
offsets (a thermal cycle) and optional dead modules (emitters off: zero counts and
the module-fault status bit). The device firmware is modelled: a sample timer at the
configured rate, start/stop/rate/identify commands with acknowledgements, rates
checked against the link budget, an on-board ("factory") calibration for the forces
payload (the optics' own inverse, or off it by ``factory_error``:
:class:`~drivers.sim.skin_forces.FactoryCalibration`), and a reboot after a power loss
(:mod:`drivers.sim.skin_firmware`). :class:`~drivers.sim.skin_forces.ReportedForces` maps true
module forces to the forces the device streams for them, without noise (what a simulated arm's
skin stops should see).

Serial: :meth:`SimulatedSkin.start_pty` opens a pseudo-terminal and returns a stable
path (a symlink to the slave tty, re-pointed when the device comes back after a
simulated unplug, as udev's ``/dev/serial/by-id`` links are) that the serial driver
opens like a real port. CAN: :meth:`SimulatedSkin.start_can` uses separate TX and RX
python-can bus objects (the ``virtual`` interface by default, so the reader must live
in the same process).

The serial link buffers what a USB-serial stack would (the pty plus a queue, about
68 KB in all, see :mod:`drivers.sim.skin_links`); when a host does not read, the oldest queued
frames are dropped (``counters.tx_overflows``), so a host that opens the port late
starts on a contiguous stream, after one partial frame.

Not modelled: the serial line's baud rate (a pty moves bytes as fast as the host reads
them; rates are still checked against the configured link), CAN arbitration, bit
timing and automatic bus-off recovery timing, USB latency, elastomer hysteresis.
Fault injection: :meth:`corrupt_next`, :meth:`drop_next`, :meth:`disconnect` /
:meth:`reconnect`, :meth:`inject_error_frames`, :meth:`bus_off`.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from drivers.errors import ConfigError, DeviceError, DeviceNotConnected
from drivers.sim.skin_firmware import SimSkinFirmware
from drivers.sim.skin_forces import ReportedForces
from drivers.sim.skin_links import CanLink, PtyLink
from drivers.skin.frames import can_bus_load, serial_max_rate_hz


class SimulatedSkin(SimSkinFirmware):
    """A simulated skin device (production code: the real drivers read it through the real wire).

    The parameters are those of :class:`~drivers.sim.skin_firmware.SimSkinFirmware`.
    """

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
        self._pty = PtyLink()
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

        self._can = CanLink(interface, channel, self.can_bitrate)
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

    def reported_forces(self, true_forces: np.ndarray) -> np.ndarray:
        """The forces ``(36, 3)`` N this device streams for module forces ``true_forces`` (36, 3) N, without noise or drift."""
        if self._reported is None:
            self._reported = ReportedForces(self.seed, factory_error=self.factory_error, serial_number=self.serial_number,
                                            dead_modules=self.dead_modules)
        return self._reported(true_forces)

    _reported: ReportedForces | None = None
