"""Recording the raw skin stream with host timestamps, and reading recordings back.

Serial recordings (``.vtskin``) keep every chunk of bytes the driver read, in an open
format (docs/skin-protocol.md, "Raw serial recordings")::

    b"VTSKINRAW 1\\n"                       magic and format version
    JSON object + b"\\n"                     metadata (transport, identity, url, ...)
    repeated: int64 host_time_ns, uint32 n (little-endian), n bytes

CAN recordings use python-can's log writers, chosen by suffix (``.log`` candump,
``.blf``, ``.asc``, ...) with the host's monotonic time (seconds) as message timestamp.

A recorder is a raw listener: ``skin.add_raw_listener(recorder)``; exploration instead
stores the chunks in its MCAP session file (bytes, or :func:`can_message_to_bytes` for CAN,
the one byte form of a CAN message) and replays them through
:class:`~drivers.skin.replay.ReplaySkin`.
"""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from drivers.errors import ConfigError, SkinFrameError
from outputs import PendingOutput

RAW_MAGIC = b"VTSKINRAW 1\n"
RAW_SUFFIX = ".vtskin"
#: python-can log formats it both writes and reads back (a replay must be able to open the recording)
CAN_LOG_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")
_RECORD = struct.Struct("<qI")
_CAN_RECORD = struct.Struct("<IB")  # arbitration id, flags; then the data bytes (can_message_to_bytes)
_FLAG_EXTENDED, _FLAG_ERROR, _FLAG_REMOTE = 0x01, 0x02, 0x04


class RawRecorder(Protocol):
    def __call__(self, host_time_ns: int, chunk: Any) -> None: ...

    def close(self) -> None: ...


def transport_of(path: str | Path) -> str:
    """``"serial"`` for ``.vtskin`` files, ``"can"`` for any other suffix (python-can log formats)."""
    return "serial" if Path(path).suffix.lower() == RAW_SUFFIX else "can"


def check_recording_path(path: str | Path, transport: str) -> None:
    """Refuse, before any device is opened, a file name that ``transport``'s recorder cannot write.

    ``transport`` is ``"serial"`` (a ``.vtskin`` file) or ``"can"`` (a python-can log, optionally ``.gz``).
    """
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes[-1:] == [".gz"]:  # python-can compresses its logs by this suffix
        suffixes = suffixes[:-1]
    suffix = suffixes[-1] if suffixes else ""
    given = suffix or "a file without suffix"
    if transport == "serial":
        if suffix != RAW_SUFFIX:
            raise ConfigError(f"{path}: a serial skin records to a {RAW_SUFFIX} file, not {given}")
    elif suffix not in CAN_LOG_SUFFIXES:
        raise ConfigError(f"{path}: a CAN skin records to a python-can log ({', '.join(CAN_LOG_SUFFIXES)}), not {given}")


class SerialRawWriter:
    """Writes ``(host_time_ns, bytes)`` chunks to a ``.vtskin`` file; thread-safe.

    The chunks go to a temporary file beside ``path`` that :meth:`close` flushes to disk and
    renames to ``path`` (:class:`outputs.PendingOutput`): an existing file is replaced only
    with ``overwrite``, and only by a complete recording.
    """

    def __init__(self, path: str | Path, metadata: dict[str, Any] | None = None, *, overwrite: bool = True) -> None:
        self.path = Path(path)
        self._output = PendingOutput(self.path, overwrite=overwrite)
        self._file: BinaryIO | None = open(self._output.temporary, "wb")  # noqa: SIM115 - closed by close()
        self._lock = threading.Lock()
        self._file.write(RAW_MAGIC)
        self._file.write(json.dumps({"transport": "serial", **(metadata or {})}).encode() + b"\n")
        self.chunks = 0

    def __call__(self, host_time_ns: int, chunk: Any) -> None:
        data = bytes(chunk)
        with self._lock:
            if self._file is None:
                return
            self._file.write(_RECORD.pack(host_time_ns, len(data)) + data)
            self.chunks += 1

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
                self._output.commit()


class CanLogWriter:
    """Writes ``(host_time_ns, can.Message)`` to a python-can log chosen by suffix.

    Like :class:`SerialRawWriter`, into a temporary file (same suffix) renamed to ``path`` on close.
    """

    def __init__(self, path: str | Path, *, overwrite: bool = True) -> None:
        import can

        self.path = Path(path)
        self._output = PendingOutput(self.path, overwrite=overwrite)
        try:
            self._logger: Any = can.Logger(str(self._output.temporary))
        except BaseException:
            self._output.discard()
            raise
        self._lock = threading.Lock()
        self.chunks = 0

    def __call__(self, host_time_ns: int, chunk: Any) -> None:
        import can

        message = chunk if isinstance(chunk, can.Message) else can_message_from_bytes(bytes(chunk))
        stamped = can.Message(
            timestamp=host_time_ns / 1e9, arbitration_id=message.arbitration_id, is_extended_id=message.is_extended_id,
            is_remote_frame=message.is_remote_frame, is_error_frame=message.is_error_frame, dlc=message.dlc,
            data=message.data, channel=message.channel, is_rx=True,
        )
        with self._lock:
            if self._logger is None:
                return
            self._logger.on_message_received(stamped)
            self.chunks += 1

    def close(self) -> None:
        with self._lock:
            if self._logger is not None:
                self._logger.stop()  # writers buffer: without stop() the file may stay empty
                self._logger = None
                self._output.commit()


def open_recorder(
    path: str | Path, metadata: dict[str, Any] | None = None, *, overwrite: bool = True
) -> SerialRawWriter | CanLogWriter:
    """A recorder for ``path``: ``.vtskin`` raw serial bytes, otherwise a python-can log format.

    Nothing appears at ``path`` before the recorder is closed; an existing file is replaced only with ``overwrite``.
    """
    if transport_of(path) == "serial":
        return SerialRawWriter(path, metadata, overwrite=overwrite)
    return CanLogWriter(path, overwrite=overwrite)


def read_raw_metadata(path: str | Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        _check_magic(f)
        return json.loads(f.readline())


def read_raw_serial(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """``(host_time_ns, bytes)`` chunks of a ``.vtskin`` recording; a truncated last record (crash) is ignored."""
    with open(path, "rb") as f:
        _check_magic(f)
        f.readline()
        while True:
            head = f.read(_RECORD.size)
            if len(head) < _RECORD.size:
                return
            host_time_ns, n = _RECORD.unpack(head)
            data = f.read(n)
            if len(data) < n:
                return
            yield host_time_ns, data


def _check_magic(f: BinaryIO) -> None:
    magic = f.read(len(RAW_MAGIC))
    if magic != RAW_MAGIC:
        raise ConfigError(f"{getattr(f, 'name', 'file')} is not a raw skin recording (magic {magic!r})")


def read_can_log(path: str | Path) -> Iterator[tuple[int, Any]]:
    """``(host_time_ns, can.Message)`` of a python-can log; host times back to the microseconds they were written in."""
    import can

    for message in can.LogReader(str(path)):
        yield int(round(message.timestamp * 1e6)) * 1000, message


def read_recording(path: str | Path) -> Iterator[tuple[int, Any]]:
    if not Path(path).exists():
        raise FileNotFoundError(f"no such recording: {path}")
    return read_raw_serial(path) if transport_of(path) == "serial" else read_can_log(path)


def can_message_to_bytes(message: Any) -> bytes:
    """The byte form of a ``can.Message`` in session files (``/skin/raw``) and in a replay's source of chunks.

    ``id`` u32 little-endian, ``flags`` u8 (1: extended identifier, 2: error frame, 4: remote frame),
    then the data bytes (their number is the record's length less 5). Lossless for every frame the
    skin's CAN protocol uses (a remote frame's data length code is not kept: the skin sends none).
    """
    flags = (
        (_FLAG_EXTENDED if message.is_extended_id else 0)
        | (_FLAG_ERROR if message.is_error_frame else 0)
        | (_FLAG_REMOTE if message.is_remote_frame else 0)
    )
    return _CAN_RECORD.pack(int(message.arbitration_id), flags) + bytes(message.data)


def can_message_from_bytes(data: bytes, host_time_ns: int | None = None) -> Any:
    """Inverse of :func:`can_message_to_bytes`: a ``can.Message`` (timestamp: ``host_time_ns`` in seconds, if given)."""
    import can

    if len(data) < _CAN_RECORD.size:
        raise SkinFrameError(f"CAN record of {len(data)} bytes, shorter than its {_CAN_RECORD.size}-byte header")
    arbitration_id, flags = _CAN_RECORD.unpack_from(data)
    return can.Message(
        timestamp=0.0 if host_time_ns is None else host_time_ns / 1e9,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & _FLAG_EXTENDED),
        is_error_frame=bool(flags & _FLAG_ERROR),
        is_remote_frame=bool(flags & _FLAG_REMOTE),
        data=data[_CAN_RECORD.size :],
    )
