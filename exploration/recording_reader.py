"""Reading session files (:mod:`exploration.recording` writes them): record by record from the start, without
needing the summary or footer, up to the first damage.

A reader stops at the first damage (a record it cannot frame or decode, a checksum that does not
match) and keeps what was verified before it; :class:`SessionDamage` says where. Format 2 markers
carry the CRC-32 of the bytes since the previous marker and the vertex's contact count (see
:mod:`exploration.recording`); format 1 has no checksums.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import MAGIC_SIZE, StreamReader

from exploration.errors import SessionFileError
from exploration.recording_schema import MESSAGE_HEADER, RECORD_HEADER, VERTEX_DONE


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    log_time_ns: int
    payload: dict[str, Any]


@dataclass(frozen=True)
class SessionDamage:
    """Where a session file stops being readable.

    ``kind`` is ``"truncated"`` (the file ends inside or right after a record, as a crash or an
    interrupted copy leaves it) or ``"corrupt"`` (bytes that are not what was written). ``offset``
    is the first byte not trusted; ``vertex`` the vertex those bytes belong to (None when the
    damage lies after the last planned vertex); ``recovered`` the vertices of this file verified
    before it.
    """

    path: Path
    kind: str
    offset: int
    detail: str
    vertex: int | None
    recovered: tuple[int, ...]

    def __str__(self) -> str:
        where = "after the last vertex" if self.vertex is None else f"in vertex {self.vertex}"
        if self.recovered:
            kept = f"vertices {self.recovered[0]}-{self.recovered[-1]} of this file recovered"
        else:
            kept = "no vertex of this file recovered"
        return f"{self.path}: {self.kind} at byte {self.offset} {where} ({self.detail}); {kept}"


@dataclass
class SessionLog:
    """All messages of one session file, in file order (up to its first damage)."""

    path: Path
    messages: list[LoggedMessage] = field(default_factory=list)
    complete: bool = False  # footer read: the file was closed properly
    truncated_tail: bool = False  # the file ends inside a record or without its footer (a crash mid-write)
    damage: SessionDamage | None = None  # where reading stopped early, if it did

    def topic(self, topic: str) -> list[dict[str, Any]]:
        return [m.payload for m in self.messages if m.topic == topic]

    def first(self, topic: str) -> dict[str, Any]:
        for message in self.messages:
            if message.topic == topic:
                return message.payload
        raise SessionFileError(f"{self.path}: no {topic} message")


# What the MCAP stream reader raises on bytes it cannot frame (besides McapError).
_FRAMING_ERRORS = (McapError, ValueError, UnicodeDecodeError, IndexError, EOFError, struct.error)


class _Stop(Exception):
    """Reading stops here: kind and detail of the damage at the current record."""

    def __init__(self, kind: str, detail: str, offset: int) -> None:
        super().__init__(detail)
        self.kind, self.detail, self.offset = kind, detail, offset


def _framing_stop(data: bytes, offset: int, exc: BaseException) -> _Stop:
    """Tell a file cut inside (or at the end of) a record from bytes that cannot be a record."""
    rest = len(data) - offset
    if rest == 0:
        return _Stop("truncated", "the file ends without its summary and footer", offset)
    if rest < RECORD_HEADER:
        return _Stop("truncated", f"the file ends {rest} bytes into a record header", offset)
    opcode = data[offset]
    length = int.from_bytes(data[offset + 1 : offset + RECORD_HEADER], "little")
    if opcode in Opcode._value2member_map_ and RECORD_HEADER + length > rest:
        return _Stop("truncated", f"the last record is cut: {rest} of its {RECORD_HEADER + length} bytes", offset)
    return _Stop("corrupt", f"no readable record there: {type(exc).__name__}: {exc}", offset)


class _Reading:
    """State of one pass over a session file: channels, markers, the byte ranges they verify."""

    def __init__(self, path: Path, data: bytes) -> None:
        self.path, self.data = path, data
        self.log = SessionLog(path)
        self.channels: dict[int, Channel] = {}
        self.checked = False  # format >= 2: markers carry checksums
        self.covered_from = 0  # first byte the next marker's checksum covers
        self.trusted = 0  # messages up to here are verified (or, format 1, read)
        self.next_vertex: int | None = None
        self.contact_counts: dict[Any, int | None] = {}  # modules of each vertex's contacts message
        self.planned: int | None = None
        self.recovered: list[int] = []

    def message(self, record: Message, start: int, end: int) -> None:
        channel = self.channels.get(record.channel_id)
        if channel is None:
            raise _Stop("corrupt", f"message on unknown channel {record.channel_id}", start)
        try:
            payload = json.loads(record.data)
        except (ValueError, UnicodeDecodeError):
            raise _Stop("corrupt", f"{channel.topic} message is not JSON", start) from None
        if not isinstance(payload, dict):
            raise _Stop("corrupt", f"{channel.topic} message is not a JSON object", start)
        if channel.topic == "/session/config" and self.next_vertex is None:
            self._start(payload, start)
        elif self.next_vertex is None:
            raise _Stop("corrupt", f"{channel.topic} message before the session's /session/config", start)
        self.log.messages.append(LoggedMessage(channel.topic, record.log_time, payload))
        if channel.topic == "/exploration/contacts":
            modules = payload.get("modules")
            self.contact_counts[payload.get("vertex")] = len(modules) if isinstance(modules, list) else None
        elif channel.topic == VERTEX_DONE:
            self._marker(payload, start, end - len(record.data), end)
        elif not self.checked:
            self.trusted = len(self.log.messages)

    def _start(self, payload: dict[str, Any], start: int) -> None:
        version, first = payload.get("format_version"), payload.get("first_vertex")
        if type(version) is not int or type(first) is not int or first < 0:
            raise _Stop("corrupt", "/session/config has no valid format_version and first_vertex", start)
        self.checked = version >= 2
        self.next_vertex = first
        plan = payload.get("plan")
        vertices = plan.get("vertices") if isinstance(plan, dict) else None
        self.planned = len(vertices) if isinstance(vertices, list) else None

    def _marker(self, payload: dict[str, Any], start: int, data_start: int, end: int) -> None:
        vertex = payload.get("vertex")
        if self.checked:
            actual = f"{zlib.crc32(memoryview(self.data)[self.covered_from : data_start]):08x}"
            if payload.get("crc32") != actual:
                raise _Stop("corrupt", f"checksum mismatch over bytes {self.covered_from}-{data_start}", self.covered_from)
        expected = self.next_vertex
        if expected is None or vertex != expected:
            raise _Stop("corrupt", f"vertex-completed marker of vertex {vertex}, expected {expected}", start)
        if self.checked and payload.get("contacts") != self.contact_counts.get(expected):
            raise _Stop("corrupt", f"marker of vertex {expected} counts {payload.get('contacts')} contacts, the vertex has "
                        f"{self.contact_counts.get(expected)}", start)  # fmt: skip
        self.recovered.append(expected)
        self.next_vertex = expected + 1
        self.covered_from = end
        self.trusted = len(self.log.messages)

    def stop(self, reason: _Stop) -> None:
        """Record the damage; corrupt bytes also discard the unverified messages read before them."""
        vertex = self.next_vertex
        if vertex is not None and self.planned is not None and vertex >= self.planned:
            vertex = None
        self.log.damage = SessionDamage(self.path, reason.kind, reason.offset, reason.detail, vertex, tuple(self.recovered))
        self.log.truncated_tail = reason.kind == "truncated"
        if reason.kind == "corrupt":
            del self.log.messages[self.trusted :]


def read_session_file(path: str | os.PathLike[str], *, strict: bool = True) -> SessionLog:
    """Read a session file record by record, without needing its summary or footer.

    Reading stops at the first damage (``SessionLog.damage``): a file cut by a crash is read up to
    its last whole record; past corrupt bytes nothing is trusted that a checksum did not verify.
    ``strict=False`` returns a file damaged before its first message as a log with no messages.

    Raises
    ------
    SessionFileError
        If the file is missing, is not an MCAP file, is not an exploration session, or (``strict``)
        is damaged before its first message.
    """
    path = Path(path)
    if not path.is_file():
        raise SessionFileError(f"{path}: no such session file")
    data = path.read_bytes()
    stream = io.BytesIO(data)
    # No record can be longer than the file: a corrupt length fails at once instead of allocating it.
    records = StreamReader(stream, record_size_limit=max(len(data), 1)).records
    reading = _Reading(path, data)
    start = MAGIC_SIZE
    header_seen = False
    try:
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except _FRAMING_ERRORS as exc:
                if not header_seen:
                    raise SessionFileError(f"{path}: not an MCAP file ({exc})") from None
                raise _framing_stop(data, start, exc) from None
            header_seen = True
            end = stream.tell()
            if isinstance(record, Channel):
                reading.channels[record.id] = record
            elif isinstance(record, Message):
                # From its own length: the reader skips records of unknown type without yielding them.
                reading.message(record, end - RECORD_HEADER - MESSAGE_HEADER - len(record.data), end)
            elif isinstance(record, Footer):
                reading.log.complete = True
            start = end
    except _Stop as reason:
        reading.stop(reason)
    log = reading.log
    if not any(m.topic == "/session/config" for m in log.messages):
        if log.damage is not None:
            if not strict:
                log.messages.clear()
                return log
            raise SessionFileError(f"{log.damage}; nothing readable before it")
        raise SessionFileError(f"{path}: not an exploration session (no /session/config message)")
    return log
