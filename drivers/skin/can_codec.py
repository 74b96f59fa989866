"""Pure encoders and decoders of the skin's CAN wire protocol, version 1 (docs/skin-protocol.md).

CAN framing (classic CAN, 11-bit identifiers): per sample one sync frame
(sequence, device time, status) followed by one frame per module carrying its four
12-bit counts, the low byte of the sequence and a module status byte. Nothing here
does I/O: the CAN driver, the simulated skin and the replay skin feed CAN frames into
the same functions and decoder objects.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from drivers.errors import FrameError, SkinFrameError
from drivers.skin.base import COUNTS_MAX, N_CHANNELS, N_MODULES
from drivers.skin.codec import IdentityInfo, sequence_gap
from drivers.skin.frames import (
    DEVICE_TIME_MODULO,
    MODULE_FAULT,
    MODULE_SATURATED,
    SEQUENCE_MODULO,
    STATUS_MODULE_FAULT,
    STATUS_SATURATED,
    MessageType,
    Packet,
    SkinSample,
    checked_counts,
)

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
    counts = checked_counts(counts)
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
