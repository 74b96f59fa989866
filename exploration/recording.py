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

Log times are host ``time.monotonic_ns()``; device clocks are inside the payloads.
Float values are written with Python's shortest round-trip repr, so every float64
read back is bit-identical to the one written (replay depends on this).
"""

from __future__ import annotations

import base64
import json
import os
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from exploration.errors import SessionFileError

FORMAT_VERSION = 1
PROFILE = "vtac-exploration"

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
            "properties": {"vertex": {"type": "integer"}, "contacts": {"type": "integer"}},
            "required": ["vertex", "contacts"],
        },
    ),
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

    ``tell()`` counts every byte ever written, so the writer's offsets match the file.
    """

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._pending = bytearray()
        self._position = 0

    def write(self, data: bytes) -> int:
        self._pending += data
        self._position += len(data)
        return len(data)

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
        self._flush_interval = flush_interval
        self._last_drain = time.monotonic()
        with self._lock:
            self._writer.start(profile=PROFILE, library="vtac")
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
        """Append one JSON message on a known channel (log time: host monotonic ns, now by default)."""
        if self._flush_error is not None:
            raise SessionFileError(f"{self.path}: cannot write the session file ({self._flush_error})")
        data = json.dumps(payload, separators=(",", ":"), allow_nan=True).encode()
        now = time.monotonic_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._closed:
                raise SessionFileError(f"{self.path}: session file is closed")
            self._writer.add_message(self._channel(topic), log_time=now, data=data, publish_time=now)
            self.messages_written += 1
            # The flusher thread may be starved on a busy host: writers drain an overdue buffer themselves.
            if flush or time.monotonic() - self._last_drain >= self._flush_interval:
                self._drain_locked()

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


@dataclass
class SessionLog:
    """All messages of one session file, in file order."""

    path: Path
    messages: list[LoggedMessage] = field(default_factory=list)
    complete: bool = False  # footer read: the file was closed properly
    truncated_tail: bool = False  # the last record was cut (a crash mid-write)

    def topic(self, topic: str) -> list[dict[str, Any]]:
        return [m.payload for m in self.messages if m.topic == topic]

    def first(self, topic: str) -> dict[str, Any]:
        for message in self.messages:
            if message.topic == topic:
                return message.payload
        raise SessionFileError(f"{self.path}: no {topic} message")


def _records(path: Path) -> Iterator[object]:
    with open(path, "rb") as handle:
        reader = StreamReader(handle, record_size_limit=1 << 30)
        yield from reader.records


def read_session_file(path: str | os.PathLike[str]) -> SessionLog:
    """Read a session file record by record, without needing its summary or footer.

    A file cut by a crash is read up to its last whole record.

    Raises
    ------
    SessionFileError
        If the file is missing, is not an MCAP file, or is not an exploration session.
    """
    path = Path(path)
    if not path.is_file():
        raise SessionFileError(f"{path}: no such session file")
    log = SessionLog(path)
    channels: dict[int, Channel] = {}
    header_seen = False
    try:
        for record in _records(path):
            header_seen = True
            if isinstance(record, Schema):
                continue
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise SessionFileError(f"{path}: message on unknown channel {record.channel_id}")
                try:
                    payload = json.loads(record.data)
                except ValueError:
                    log.truncated_tail = True
                    break
                log.messages.append(LoggedMessage(channel.topic, record.log_time, payload))
            elif isinstance(record, Footer):
                log.complete = True
    except McapError as exc:
        if not header_seen:
            raise SessionFileError(f"{path}: not an MCAP file ({exc})") from None
        log.truncated_tail = True
    except (ValueError, UnicodeDecodeError, IndexError, EOFError, struct.error) as exc:
        if not header_seen:
            raise SessionFileError(f"{path}: not an MCAP file ({exc})") from None
        log.truncated_tail = True
    if not any(m.topic == "/session/config" for m in log.messages):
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
