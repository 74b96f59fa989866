"""The frame layouts of the skin's wire protocol, version 1 (docs/skin-protocol.md): the constants and sizes
both links share, the decoded messages, the CRC and the COBS stuffing, and the link budgets.

The serial encoders and decoders are in :mod:`drivers.skin.codec`, the CAN ones in
:mod:`drivers.skin.can_codec`.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from drivers.errors import SkinFrameError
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


COUNTS_BYTES = N_MODULES * N_CHANNELS * 2
FORCES_BYTES = N_MODULES * 3 * 2
SAMPLE_PAYLOAD_SIZE = {
    MessageType.COUNTS: 2 + COUNTS_BYTES,
    MessageType.FORCES: 2 + FORCES_BYTES,
    MessageType.COUNTS_FORCES: 2 + COUNTS_BYTES + FORCES_BYTES,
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
DECODED_SIZE = {int(t): HEADER_SIZE + n + CRC_SIZE for t, n in _FIXED_PAYLOAD_SIZE.items()}
MAX_DECODED_SIZE = max(DECODED_SIZE.values())
# COBS adds one code byte per started 254-byte block, plus the leading code byte.
MAX_ENCODED_SIZE = MAX_DECODED_SIZE + MAX_DECODED_SIZE // 254 + 1

COUNTS_DTYPE = np.dtype("<u2")
FORCES_DTYPE = np.dtype("<i2")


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


def checked_counts(counts: np.ndarray) -> np.ndarray:
    counts = np.asarray(counts)
    if counts.shape != (N_MODULES, N_CHANNELS):
        raise ValueError(f"counts must be ({N_MODULES}, {N_CHANNELS}), got {counts.shape}")
    return np.clip(counts, 0, COUNTS_MAX).astype(COUNTS_DTYPE)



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
    decoded = DECODED_SIZE[int(msg_type)]
    return decoded + (decoded // 254 + 1) + 1


def serial_max_rate_hz(baudrate: int, content: StreamContent = StreamContent.COUNTS) -> float:
    """Samples per second that fill a ``baudrate`` 8N1 link completely."""
    return baudrate / SERIAL_BITS_PER_BYTE / encoded_frame_size(MessageType(int(content)))


def can_bus_load(rate_hz: float, bitrate: int = 1_000_000, worst_case: bool = True) -> float:
    """Fraction of a classic CAN bus used by the skin at ``rate_hz`` (37 frames per sample)."""
    bits = CAN_FRAME_BITS_WORST if worst_case else CAN_FRAME_BITS_NOMINAL
    return (N_MODULES + 1) * bits * rate_hz / bitrate
