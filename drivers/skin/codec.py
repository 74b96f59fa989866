"""Pure encoders and decoders of the skin's wire protocol, version 1 (docs/skin-protocol.md).

Nothing here does I/O: the serial and CAN drivers, the simulated skin and the replay
skin all feed bytes or CAN frames into the same functions and decoder objects.

Serial framing: ``COBS(header | payload | CRC-16) + 0x00`` with the header
``version u8, type u8, sequence u16, device time u32 (us)`` little-endian and the
CRC (CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no
final xor) over header and payload, transmitted most significant byte first so that
the CRC of a whole intact frame is zero.

CAN framing (classic CAN, 11-bit identifiers): per sample one sync frame
(sequence, device time, status) followed by one frame per module carrying its four
12-bit counts, the low byte of the sequence and a module status byte.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from drivers.errors import FrameError, SkinFrameError
from drivers.skin.base import COUNTS_MAX, N_CHANNELS, N_MODULES

PROTOCOL_VERSION = 1
FRAME_DELIMITER = b"\x00"
HEADER = struct.Struct("<BBHI")  # version, type, sequence, device time (us)
HEADER_SIZE = HEADER.size
CRC_SIZE = 2
SEQUENCE_MODULO = 1 << 16
DEVICE_TIME_MODULO = 1 << 32  # the device clock wraps after 71.6 min
FORCE_LSB_N = 1e-3  # forces payload: int16 millinewtons

# Status bits of a sample (serial payload and CAN sync frame).
STATUS_SATURATED = 0x0001  # at least one channel reads 0 or 4095
STATUS_MODULE_FAULT = 0x0002  # at least one module reports a fault (e.g. dead emitter)
STATUS_OVERRUN = 0x0004  # the device skipped samples it could not send in time

# Module status bits in a CAN module frame.
MODULE_SATURATED = 0x01
MODULE_FAULT = 0x02


class MessageType(IntEnum):
    """``type`` byte of a serial frame. Device -> host below 0x80, host -> device from 0x80."""

    COUNTS = 0x01  # status u16, counts 36 x 4 u16
    FORCES = 0x02  # status u16, forces 36 x 3 i16 (mN)
    COUNTS_FORCES = 0x03  # status u16, counts 36 x 4 u16, forces 36 x 3 i16 (mN)
    ACK = 0x40  # acknowledged command type u8, result u8
    IDENTITY = 0x41  # see IDENTITY_PAYLOAD
    START_STREAM = 0x80  # content u8 (StreamContent)
    STOP_STREAM = 0x81  # no payload
    SET_RATE = 0x82  # rate u16 (Hz)
    IDENTIFY = 0x83  # no payload


class StreamContent(IntEnum):
    """What the device streams per sample: its value is the sample's message type."""

    COUNTS = MessageType.COUNTS
    FORCES = MessageType.FORCES
    COUNTS_FORCES = MessageType.COUNTS_FORCES


class AckResult(IntEnum):
    OK = 0
    BAD_ARGUMENT = 1  # e.g. a rate the link cannot carry
    UNKNOWN_COMMAND = 2


_COUNTS_BYTES = N_MODULES * N_CHANNELS * 2
_FORCES_BYTES = N_MODULES * 3 * 2
SAMPLE_PAYLOAD_SIZE = {
    MessageType.COUNTS: 2 + _COUNTS_BYTES,
    MessageType.FORCES: 2 + _FORCES_BYTES,
    MessageType.COUNTS_FORCES: 2 + _COUNTS_BYTES + _FORCES_BYTES,
}
# serial number u32, firmware major/minor/patch u8, modules u8, channels per module u8, rate u16 (Hz), content u8
IDENTITY_PAYLOAD = struct.Struct("<IBBBBBHB")
_FIXED_PAYLOAD_SIZE = {
    MessageType.ACK: 2,
    MessageType.IDENTITY: IDENTITY_PAYLOAD.size,
    MessageType.START_STREAM: 1,
    MessageType.STOP_STREAM: 0,
    MessageType.SET_RATE: 2,
    MessageType.IDENTIFY: 0,
    **SAMPLE_PAYLOAD_SIZE,
}
_DECODED_SIZE = {int(t): HEADER_SIZE + n + CRC_SIZE for t, n in _FIXED_PAYLOAD_SIZE.items()}
MAX_DECODED_SIZE = max(_DECODED_SIZE.values())
# COBS adds one code byte per started 254-byte block, plus the leading code byte.
MAX_ENCODED_SIZE = MAX_DECODED_SIZE + MAX_DECODED_SIZE // 254 + 1

_COUNTS_DTYPE = np.dtype("<u2")
_FORCES_DTYPE = np.dtype("<i2")


def crc16_ccitt(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, unreflected, xorout 0); check value 0x29B1 for b"123456789"."""
    # binascii.crc_hqx is exactly this CRC with a caller-chosen initial value, table-driven in C.
    return binascii.crc_hqx(data, crc)


# --------------------------------------------------------------------------------------------- COBS


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """Consistent Overhead Byte Stuffing: the result contains no zero byte (delimiter not included)."""
    out = bytearray()
    for part in bytes(data).split(b"\x00"):
        while len(part) >= 254:
            out.append(0xFF)
            out += part[:254]
            part = part[254:]
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def cobs_decode(encoded: bytes | bytearray | memoryview) -> bytearray:
    """Invert :func:`cobs_encode`; raises :class:`FrameError` on a structurally invalid block chain."""
    n = len(encoded)
    if n == 0:
        raise SkinFrameError("empty COBS block")
    codes = []
    position = 0
    has_long_block = False
    while position < n:
        code = encoded[position]
        if code == 0:
            raise SkinFrameError("zero byte inside a COBS frame")
        if code == 0xFF:
            has_long_block = True
        codes.append(position)
        position += code
    if position != n:
        raise SkinFrameError("COBS block runs past the end of the frame")
    if not has_long_block:
        # Common case: every code byte after the first stands for a zero in the decoded data.
        out = bytearray(encoded)
        for position in codes[1:]:
            out[position] = 0
        del out[0]
        return out
    out = bytearray()
    for i, position in enumerate(codes):
        code = encoded[position]
        out += encoded[position + 1 : position + code]
        if code != 0xFF and i + 1 < len(codes):
            out.append(0)
    return out


# ---------------------------------------------------------------------------------- serial frames


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded serial frame that is not a sample (acks, identity, host commands)."""

    msg_type: int
    sequence: int
    device_time_us: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class SkinSample:
    """A decoded sample of the whole skin, before the driver adds host time and calibration.

    ``counts`` is ``(36, 4)`` uint16 or ``None`` (forces-only stream); ``forces_mN`` is
    ``(36, 3)`` int16 millinewtons or ``None`` (counts-only stream).
    """

    msg_type: int
    sequence: int
    device_time_us: int
    status: int
    counts: np.ndarray | None
    forces_mN: np.ndarray | None


Message = SkinSample | Packet


def encode_frame(
    msg_type: int, sequence: int, device_time_us: int, payload: bytes = b"", version: int = PROTOCOL_VERSION
) -> bytes:
    """One complete serial frame, COBS-encoded and terminated by the 0x00 delimiter."""
    body = HEADER.pack(version, msg_type, sequence % SEQUENCE_MODULO, device_time_us % DEVICE_TIME_MODULO) + payload
    return cobs_encode(body + crc16_ccitt(body).to_bytes(2, "big")) + FRAME_DELIMITER


def counts_payload(status: int, counts: np.ndarray) -> bytes:
    """Payload of a COUNTS frame; ``counts`` ``(36, 4)`` integers in [0, 4095]."""
    return struct.pack("<H", status) + _checked_counts(counts).tobytes()


def forces_payload(status: int, forces_N: np.ndarray) -> bytes:
    """Payload of a FORCES frame; forces ``(36, 3)`` newtons, rounded to mN and clipped to int16."""
    return struct.pack("<H", status) + _forces_to_mN(forces_N).tobytes()


def counts_forces_payload(status: int, counts: np.ndarray, forces_N: np.ndarray) -> bytes:
    return struct.pack("<H", status) + _checked_counts(counts).tobytes() + _forces_to_mN(forces_N).tobytes()


def encode_sample(
    sequence: int,
    device_time_us: int,
    status: int,
    counts: np.ndarray | None,
    forces_N: np.ndarray | None = None,
    content: StreamContent = StreamContent.COUNTS,
) -> bytes:
    """A sample frame of the requested ``content``; ``counts`` and/or ``forces_N`` as that content needs."""
    if content == StreamContent.COUNTS:
        assert counts is not None
        payload = counts_payload(status, counts)
    elif content == StreamContent.FORCES:
        assert forces_N is not None
        payload = forces_payload(status, forces_N)
    else:
        assert counts is not None and forces_N is not None
        payload = counts_forces_payload(status, counts, forces_N)
    return encode_frame(int(content), sequence, device_time_us, payload)


def _checked_counts(counts: np.ndarray) -> np.ndarray:
    counts = np.asarray(counts)
    if counts.shape != (N_MODULES, N_CHANNELS):
        raise ValueError(f"counts must be ({N_MODULES}, {N_CHANNELS}), got {counts.shape}")
    return np.clip(counts, 0, COUNTS_MAX).astype(_COUNTS_DTYPE)


def _forces_to_mN(forces_N: np.ndarray) -> np.ndarray:
    forces_N = np.asarray(forces_N, dtype=np.float64)
    if forces_N.shape != (N_MODULES, 3):
        raise ValueError(f"forces must be ({N_MODULES}, 3), got {forces_N.shape}")
    return np.clip(np.rint(forces_N / FORCE_LSB_N), -32768, 32767).astype(_FORCES_DTYPE)


def identity_payload(serial_number: int, firmware: tuple[int, int, int], n_modules: int, n_channels: int,
                     rate_hz: int, content: int) -> bytes:
    return IDENTITY_PAYLOAD.pack(serial_number, *firmware, n_modules, n_channels, rate_hz, content)


@dataclass(frozen=True)
class IdentityInfo:
    """Contents of an IDENTITY answer (serial) or identity response frame (CAN)."""

    serial_number: int
    firmware: tuple[int, int, int]
    n_modules: int
    n_channels: int = N_CHANNELS
    rate_hz: int = 0
    content: int = int(StreamContent.COUNTS)

    @property
    def serial_number_text(self) -> str:
        return format_serial_number(self.serial_number)

    @property
    def firmware_text(self) -> str:
        return ".".join(str(v) for v in self.firmware)


def format_serial_number(serial_number: int) -> str:
    """The text form calibration files are keyed by, e.g. ``SK-5C000001``."""
    return f"SK-{serial_number:08X}"


def parse_identity(payload: bytes) -> IdentityInfo:
    if len(payload) != IDENTITY_PAYLOAD.size:
        raise SkinFrameError(f"identity payload of {len(payload)} bytes, expected {IDENTITY_PAYLOAD.size}")
    serial, major, minor, patch, modules, channels, rate, content = IDENTITY_PAYLOAD.unpack(payload)
    return IdentityInfo(serial, (major, minor, patch), modules, channels, rate, content)


def parse_ack(payload: bytes) -> tuple[int, int]:
    """``(acknowledged command type, result code)``."""
    if len(payload) != 2:
        raise SkinFrameError("ack payload must be 2 bytes")
    return payload[0], payload[1]


def decode_frame(encoded: bytes | bytearray | memoryview) -> Message:
    """Decode one frame (COBS block without its delimiter); raises :class:`FrameError` on any defect.

    Checks, in order: COBS structure, the exact length the type requires, CRC,
    protocol version. A frame that passes all four is accepted.
    """
    decoded = cobs_decode(encoded)
    if len(decoded) < HEADER_SIZE + CRC_SIZE:
        raise SkinFrameError(f"frame of {len(decoded)} bytes is shorter than header and CRC")
    expected = _DECODED_SIZE.get(decoded[1])
    if expected is None:
        raise SkinFrameError(f"unknown message type 0x{decoded[1]:02X}")
    if len(decoded) != expected:
        raise SkinFrameError(f"message type 0x{decoded[1]:02X} needs {expected} bytes, got {len(decoded)}")
    if crc16_ccitt(decoded) != 0:
        raise CrcError("CRC mismatch")
    if decoded[0] != PROTOCOL_VERSION:
        raise SkinFrameError(f"protocol version {decoded[0]}, this decoder speaks {PROTOCOL_VERSION}")
    return _interpret(decoded)


class CrcError(FrameError):
    """A structurally valid frame whose CRC does not match (counted separately from other defects)."""


def _interpret(decoded: bytearray) -> Message:
    _, msg_type, sequence, time_us = HEADER.unpack_from(decoded)
    if msg_type in _SAMPLE_TYPES:
        status = decoded[8] | (decoded[9] << 8)
        counts = forces = None
        offset = HEADER_SIZE + 2
        if msg_type != MessageType.FORCES:
            counts = np.frombuffer(decoded, _COUNTS_DTYPE, N_MODULES * N_CHANNELS, offset).reshape(N_MODULES, N_CHANNELS)
            offset += _COUNTS_BYTES
        if msg_type != MessageType.COUNTS:
            forces = np.frombuffer(decoded, _FORCES_DTYPE, N_MODULES * 3, offset).reshape(N_MODULES, 3)
        return SkinSample(msg_type, sequence, time_us, status, counts, forces)
    return Packet(msg_type, sequence, time_us, bytes(decoded[HEADER_SIZE:-CRC_SIZE]))


_SAMPLE_TYPES = frozenset(int(t) for t in SAMPLE_PAYLOAD_SIZE)


def sequence_gap(previous: int, current: int, modulo: int = SEQUENCE_MODULO) -> int:
    """Frames missing between two consecutive received sequences; negative for a backwards jump (device restart)."""
    step = (current - previous) % modulo
    if step == 0:
        return -1  # repeated sequence: not a gap
    if step > modulo // 2:
        return -1  # far backwards: the device restarted its counter
    return step - 1


@dataclass
class DecoderCounters:
    frames: int = 0  # accepted samples
    packets: int = 0  # accepted non-sample frames
    crc_errors: int = 0
    malformed: int = 0  # rejected for structure, length, type or version
    resyncs: int = 0  # rejected stretches of bytes (every rejection drops bytes up to the next delimiter)
    sequence_gaps: int = 0
    sequence_resets: int = 0
    bytes: int = 0


class SerialStreamDecoder:
    """Streaming decoder of the serial wire: feed any chunks of bytes, get the frames they complete.

    Never raises on bad input: every defect is counted and the decoder resynchronises
    at the next 0x00 delimiter, so an intact frame after a corruption is always
    recovered and none before it is lost, however the bytes are chunked. Bytes beyond
    :data:`MAX_ENCODED_SIZE` without a delimiter are dropped.
    """

    def __init__(self) -> None:
        self.counters = DecoderCounters()
        self._pending = b""
        self._discarding = False
        self._last_sequence: int | None = None

    def reset(self) -> None:
        """Forget partial input and the sequence baseline (after a reconnect: a new byte stream)."""
        self._pending = b""
        self._discarding = False
        self._last_sequence = None

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        counters = self.counters
        counters.bytes += len(data)
        buffer = self._pending + bytes(data) if self._pending else bytes(data)
        segments = buffer.split(FRAME_DELIMITER)
        tail = segments.pop()
        messages: list[Message] = []
        # The complete segments come before the tail in the stream: decode them before the tail may start a
        # discarded stretch, or the flag would swallow the first intact frame of this very chunk.
        for segment in segments:
            if self._discarding:
                # The bytes up to this delimiter end a stretch already dropped from an earlier chunk. Checked before
                # the idle-delimiter case: when the chunk opens with that delimiter the segment is empty, and
                # skipping it as idle would leave the flag set to swallow the next intact frame instead.
                self._discarding = False
                continue
            if not segment:
                continue  # idle delimiters between frames are allowed
            try:
                message = decode_frame(segment)
            except CrcError:
                counters.crc_errors += 1
                counters.resyncs += 1
                continue
            except FrameError:
                counters.malformed += 1
                counters.resyncs += 1
                continue
            if isinstance(message, SkinSample):
                counters.frames += 1
                if self._last_sequence is not None:
                    gap = sequence_gap(self._last_sequence, message.sequence)
                    if gap > 0:
                        counters.sequence_gaps += gap
                    elif gap < 0:
                        counters.sequence_resets += 1
                self._last_sequence = message.sequence
            else:
                counters.packets += 1
            messages.append(message)
        if len(tail) > MAX_ENCODED_SIZE:
            # No delimiter for longer than the longest frame (e.g. a corrupted delimiter merged two frames): drop
            # the bytes, count one resync per stretch, and drop the rest of the stretch at the next delimiter.
            if not self._discarding:
                counters.resyncs += 1
                counters.malformed += 1
            self._discarding = True
            tail = b""
        self._pending = tail
        return messages


# ------------------------------------------------------------------------------------------- CAN

CAN_COMMAND_ID = 0x040  # host -> device: command byte + arguments
CAN_RESPONSE_ID = 0x041  # device -> host: ack or identity
CAN_SYNC_ID = 0x080  # device -> host: sequence u16, device time u32 (us), status u16
CAN_MODULE_BASE_ID = 0x100  # device -> host: module i on id 0x100 + i
CAN_DLC = 8
_CAN_SYNC = struct.Struct("<HIH")
_MASK_ALL_MODULES = (1 << N_MODULES) - 1


def encode_can_sync(sequence: int, device_time_us: int, status: int) -> bytes:
    return _CAN_SYNC.pack(sequence % SEQUENCE_MODULO, device_time_us % DEVICE_TIME_MODULO, status)


def encode_can_module(counts: np.ndarray | Iterable[int], sequence: int, module_status: int = 0) -> bytes:
    """Eight bytes: four 12-bit counts packed little-endian (bits 0-47), sequence low byte, module status."""
    c0, c1, c2, c3 = (min(max(int(v), 0), COUNTS_MAX) for v in counts)
    packed = c0 | (c1 << 12) | (c2 << 24) | (c3 << 36) | ((sequence & 0xFF) << 48) | ((module_status & 0xFF) << 56)
    return packed.to_bytes(8, "little")


def module_status_of(counts: np.ndarray, faulty: bool = False) -> int:
    saturated = bool(np.any((counts <= 0) | (counts >= COUNTS_MAX)))
    return (MODULE_SATURATED if saturated else 0) | (MODULE_FAULT if faulty else 0)


def encode_can_cycle(
    sequence: int, device_time_us: int, status: int, counts: np.ndarray, module_faults: Iterable[bool] | None = None
) -> list[tuple[int, bytes]]:
    """All frames of one sample, in transmission order: sync first, then modules 0..35."""
    counts = _checked_counts(counts)
    faults = list(module_faults) if module_faults is not None else [False] * N_MODULES
    frames = [(CAN_SYNC_ID, encode_can_sync(sequence, device_time_us, status))]
    for i in range(N_MODULES):
        frames.append((CAN_MODULE_BASE_ID + i, encode_can_module(counts[i], sequence, module_status_of(counts[i], faults[i]))))
    return frames


# CAN command frames: byte 0 is the serial protocol's command type, the rest its payload.
def encode_can_command(msg_type: MessageType, payload: bytes = b"") -> bytes:
    return bytes([int(msg_type)]) + payload


def decode_can_command(data: bytes | bytearray) -> tuple[int, bytes]:
    if not data:
        raise SkinFrameError("empty CAN command frame")
    return data[0], bytes(data[1:])


# CAN responses (DLC 8): ACK = [0x40, command, result, 5 zero bytes]; IDENTITY = [0x41, serial u32, fw major, minor, patch],
# module count and rate are not in it (the count is implied by the module frames, the rate by the sync spacing).
_CAN_IDENTITY = struct.Struct("<BIBBB")


def encode_can_identity(serial_number: int, firmware: tuple[int, int, int]) -> bytes:
    return _CAN_IDENTITY.pack(int(MessageType.IDENTITY), serial_number, *firmware)


def encode_can_ack(command: int, result: int) -> bytes:
    return bytes([int(MessageType.ACK), command & 0xFF, result & 0xFF]) + bytes(5)  # padded to DLC 8


def decode_can_response(data: bytes | bytearray) -> tuple[int, IdentityInfo | tuple[int, int]]:
    """``(MessageType.IDENTITY, IdentityInfo)`` or ``(MessageType.ACK, (command, result))``."""
    if len(data) == _CAN_IDENTITY.size and data[0] == MessageType.IDENTITY:
        _, serial, major, minor, patch = _CAN_IDENTITY.unpack(bytes(data))
        return int(MessageType.IDENTITY), IdentityInfo(serial, (major, minor, patch), N_MODULES)
    if len(data) == CAN_DLC and data[0] == MessageType.ACK:
        return int(MessageType.ACK), (data[1], data[2])
    raise SkinFrameError("malformed CAN response frame")


@dataclass
class CanDecoderCounters:
    frames: int = 0  # complete samples
    module_frames: int = 0
    sync_frames: int = 0
    incomplete_cycles: int = 0  # a sync arrived before every module frame of the previous cycle
    stray_module_frames: int = 0  # module frame of another cycle, duplicate, or before the first sync
    malformed: int = 0  # wrong DLC, extended or remote frame on one of the skin's ids
    error_frames: int = 0
    foreign_frames: int = 0  # other ids on the bus
    responses: int = 0
    sequence_gaps: int = 0
    sequence_resets: int = 0


class CanCycleDecoder:
    """Assembles samples from a sync frame and the 36 module frames of its cycle.

    A sample is emitted as soon as its 36th module frame arrives. A cycle whose
    module frames are not all there when the next sync arrives is dropped (counted
    in ``incomplete_cycles`` and, through the sequence, in ``sequence_gaps``): the
    decoder never emits a sample mixing cycles or missing modules.
    """

    def __init__(self) -> None:
        self.counters = CanDecoderCounters()
        self._sequence: int | None = None
        self._time_us = 0
        self._status = 0
        self._mask = 0
        self._counts = np.zeros((N_MODULES, N_CHANNELS), dtype=np.uint16)
        self._module_status = 0
        self._last_sequence: int | None = None

    def reset(self) -> None:
        self._sequence = None
        self._mask = 0
        self._last_sequence = None

    def feed(self, arbitration_id: int, data: bytes | bytearray, *, is_extended_id: bool = False,
             is_error_frame: bool = False, is_remote_frame: bool = False) -> SkinSample | Packet | None:
        """Feed one CAN frame; returns a completed sample, a response packet, or ``None``."""
        counters = self.counters
        if is_error_frame:
            counters.error_frames += 1
            return None
        module = arbitration_id - CAN_MODULE_BASE_ID
        ours = 0 <= module < N_MODULES or arbitration_id in (CAN_SYNC_ID, CAN_RESPONSE_ID)
        if not ours or arbitration_id == CAN_COMMAND_ID:
            counters.foreign_frames += 1
            return None
        if is_extended_id or is_remote_frame:
            counters.malformed += 1
            return None
        if 0 <= module < N_MODULES:
            if len(data) != CAN_DLC:
                counters.malformed += 1
                return None
            counters.module_frames += 1
            v = int.from_bytes(data, "little")
            bit = 1 << module
            if self._sequence is None or ((v >> 48) & 0xFF) != (self._sequence & 0xFF) or self._mask & bit:
                counters.stray_module_frames += 1
                return None
            row = self._counts[module]
            row[0] = v & 0xFFF
            row[1] = (v >> 12) & 0xFFF
            row[2] = (v >> 24) & 0xFFF
            row[3] = (v >> 36) & 0xFFF
            self._module_status |= v >> 56
            self._mask |= bit
            if self._mask == _MASK_ALL_MODULES:
                return self._complete()
            return None
        if arbitration_id == CAN_SYNC_ID:
            if len(data) != CAN_DLC:
                counters.malformed += 1
                return None
            counters.sync_frames += 1
            if self._sequence is not None:
                counters.incomplete_cycles += 1
            self._sequence, self._time_us, self._status = _CAN_SYNC.unpack(bytes(data))
            self._mask = 0
            self._module_status = 0
            return None
        try:
            kind, _ = decode_can_response(data)
        except FrameError:
            counters.malformed += 1
            return None
        counters.responses += 1
        return Packet(kind, 0, 0, bytes(data))

    def _complete(self) -> SkinSample:
        counters = self.counters
        sequence = self._sequence
        assert sequence is not None
        status = self._status
        if self._module_status & MODULE_FAULT:
            status |= STATUS_MODULE_FAULT
        if self._module_status & MODULE_SATURATED:
            status |= STATUS_SATURATED
        sample = SkinSample(int(MessageType.COUNTS), sequence, self._time_us, status, self._counts.copy(), None)
        counters.frames += 1
        if self._last_sequence is not None:
            gap = sequence_gap(self._last_sequence, sequence)
            if gap > 0:
                counters.sequence_gaps += gap
            elif gap < 0:
                counters.sequence_resets += 1
        self._last_sequence = sequence
        self._sequence = None
        self._mask = 0
        return sample


def decode_can_frames(frames: Iterable[tuple[int, bytes]], decoder: CanCycleDecoder | None = None) -> list[SkinSample]:
    """Decode ``(arbitration id, data)`` pairs into the complete samples they carry."""
    decoder = decoder or CanCycleDecoder()
    out = []
    for arbitration_id, data in frames:
        result = decoder.feed(arbitration_id, data)
        if isinstance(result, SkinSample):
            out.append(result)
    return out


# --------------------------------------------------------------------------------- link budgets

SERIAL_BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
CAN_FRAME_BITS_NOMINAL = 111  # 11-bit id, 8 data bytes: 47 framing bits (incl. 3-bit intermission) + 64 data bits
CAN_FRAME_BITS_WORST = 135  # plus at most 24 stuff bits over the 98 stuffed bits (SOF .. CRC)
DEFAULT_BAUDRATE = 1_000_000
DEFAULT_CAN_BITRATE = 1_000_000
# Defaults from the link budgets in docs/skin-protocol.md: 200 Hz counts use 60.6 % of a 1 Mbaud serial link,
# 100 Hz uses at most 50 % (41 % without stuffing) of a 1 Mbit/s CAN bus.
DEFAULT_SERIAL_RATE_HZ = 200
DEFAULT_CAN_RATE_HZ = 100


def encoded_frame_size(msg_type: MessageType) -> int:
    """Bytes on the wire for one frame of ``msg_type``, including COBS overhead and delimiter."""
    decoded = _DECODED_SIZE[int(msg_type)]
    return decoded + (decoded // 254 + 1) + 1


def serial_max_rate_hz(baudrate: int, content: StreamContent = StreamContent.COUNTS) -> float:
    """Samples per second that fill a ``baudrate`` 8N1 link completely."""
    return baudrate / SERIAL_BITS_PER_BYTE / encoded_frame_size(MessageType(int(content)))


def can_bus_load(rate_hz: float, bitrate: int = 1_000_000, worst_case: bool = True) -> float:
    """Fraction of a classic CAN bus used by the skin at ``rate_hz`` (37 frames per sample)."""
    bits = CAN_FRAME_BITS_WORST if worst_case else CAN_FRAME_BITS_NOMINAL
    return (N_MODULES + 1) * bits * rate_hz / bitrate
