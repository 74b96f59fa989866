"""The skin over a serial link (USB-serial at 1 Mbaud, or any pyserial URL).

One reader thread owns the port: it reads whatever arrived, stamps it with the host
clock, hands it to the raw listeners and to the pure :class:`SerialStreamDecoder`, and
publishes the decoded samples. A read error is a lost link: the thread posts
:class:`~drivers.errors.DeviceDisconnected` to every consumer, closes the port and
reopens it with exponential back-off until the device is back (``counters.reconnects``).
A device that stays silent for ``timeout`` seconds while it should stream is reported
as :class:`~drivers.errors.DeviceTimeout` and sent the start command again.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
from typing import Any

import serial

from drivers.errors import (
    ConfigError,
    DeviceError,
    SkinDisconnected,
    SkinError,
    SkinNotConnected,
    SkinTimeout,
)
from drivers.skin.base import SkinIdentity
from drivers.skin.codec import SerialStreamDecoder, encode_frame, parse_ack, parse_identity
from drivers.skin.config import SerialSkinConfig
from drivers.skin.frames import AckResult, MessageType, Packet, SkinSample, StreamContent
from drivers.skin.stream import Backoff, StreamingSkin

log = logging.getLogger(__name__)

CONTENT_BY_NAME = {
    "counts": StreamContent.COUNTS,
    "forces": StreamContent.FORCES,
    "counts+forces": StreamContent.COUNTS_FORCES,
}
_READ_TIMEOUT_S = 0.02  # pyserial read timeout: bounds how late a close() or watchdog check is noticed


class _Pending:
    """A command waiting for its answer from the reader thread."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.packet: Packet | None = None


def _read_available(port: Any) -> bytes:
    """Whatever the port holds, waiting up to the read timeout for the first byte.

    On a POSIX port: one ``select`` and one ``os.read`` of everything buffered. pyserial's
    ``read(port.in_waiting or 1)`` costs an ioctl, two selects and two reads per frame;
    every one of those calls gives up the interpreter lock, and in a process that also
    computes (a controller, a simulation) each hand-over back costs that thread a
    context switch, so the reader keeps them to two per wake.
    """
    fd = getattr(port, "fd", None)
    # A port class with a read of its own (spy:// logs what it reads) is read through it.
    if os.name != "posix" or not isinstance(fd, int) or type(port).read is not serial.Serial.read:
        return bytes(port.read(port.in_waiting or 1))
    readable, _, _ = select.select([fd], [], [], _READ_TIMEOUT_S)
    if not readable:
        return b""
    try:
        data = os.read(fd, 65536)
    except BlockingIOError:
        return b""
    if not data:  # readable but empty: the other end is gone (pyserial reports it the same way)
        raise serial.SerialException("device reports readiness to read but returned no data (device disconnected?)")
    return data


class SerialSkin(StreamingSkin):
    """A :class:`~drivers.skin.base.Skin` on ``serial.serial_for_url(config.url)``."""

    def __init__(self, config: SerialSkinConfig) -> None:
        if config.content not in CONTENT_BY_NAME:
            raise ConfigError(f"unknown stream content {config.content!r}")
        if not config.url:
            raise ConfigError("a serial skin needs a url (tty path, socket://, loop://, hwgrep://)")
        super().__init__(config.timeout)
        self.config = config
        self._url = config.url or ""
        self._port: Any = None
        self._write_lock = threading.Lock()
        self._decoder = SerialStreamDecoder()
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self._host_sequence = 0
        self._thread: threading.Thread | None = None
        self._identity: SkinIdentity | None = None
        self._backoff = Backoff(config.backoff_initial, config.backoff_max)

    @property
    def url(self) -> str:
        return self._url

    # ------------------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        if self._connected:
            return
        self._fatal = None
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SkinNotConnected(f"cannot open skin port {self._url}: {exc}") from exc
        self._stop.clear()
        self._connected = True
        self._thread = threading.Thread(target=self._supervise, name=f"skin-serial {self._url}", daemon=True)
        self._thread.start()
        try:
            self._start_streaming(wait=self.config.handshake)
        except DeviceError:
            self.close()
            raise

    def close(self) -> None:
        if not self._connected and self._thread is None:
            return
        stop_streaming = (lambda: self._send(MessageType.STOP_STREAM)) if self._port is not None else None
        self._shut_down_link(self._thread, stop_streaming, self._close_port)
        self._thread = None

    def identify(self) -> SkinIdentity:
        """Ask the device for its identity (serial number, firmware, module count); ``DeviceTimeout`` if it does not answer."""
        self._require_connected()
        packet = self._request(MessageType.IDENTIFY, b"", MessageType.IDENTITY)
        info = parse_identity(packet.payload)
        self._identity = SkinIdentity(info.serial_number_text, info.firmware_text, info.n_modules)
        return self._identity

    # ------------------------------------------------------------------------------- commands
    def _start_streaming(self, wait: bool) -> None:
        content = CONTENT_BY_NAME[self.config.content]
        if self.config.rate_hz is not None:
            self._command(MessageType.SET_RATE, int(self.config.rate_hz).to_bytes(2, "little"), wait)
        self._command(MessageType.START_STREAM, bytes([int(content)]), wait)

    def _command(self, msg_type: MessageType, payload: bytes, wait: bool) -> None:
        if not wait:
            self._send(msg_type, payload)
            return
        packet = self._request(msg_type, payload, MessageType.ACK, key=int(msg_type))
        command, result = parse_ack(packet.payload)
        if result == AckResult.BAD_ARGUMENT:
            raise ConfigError(f"skin rejected {msg_type.name} {payload.hex()} (argument out of range for its link)")
        if result != AckResult.OK:
            raise SkinError(f"skin answered {msg_type.name} with result {result}")

    def _request(self, msg_type: MessageType, payload: bytes, answer: MessageType, key: int | None = None) -> Packet:
        slot_key = int(answer) << 8 | (key if key is not None else 0)
        pending = _Pending()
        with self._pending_lock:
            self._pending[slot_key] = pending
        try:
            self._send(msg_type, payload)
            if not pending.event.wait(self.config.timeout):
                raise SkinTimeout(f"skin did not answer {msg_type.name} within {self.config.timeout} s")
        finally:
            with self._pending_lock:
                self._pending.pop(slot_key, None)
        assert pending.packet is not None
        return pending.packet

    def _send(self, msg_type: MessageType, payload: bytes = b"") -> None:
        with self._write_lock:
            port = self._port
            if port is None:
                raise SkinDisconnected("skin link is down")
            self._host_sequence = (self._host_sequence + 1) & 0xFFFF
            frame = encode_frame(int(msg_type), self._host_sequence, 0, payload)
            try:
                port.write(frame)
            except (serial.SerialException, OSError) as exc:
                raise SkinDisconnected(f"skin write failed: {exc}") from exc

    def _answer(self, packet: Packet) -> None:
        if packet.msg_type == MessageType.ACK:
            key = int(MessageType.ACK) << 8 | packet.payload[0]
        else:
            key = packet.msg_type << 8
        with self._pending_lock:
            pending = self._pending.get(key)
        if pending is not None:
            pending.packet = packet
            pending.event.set()
        elif packet.msg_type == MessageType.ACK and parse_ack(packet.payload)[1] != AckResult.OK:
            self._post_error(SkinError(f"skin rejected command 0x{packet.payload[0]:02X}"))

    # ---------------------------------------------------------------------------- reader thread
    def _open_port(self) -> Any:
        return serial.serial_for_url(
            self._url, baudrate=self.config.baudrate, timeout=_READ_TIMEOUT_S, write_timeout=self.config.timeout,
            exclusive=True if os.name == "posix" else None,
        )

    def _close_port(self) -> None:
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _supervise(self) -> None:
        try:
            self._read_loop()
        except Exception as exc:  # a bug in decoding: report the reader's death instead of dying silently
            log.exception("skin reader thread died")
            self._post_fatal(SkinError(f"skin reader thread died: {exc!r}"))

    def _read_loop(self) -> None:
        last_frame = time.monotonic()
        silent = False
        next_restart = 0.0
        while not self._stop.is_set():
            port = self._port
            if port is None:
                if not self._reopen():
                    continue
                last_frame = time.monotonic()
                silent = False
                continue
            try:
                chunk = _read_available(port)
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial's posix read after a concurrent close; treated as a lost link.
                if self._stop.is_set():
                    break
                self._link_lost(f"skin link lost on {self._url}: {exc}")
                continue
            now = time.monotonic()
            if chunk:
                host_time_ns = time.monotonic_ns()
                if self._consume(host_time_ns, chunk):
                    last_frame = now
                    if silent:
                        silent = False
                        self._counters.reconnects += 1
                        self._backoff.reset()
                continue
            if now - last_frame > self.config.timeout:
                if not silent:
                    silent = True
                    self._post_error(SkinTimeout(f"skin silent for {self.config.timeout} s on {self._url}"))
                if now >= next_restart:
                    # A device that rebooted behind a USB-serial adapter does not stream until told to.
                    next_restart = now + self._backoff.next()
                    try:
                        self._start_streaming(wait=False)
                    except DeviceError:
                        pass

    def _consume(self, host_time_ns: int, chunk: bytes) -> bool:
        self._emit_raw(host_time_ns, chunk)
        got_sample = False
        for message in self._decoder.feed(chunk):
            if isinstance(message, SkinSample):
                self._publish(message, host_time_ns)
                got_sample = True
            elif message.msg_type < 0x80:
                self._answer(message)
            else:
                self._count_extra("host_frames_echoed")  # e.g. loop:// reflects our own commands
        self._sync_counters()
        return got_sample

    def _sync_counters(self) -> None:
        decoder = self._decoder.counters
        counters = self._counters
        counters.crc_errors = decoder.crc_errors
        counters.resyncs = decoder.resyncs
        counters.sequence_gaps = decoder.sequence_gaps
        counters.extra["malformed"] = decoder.malformed
        counters.extra["sequence_resets"] = decoder.sequence_resets
        counters.extra["bytes"] = decoder.bytes

    def _link_lost(self, reason: str) -> None:
        self._close_port()
        self._decoder.reset()
        self._post_error(SkinDisconnected(reason))

    def _reopen(self) -> bool:
        if self._stop.wait(self._backoff.next()):
            return False
        try:
            port = self._open_port()
        except (serial.SerialException, OSError, ValueError):
            return False
        with self._write_lock:
            self._port = port
        self._counters.reconnects += 1
        self._backoff.reset()
        try:
            self._start_streaming(wait=False)
        except DeviceError:
            return False
        return True
