"""Pure encoders and decoders of the skin's serial wire protocol, version 1 (docs/skin-protocol.md).

Nothing here does I/O: the serial driver, the simulated skin and the replay skin all
feed bytes into the same functions and decoder objects. The frame layouts are in
:mod:`drivers.skin.frames`, the CAN codec in :mod:`drivers.skin.can_codec`.

Serial framing: ``COBS(header | payload | CRC-16) + 0x00`` with the header
``version u8, type u8, sequence u16, device time u32 (us)`` little-endian and the
CRC (CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no
final xor) over header and payload, transmitted most significant byte first so that
the CRC of a whole intact frame is zero.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from drivers.errors import FrameError, SkinFrameError
from drivers.skin.base import N_CHANNELS, N_MODULES
from drivers.skin.frames import (
    COUNTS_BYTES,
    COUNTS_DTYPE,
    CRC_SIZE,
    DECODED_SIZE,
    DEVICE_TIME_MODULO,
    FORCE_LSB_N,
    FORCES_DTYPE,
    FRAME_DELIMITER,
    HEADER,
    HEADER_SIZE,
    IDENTITY_PAYLOAD,
    MAX_ENCODED_SIZE,
    PROTOCOL_VERSION,
    SAMPLE_PAYLOAD_SIZE,
    SEQUENCE_MODULO,
    Message,
    MessageType,
    Packet,
    SkinSample,
    StreamContent,
    checked_counts,
    cobs_decode,
    cobs_encode,
    crc16_ccitt,
)


def encode_frame(
    msg_type: int, sequence: int, device_time_us: int, payload: bytes = b"", version: int = PROTOCOL_VERSION
) -> bytes:
    """One complete serial frame, COBS-encoded and terminated by the 0x00 delimiter."""
    body = HEADER.pack(version, msg_type, sequence % SEQUENCE_MODULO, device_time_us % DEVICE_TIME_MODULO) + payload
    return cobs_encode(body + crc16_ccitt(body).to_bytes(2, "big")) + FRAME_DELIMITER


def counts_payload(status: int, counts: np.ndarray) -> bytes:
    """Payload of a COUNTS frame; ``counts`` ``(36, 4)`` integers in [0, 4095]."""
    return struct.pack("<H", status) + checked_counts(counts).tobytes()


def forces_payload(status: int, forces_N: np.ndarray) -> bytes:
    """Payload of a FORCES frame; forces ``(36, 3)`` newtons, rounded to mN and clipped to int16."""
    return struct.pack("<H", status) + _forces_to_mN(forces_N).tobytes()


def counts_forces_payload(status: int, counts: np.ndarray, forces_N: np.ndarray) -> bytes:
    return struct.pack("<H", status) + checked_counts(counts).tobytes() + _forces_to_mN(forces_N).tobytes()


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



def _forces_to_mN(forces_N: np.ndarray) -> np.ndarray:
    forces_N = np.asarray(forces_N, dtype=np.float64)
    if forces_N.shape != (N_MODULES, 3):
        raise ValueError(f"forces must be ({N_MODULES}, 3), got {forces_N.shape}")
    return np.clip(np.rint(forces_N / FORCE_LSB_N), -32768, 32767).astype(FORCES_DTYPE)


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
    expected = DECODED_SIZE.get(decoded[1])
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
            counts = np.frombuffer(decoded, COUNTS_DTYPE, N_MODULES * N_CHANNELS, offset).reshape(N_MODULES, N_CHANNELS)
            offset += COUNTS_BYTES
        if msg_type != MessageType.COUNTS:
            forces = np.frombuffer(decoded, FORCES_DTYPE, N_MODULES * 3, offset).reshape(N_MODULES, 3)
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

