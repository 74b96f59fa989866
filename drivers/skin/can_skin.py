"""The skin on a CAN bus (classic frames, 1 Mbit/s, 11-bit identifiers) through python-can.

The bus is opened as ``can.Bus(interface=..., channel=..., bitrate=..., context=...)``. python-can
fills every key not given (:func:`can.util.load_config`), first found wins: the
``CAN_INTERFACE_<context>``/``CAN_CHANNEL_<context>``/``CAN_BITRATE_<context>`` variables and the
JSON of ``CAN_CONFIG_<context>`` (the context as written, case included), the same variables
without the context, the ``[<context>]``
section of its configuration files, then their ``[default]`` section. The files are
``~/can.conf``, ``/etc/can.conf``, ``~/.can`` and ``~/.canrc`` (Linux, macOS; a later file
replaces the keys of an earlier one). So ``interface``, ``channel`` and ``bitrate`` given here
are never replaced, but other keys (``fd``, ``receive_own_messages``, ...) may come from
those files; with ``can_context`` the interface, channel and bitrate may come from them too.
``data_bitrate`` opens the bus as CAN FD (``fd=True``): the skin still sends classic frames,
which an FD bus carries; a bus shared with FD devices needs it. :attr:`CanSkin.bus_config` is
what python-can resolved. A
``can.Notifier`` thread receives frames; its listener stamps each with the host clock
(microsecond resolution, the resolution of candump logs, so a replay of a log gives
identical frames), hands it to the raw listeners and to the pure
:class:`~drivers.skin.can_codec.CanCycleDecoder`. A supervisor thread watches the link:
a receive error (``Listener.on_error``) restarts the bus with back-off; a silence of
``timeout`` seconds while streaming (unplugged skin, bus-off) is reported as
:class:`~drivers.errors.DeviceTimeout`, the start command is repeated with back-off,
and the return of the stream counts as a reconnect.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import can

from drivers.errors import (
    ConfigError,
    DeviceError,
    SkinDisconnected,
    SkinError,
    SkinNotConnected,
    SkinTimeout,
)
from drivers.skin.base import SkinIdentity
from drivers.skin.can_codec import CAN_COMMAND_ID, CanCycleDecoder, decode_can_response, encode_can_command
from drivers.skin.codec import IdentityInfo
from drivers.skin.config import CanSkinConfig
from drivers.skin.frames import DEFAULT_CAN_BITRATE, AckResult, MessageType, Packet, SkinSample, StreamContent
from drivers.skin.stream import Backoff, StreamingSkin

log = logging.getLogger(__name__)


class _SkinListener(can.Listener):
    def __init__(self, skin: CanSkin) -> None:
        self._skin = skin

    def on_message_received(self, msg: can.Message) -> None:
        self._skin._on_message(msg)

    def on_error(self, exc: Exception) -> None:
        # Without this, python-can's Notifier thread would die silently on a receive error.
        self._skin._on_bus_error(exc)


def _bus_config(config: CanSkinConfig, interface: str | None, channel: str | None) -> dict[str, Any]:
    """The keyword arguments of ``can.Bus``: what ``config`` gives, completed by python-can's configuration."""
    given: dict[str, Any] = {"interface": interface, "channel": channel, "bitrate": config.bitrate}
    if config.data_bitrate is not None:
        given.update(fd=True, data_bitrate=config.data_bitrate)
    given = {k: v for k, v in given.items() if v is not None}
    try:
        resolved = dict(can.util.load_config(config=given, context=config.can_context))
    except (can.CanError, ValueError) as exc:  # an unknown interface named in a configuration file
        context = f" context {config.can_context!r}" if config.can_context else ""
        if interface is None and '"None"' in str(exc):  # python-can's words for an interface nobody configured
            raise ConfigError(f"python-can configuration{context} gives no interface (python-can reads ~/can.conf, "
                              "/etc/can.conf, ~/.can, ~/.canrc and CAN_* variables)") from None  # fmt: skip
        raise ConfigError(f"python-can configuration{context}: {exc}") from None
    if resolved.get("bitrate") is None:
        resolved["bitrate"] = DEFAULT_CAN_BITRATE  # neither given nor configured: the skin's own rate
    return {k: v for k, v in resolved.items() if v is not None}


class CanSkin(StreamingSkin):
    """A :class:`~drivers.skin.base.Skin` on a python-can bus (``virtual`` for an in-process one)."""

    def __init__(self, config: CanSkinConfig) -> None:
        self.bus_config = _bus_config(config, config.interface, config.channel)
        interface, channel = self.bus_config.get("interface"), self.bus_config.get("channel")
        if not interface or channel is None:
            where = f" (context {config.can_context!r} gives {'no interface' if not interface else 'no channel'})"
            raise ConfigError("a CAN skin needs an interface and a channel (python-can names, e.g. socketcan can0)"
                              + (where if config.can_context else ""))  # fmt: skip
        if config.content != "counts":
            raise ConfigError("the CAN protocol carries counts only (content='counts')")
        super().__init__(config.timeout)
        self.config = config
        self.interface = interface
        self.channel = channel
        self._bus: Any = None
        self._notifier: can.Notifier | None = None
        self._decoder = CanCycleDecoder()
        self._decoder_lock = threading.Lock()
        self._bus_failed = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._answers: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._answers_lock = threading.Lock()
        self._backoff = Backoff(config.backoff_initial, config.backoff_max)
        self._last_frame = time.monotonic()
        self._silent = False

    # ------------------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        if self._connected:
            return
        self._fatal = None
        try:
            self._open_bus()
        except (can.CanError, OSError, ValueError) as exc:
            raise SkinNotConnected(f"cannot open CAN {self.interface}:{self.channel}: {exc}") from exc
        self._stop.clear()
        self._connected = True
        self._last_frame = time.monotonic()
        self._supervisor = threading.Thread(target=self._supervise, name=f"skin-can {self.channel}", daemon=True)
        self._supervisor.start()
        try:
            self._start_streaming(wait=self.config.handshake)
        except DeviceError:
            self.close()
            raise

    def close(self) -> None:
        if not self._connected and self._supervisor is None:
            return
        stop_streaming = (lambda: self._send_command(MessageType.STOP_STREAM)) if self._bus is not None else None
        self._shut_down_link(self._supervisor, stop_streaming, self._close_bus)
        self._supervisor = None

    def identify(self) -> SkinIdentity:
        self._require_connected()
        info = self._request(MessageType.IDENTIFY, b"", int(MessageType.IDENTITY))
        assert isinstance(info, IdentityInfo)
        return SkinIdentity(info.serial_number_text, info.firmware_text, info.n_modules)

    # ------------------------------------------------------------------------------------ bus
    def _open_bus(self) -> None:
        bus = can.Bus(**self.bus_config)
        self._bus = bus
        self._bus_failed.clear()
        self._notifier = can.Notifier(bus, [_SkinListener(self)], timeout=0.05)

    def _close_bus(self) -> None:
        notifier, self._notifier = self._notifier, None
        bus, self._bus = self._bus, None
        if notifier is not None:
            notifier.stop(timeout=1.0)
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError):
                pass

    def _on_bus_error(self, exc: Exception) -> None:
        if self._stop.is_set() or self._bus_failed.is_set():
            return
        if not isinstance(exc, (can.CanError, OSError)):
            # Not the bus: our own frame handling failed. Restarting would fail again; report the death.
            log.error("CAN skin frame handling failed", exc_info=exc)
            self._post_fatal(SkinError(f"CAN skin frame handling died: {exc!r}"))
            self._stop.set()
            return
        self._bus_failed.set()
        self._post_error(SkinDisconnected(f"CAN {self.interface}:{self.channel} receive failed: {exc}"))

    def _supervise(self) -> None:
        try:
            self._supervise_loop()
        except Exception as exc:  # report the supervisor's death to the consumers
            log.exception("CAN skin supervisor died")
            self._post_fatal(SkinError(f"CAN skin supervisor died: {exc!r}"))

    def _supervise_loop(self) -> None:
        next_restart = 0.0
        check = min(self.config.timeout / 4.0, 0.05)
        while not self._stop.wait(check):
            if self._bus_failed.is_set():
                # Stop a failing notifier (it would call on_error in a tight loop), reopen with back-off.
                self._close_bus()
                with self._decoder_lock:
                    self._decoder.reset()
                while not self._stop.wait(self._backoff.next()):
                    try:
                        self._open_bus()
                    except (can.CanError, OSError, ValueError):
                        continue
                    self._counters.reconnects += 1
                    self._backoff.reset()
                    self._last_frame = time.monotonic()
                    try:
                        self._start_streaming(wait=False)
                    except DeviceError:
                        pass
                    break
                continue
            now = time.monotonic()
            if now - self._last_frame > self.config.timeout:
                if not self._silent:
                    self._silent = True
                    self._post_error(SkinTimeout(f"skin silent on CAN {self.channel} for {self.config.timeout} s"))
                if now >= next_restart:
                    next_restart = now + self._backoff.next()
                    try:
                        self._start_streaming(wait=False)
                    except DeviceError:
                        pass

    # ----------------------------------------------------------------------------- receiving
    def _on_message(self, msg: can.Message) -> None:
        host_time_ns = (time.monotonic_ns() // 1000) * 1000
        self._emit_raw(host_time_ns, msg)
        with self._decoder_lock:
            result = self._decoder.feed(
                msg.arbitration_id, msg.data, is_extended_id=msg.is_extended_id,
                is_error_frame=msg.is_error_frame, is_remote_frame=msg.is_remote_frame,
            )
            self._sync_counters()
        if isinstance(result, SkinSample):
            self._last_frame = time.monotonic()
            if self._silent:
                self._silent = False  # the device is back after a silence (unplugged, bus-off)
                self._counters.reconnects += 1
                self._backoff.reset()
            self._publish(result, host_time_ns)
        elif isinstance(result, Packet):
            self._answer(result)

    def _sync_counters(self) -> None:
        decoder = self._decoder.counters
        counters = self._counters
        counters.sequence_gaps = decoder.sequence_gaps
        extra = counters.extra
        extra["error_frames"] = decoder.error_frames
        extra["incomplete_cycles"] = decoder.incomplete_cycles
        extra["stray_module_frames"] = decoder.stray_module_frames
        extra["malformed"] = decoder.malformed
        extra["sequence_resets"] = decoder.sequence_resets
        extra["module_frames"] = decoder.module_frames

    def _answer(self, packet: Packet) -> None:
        kind, value = decode_can_response(packet.payload)
        key = kind << 8 | (value[0] if isinstance(value, tuple) else 0)
        with self._answers_lock:
            slot = self._answers.get(key)
        if slot is not None:
            slot[1].append(value)
            slot[0].set()
        elif isinstance(value, tuple) and value[1] != AckResult.OK:
            self._post_error(SkinError(f"skin rejected command 0x{value[0]:02X}"))

    # ------------------------------------------------------------------------------ commands
    def _start_streaming(self, wait: bool) -> None:
        if self.config.rate_hz is not None:
            self._command(MessageType.SET_RATE, int(self.config.rate_hz).to_bytes(2, "little"), wait)
        self._command(MessageType.START_STREAM, bytes([int(StreamContent.COUNTS)]), wait)

    def _command(self, msg_type: MessageType, payload: bytes, wait: bool) -> None:
        if not wait:
            self._send_command(msg_type, payload)
            return
        value = self._request(msg_type, payload, int(MessageType.ACK) << 0, key=int(msg_type))
        assert isinstance(value, tuple)
        if value[1] == AckResult.BAD_ARGUMENT:
            raise ConfigError(f"skin rejected {msg_type.name} {payload.hex()} (argument out of range for its bus)")
        if value[1] != AckResult.OK:
            raise SkinError(f"skin answered {msg_type.name} with result {value[1]}")

    def _request(self, msg_type: MessageType, payload: bytes, answer: int, key: int = 0) -> Any:
        slot_key = answer << 8 | key
        event = threading.Event()
        values: list[Any] = []
        with self._answers_lock:
            self._answers[slot_key] = (event, values)
        try:
            self._send_command(msg_type, payload)
            if not event.wait(self.config.timeout):
                raise SkinTimeout(f"skin did not answer {msg_type.name} on CAN within {self.config.timeout} s")
        finally:
            with self._answers_lock:
                self._answers.pop(slot_key, None)
        return values[0]

    def _send_command(self, msg_type: MessageType, payload: bytes = b"") -> None:
        bus = self._bus
        if bus is None:
            raise SkinDisconnected("CAN bus is down")
        message = can.Message(arbitration_id=CAN_COMMAND_ID, data=encode_can_command(msg_type, payload), is_extended_id=False)
        try:
            bus.send(message, timeout=self.config.timeout)
        except can.CanError as exc:
            raise SkinDisconnected(f"CAN send failed: {exc}") from exc
