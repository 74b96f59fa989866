"""Session files: append-only, crash-safe MCAP recordings of an exploration.

The file is an *unchunked* MCAP (every record written as it comes, no chunk held in
memory) with JSON messages, each channel carrying a JSON Schema, so Foxglove and the
``mcap`` CLI can open it. Records are collected in memory and appended to the file
with one ``write`` at least every ``flush_interval`` (50 ms) by a flusher thread (and
by any writer that finds the buffer overdue), and immediately after every
vertex-completed marker; a process killed at any moment
therefore loses at most the last 100 ms, and what is on disk always ends at a record
boundary (or inside the last record, which readers drop). The summary and footer
are written by :meth:`SessionWriter.close`; a file without them (a crash) is read
record by record from the start, which the readers here do always.

Integrity (format 2): every vertex-completed marker carries the CRC-32 of the file's
bytes from the end of the previous marker (the start of the file for the first) to the
start of its own data (its record header included), and its contact count must match
the vertex's contacts, so every byte a completed vertex depends on (the session's
start, its raw skin stream, arm calls, contacts, the marker itself) is checked. A reader stops
at the first damage (a record it cannot frame or decode, a checksum that does not
match) and keeps what was verified before it; :class:`SessionDamage` says where.

Log times are host ``time.monotonic_ns()``; device clocks are inside the payloads.
Float values are written with Python's shortest round-trip repr, so every float64
read back is bit-identical to the one written (replay depends on this).
"""

from __future__ import annotations

import base64
import io
import json
import os
import struct
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.writer import CompressionType, Writer

from exploration.errors import SessionFileError

RecordListener = Callable[[str, dict[str, Any], int], None]

FORMAT_VERSION = 2
#: formats this version reads; 1 has no checksums (its damage is found only where records cannot be read)
READABLE_FORMATS = (1, 2)
PROFILE = "vtac-exploration"
VERTEX_DONE = "/exploration/vertex_done"
RECOGNITION = "/exploration/recognition"
_RECORD_HEADER = 9  # opcode (1 byte) and record length (8 bytes) before every record
_MESSAGE_HEADER = 22  # channel id, sequence, log time, publish time before a message's data
_CRC_PLACEHOLDER = "0" * 8  # a marker's crc32: 8 lowercase hex digits

_MATRIX4 = {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}}
_VECTOR = {"type": "array", "items": {"type": "number"}}
_ARM_STATE = {
    "type": "object",
    "description": "ArmState: what the arm measured. Metres, newtons, seconds (arm clock).",
    "properties": {
        "time_s": {"type": "number"},
        "T_base_ee": _MATRIX4,
        "wrench": _VECTOR,
        "T_base_ee_commanded": _MATRIX4,
        "host_time_ns": {"type": "integer"},
        "fault": {"type": ["string", "null"]},
    },
    "required": ["time_s", "T_base_ee", "wrench", "T_base_ee_commanded"],
}

# topic -> (schema name, JSON Schema); docs/exploration.md describes each channel.
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/session/config": (
        "vtac.SessionStart",
        {
            "type": "object",
            "description": "First message of every file: configuration, plan, devices, segment of the session.",
            "properties": {
                "format_version": {"type": "integer"},
                "segment": {"type": "integer", "description": "0 for a new session, n for its n-th resumption"},
                "first_vertex": {"type": "integer", "description": "plan index this segment starts at"},
                "wall_time": {"type": "string", "description": "ISO 8601 UTC start time"},
                "config": {"type": "object"},
                "plan": {"type": "object"},
                "T_ee_skin": _MATRIX4,
                "skin": {"type": "object", "description": "identity and transport of the skin"},
                "arm": {"type": "object", "description": "type and safety limits of the arm"},
                "world": {"type": ["object", "null"], "description": "simulated world set-up, when simulated"},
            },
            "required": ["format_version", "segment", "first_vertex", "config", "plan"],
        },
    ),
    "/session/calibration": (
        "vtac.Calibration",
        {
            "type": "object",
            "description": "Calibration in use: source file and its content, module positions used for points.",
            "properties": {
                "serial_number": {"type": ["string", "null"]},
                "source": {"type": ["string", "null"]},
                "content": {"type": ["string", "null"], "description": "the calibration file verbatim"},
                "module_positions_ee": {"type": "array"},
            },
            "required": ["module_positions_ee"],
        },
    ),
    "/skin/raw": (
        "vtac.SkinRawChunk",
        {
            "type": "object",
            "description": "Bytes (serial) or frames (CAN) exactly as read from the skin's transport.",
            "properties": {
                "host_time_ns": {"type": "integer", "description": "time.monotonic_ns() when read"},
                "transport": {"type": "string", "enum": ["serial", "can"]},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
            "required": ["host_time_ns", "transport", "data"],
        },
    ),
    "/skin/acquisition": (
        "vtac.SkinAcquisition",
        {
            "type": "object",
            "description": "Which decoded frames the controller averaged (tare: off contact above the vertex; contact).",
            "properties": {
                "vertex": {"type": "integer"},
                "purpose": {"type": "string", "enum": ["tare", "contact"]},
                "sequences": {"type": "array", "items": {"type": "integer"}},
                "device_time_us": {"type": "array", "items": {"type": "integer"}},
                "host_time_ns": {"type": "array", "items": {"type": "integer"}},
            },
            "required": ["vertex", "purpose", "sequences", "device_time_us"],
        },
    ),
    "/arm/command": (
        "vtac.ArmCommand",
        {
            "type": "object",
            "description": "A call made to the arm, before it was sent: move_to, press, set_impedance, stop, recover, state.",
            "properties": {"call": {"type": "string"}, "index": {"type": "integer"}, "args": {"type": "object"}},
            "required": ["call", "index", "args"],
        },
    ),
    "/arm/result": (
        "vtac.ArmResult",
        {
            "type": "object",
            "description": "What the call returned (measured state, press result) or the error it raised.",
            "properties": {
                "call": {"type": "string"},
                "index": {"type": "integer"},
                "state": {"oneOf": [_ARM_STATE, {"type": "null"}]},
                "press": {"type": ["object", "null"]},
                "error": {"type": ["object", "null"]},
            },
            "required": ["call", "index"],
        },
    ),
    "/arm/state": ("vtac.ArmState", _ARM_STATE),
    "/exploration/contacts": (
        "vtac.Contacts",
        {
            "type": "object",
            "description": "Contacts of one press: modules >= beta, base-frame points (m), mean skin-frame forces (N).",
            "properties": {
                "vertex": {"type": "integer"},
                "modules": {"type": "array", "items": {"type": "integer"}},
                "points": {"type": "array"},
                "forces": {"type": "array"},
                "T_base_ee": _MATRIX4,
                "press": {"type": "object"},
            },
            "required": ["vertex", "modules", "points", "forces", "T_base_ee"],
        },
    ),
    "/exploration/vertex_done": (
        "vtac.VertexDone",
        {
            "type": "object",
            "description": "Vertex completed: its contacts are final and the arm is back at approach height.",
            "properties": {
                "vertex": {"type": "integer"},
                "contacts": {"type": "integer"},
                "crc32": {
                    "type": "string",
                    "pattern": "^[0-9a-f]{8}$",
                    "description": "CRC-32 (zlib, 8 hex digits) of the file's bytes from the end of the previous marker "
                    "(or the start of the file) to the start of this marker's data (its own record header included)",
                },
            },
            "required": ["vertex", "contacts", "crc32"],
        },
    ),
    # -- anytime recognition (vtac explore --model): the posterior after every press -----------------
    "/exploration/recognition": (
        "vtac.Posterior",
        {
            "type": "object",
            "description": "Recognition from the contacts so far, after the press at vertex (before its completed marker).",
            "properties": {
                "vertex": {"type": "integer"},
                "presses": {"type": "integer"},
                "planned": {"type": "integer"},
                "label": {"type": ["string", "null"], "description": "top class (null: nothing to describe yet)"},
                "confidence": {"type": ["number", "null"], "description": "its calibrated probability"},
                "unknown": {"type": ["number", "null"], "description": "P(unknown object)"},
                "rejected": {"type": "boolean"},
                "decided": {"type": "boolean", "description": "the stop rule holds: the session ends after this press"},
                "update_ms": {"type": "number"},
                "probabilities": {"type": "object"},
            },
            "required": ["vertex", "presses", "label", "decided"],
        },
    ),
    # -------------------------------------------------------------------------------------------------
    "/exploration/event": (
        "vtac.SessionEvent",
        {
            "type": "object",
            "description": "start, warning (e.g. a tare rejected for load), abort (reason, vertex, message), end of a segment.",
            "properties": {
                "kind": {"type": "string", "enum": ["start", "warning", "abort", "end"]},
                "vertex": {"type": ["integer", "null"]},
                "reason": {"type": ["string", "null"]},
                "message": {"type": ["string", "null"]},
            },
            "required": ["kind"],
        },
    ),
}


class _AppendBuffer:
    """The stream the MCAP writer writes into: bytes gather in memory until :meth:`drain`.

    ``tell()`` counts every byte ever written, so the writer's offsets match the file;
    :meth:`take_crc` gives the CRC-32 of the bytes written since its previous call.
    """

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._pending = bytearray()
        self._position = 0
        self._crc = 0

    def write(self, data: bytes) -> int:
        self._pending += data
        self._position += len(data)
        self._crc = zlib.crc32(data, self._crc)
        return len(data)

    def take_crc(self) -> int:
        crc, self._crc = self._crc, 0
        return crc

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        pass  # the session writer decides when bytes reach the file

    def close(self) -> None:
        pass

    def drain(self) -> None:
        data, self._pending = bytes(self._pending), bytearray()
        offset = 0
        while offset < len(data):
            offset += os.write(self._fd, data[offset:])


class SessionWriter:
    """Append-only MCAP session file; thread-safe (the skin's reader thread records raw chunks).

    Parameters
    ----------
    path : path
        File to create (an existing file is an error: a session is never overwritten).
    flush_interval : float
        Seconds between appends of the in-memory records to the file (<= 0.1 for the crash guarantee).
    """

    def __init__(self, path: str | os.PathLike[str], flush_interval: float = 0.05) -> None:
        if not 0 < flush_interval <= 0.1:
            raise ValueError("flush_interval must be in (0, 0.1] s")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except FileExistsError:
            raise SessionFileError(f"{self.path}: session file exists; a session is never overwritten") from None
        self._buffer = _AppendBuffer(self._fd)
        self._writer = Writer(
            self._buffer,  # type: ignore[arg-type]
            use_chunking=False,
            compression=CompressionType.NONE,
        )
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._closed = False
        self._flush_error: BaseException | None = None
        self.messages_written = 0
        self._listeners: list[RecordListener] = []
        self._flush_interval = flush_interval
        self._last_drain = time.monotonic()
        with self._lock:
            self._writer.start(profile=PROFILE, library="vtac")
            # Every channel up front: a channel registered later would sit in the writer's record builder,
            # outside the bytes a vertex marker's checksum covers, until the next message is written.
            for topic in CHANNELS:
                self._channel(topic)
            self._drain_locked()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="session-flusher", daemon=True)
        self._flusher.start()

    def _flush_loop(self) -> None:
        try:
            while not self._stop.wait(self._flush_interval):
                self.flush()
        except BaseException as exc:  # reported by the next write or close: never die silently
            self._flush_error = exc

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            name, schema = CHANNELS[topic]
            schema_id = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channel = self._writer.register_channel(topic, "json", schema_id)
            self._channels[topic] = channel
        return channel

    def write(self, topic: str, payload: dict[str, Any], log_time_ns: int | None = None, flush: bool = False) -> None:
        """Append one JSON message on a known channel (log time: host monotonic ns, now by default).

        A vertex-completed marker gets its ``crc32`` here (see the module docstring).
        """
        if self._flush_error is not None:
            raise SessionFileError(f"{self.path}: cannot write the session file ({self._flush_error})")
        marker = topic == VERTEX_DONE
        data = b"" if marker else json.dumps(payload, separators=(",", ":"), allow_nan=True).encode()
        now = time.monotonic_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._closed:
                raise SessionFileError(f"{self.path}: session file is closed")
            channel = self._channel(topic)
            if marker:
                data = self._sealed_marker(payload, channel, now)
            self._writer.add_message(channel, log_time=now, data=data, publish_time=now, sequence=0)
            if marker:
                self._buffer.take_crc()  # the next marker covers the bytes after this one
            self.messages_written += 1
            for listener in self._listeners:  # under the lock: listeners see the messages in file order
                listener(topic, payload, now)
            # The flusher thread may be starved on a busy host: writers drain an overdue buffer themselves.
            if flush or time.monotonic() - self._last_drain >= self._flush_interval:
                self._drain_locked()

    def add_listener(self, callback: RecordListener) -> None:
        """Call ``callback(topic, payload, log_time_ns)`` after every message written (e.g. a live view).

        It runs on the writing thread, under the writer's lock: it must be quick and must not write here.
        """
        with self._lock:
            self._listeners = [*self._listeners, callback]

    def remove_listener(self, callback: RecordListener) -> None:
        with self._lock:
            self._listeners = [c for c in self._listeners if c is not callback]

    def _sealed_marker(self, payload: dict[str, Any], channel: int, log_time_ns: int) -> bytes:
        """A marker's JSON with its ``crc32``: of the bytes since the previous marker and of its own record header."""
        body = json.dumps({**payload, "crc32": _CRC_PLACEHOLDER}, separators=(",", ":")).encode()
        # The header the MCAP writer puts before the data (opcode, length, channel, sequence 0, log and publish
        # times): fixed-width crc digits keep the length known before the crc is.
        header = struct.pack("<BQHIQQ", Opcode.MESSAGE, _MESSAGE_HEADER + len(body), channel, 0, log_time_ns, log_time_ns)
        crc = zlib.crc32(header, self._buffer.take_crc())
        return body.replace(f'"{_CRC_PLACEHOLDER}"'.encode(), f'"{crc:08x}"'.encode())

    def write_raw_skin(self, data: bytes, host_time_ns: int, transport: str) -> None:
        """Record a chunk of the skin's raw stream as read from its transport."""
        payload = {"host_time_ns": host_time_ns, "transport": transport, "data": base64.b64encode(data).decode()}
        self.write("/skin/raw", payload, log_time_ns=host_time_ns)

    def _drain_locked(self) -> None:
        self._buffer.drain()
        self._last_drain = time.monotonic()

    def flush(self, fsync: bool = False) -> None:
        """Append everything written so far to the file (optionally fsync for power loss)."""
        with self._lock:
            if self._closed:
                return
            self._drain_locked()
            if fsync:
                os.fsync(self._fd)

    def close(self) -> None:
        """Write the summary and footer, flush and close; idempotent."""
        self._stop.set()
        if threading.current_thread() is not self._flusher:
            self._flusher.join(timeout=5.0)
        with self._lock:
            if self._closed:
                return
            try:
                self._writer.finish()
                self._buffer.drain()
                os.fsync(self._fd)
            finally:
                self._closed = True
                os.close(self._fd)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    if rest < _RECORD_HEADER:
        return _Stop("truncated", f"the file ends {rest} bytes into a record header", offset)
    opcode = data[offset]
    length = int.from_bytes(data[offset + 1 : offset + _RECORD_HEADER], "little")
    if opcode in Opcode._value2member_map_ and _RECORD_HEADER + length > rest:
        return _Stop("truncated", f"the last record is cut: {rest} of its {_RECORD_HEADER + length} bytes", offset)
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
                reading.message(record, end - _RECORD_HEADER - _MESSAGE_HEADER - len(record.data), end)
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


def session_segments(session: str | os.PathLike[str]) -> list[Path]:
    """The files of a session, in order: ``session.mcap`` then ``session.resume-N.mcap``.

    ``session`` is the session directory or any of its files.
    """
    session = Path(session)
    directory = session if session.is_dir() else session.parent
    first = directory / "session.mcap"
    if session.is_file() and session.name != "session.mcap" and not session.name.startswith("session.resume-"):
        return [session]  # a lone session file under another name
    if not first.is_file():
        raise SessionFileError(f"{session}: no session.mcap here")
    resumes = sorted(directory.glob("session.resume-*.mcap"), key=lambda p: int(p.name.split("-")[1].split(".")[0]))
    return [first, *resumes]


def next_segment_path(directory: Path) -> Path:
    """Where the next resumption of the session in ``directory`` is recorded."""
    existing = session_segments(directory)
    return directory / f"session.resume-{len(existing)}.mcap"
