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
match) and keeps what was verified before it (:mod:`exploration.recording_reader`). The topics and their
JSON Schemas are in :mod:`exploration.recording_schema`.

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
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from exploration.errors import SessionFileError
from exploration.recording_schema import (
    CHANNELS,
    MESSAGE_HEADER,
    PROFILE,
    VERTEX_DONE,
)

RecordListener = Callable[[str, dict[str, Any], int], None]

_CRC_PLACEHOLDER = "0" * 8  # a marker's crc32: 8 lowercase hex digits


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
        header = struct.pack("<BQHIQQ", Opcode.MESSAGE, MESSAGE_HEADER + len(body), channel, 0, log_time_ns, log_time_ns)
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
