"""Replay devices built from a session file: the recorded raw skin stream through the real decoder.

:class:`ReplaySkin` decodes every raw chunk of a session file with the skin driver's
own replay backend (``make_skin(SkinConfig(type="replay"), source=...)``, the same
decoder and frame construction as the live serial or CAN driver), then answers the
controller's ``wait_frames`` calls with exactly the frames the live controller
averaged: the k-th call gets the frames of the k-th recorded acquisition, found by
their sequence numbers and device times. Forces are therefore recomputed from the
raw stream; a different calibration or beta changes the contacts, not the motions
(those come from :class:`~exploration.armlog.ReplayArm`).
"""

from __future__ import annotations

import base64
from collections.abc import Iterator, Sequence
from typing import Any

from drivers.skin.base import FrameCallback, SkinCounters, SkinFrame, SkinIdentity
from exploration.errors import ReplayMismatch, SessionFileError


def encode_raw_chunk(chunk: Any) -> tuple[str, str]:
    """A raw chunk from the skin's raw-chunk hook as (transport, base64 text) for ``/skin/raw``.

    Serial chunks are bytes; a CAN chunk is a ``can.Message``, stored as
    ``id (4 bytes LE) | flags (1: extended, 2: error frame, 4: remote) | data``.
    """
    if isinstance(chunk, bytes | bytearray | memoryview):
        return "serial", base64.b64encode(bytes(chunk)).decode()
    flags = (1 if chunk.is_extended_id else 0) | (2 if chunk.is_error_frame else 0) | (4 if chunk.is_remote_frame else 0)
    packed = int(chunk.arbitration_id).to_bytes(4, "little") + bytes([flags]) + bytes(chunk.data)
    return "can", base64.b64encode(packed).decode()


def decode_raw_chunk(transport: str, data: str, host_time_ns: int) -> Any:
    """Inverse of :func:`encode_raw_chunk`: bytes, or a ``can.Message`` (timestamp: host time in seconds)."""
    raw = base64.b64decode(data)
    if transport == "serial":
        return raw
    if transport == "can":
        import can

        flags = raw[4]
        return can.Message(
            timestamp=host_time_ns / 1e9,
            arbitration_id=int.from_bytes(raw[:4], "little"),
            is_extended_id=bool(flags & 1),
            is_error_frame=bool(flags & 2),
            is_remote_frame=bool(flags & 4),
            data=raw[5:],
        )
    raise SessionFileError(f"unknown skin transport {transport!r} in the recording")


def decode_recording(raw: Sequence[dict[str, Any]], transport_hint: str = "serial") -> list[SkinFrame]:
    """Every frame of a recorded raw stream, decoded by the skin driver's replay backend (no calibration)."""
    from drivers.skin.config import SkinConfig, make_skin

    source = [
        (int(r["host_time_ns"]), decode_raw_chunk(r.get("transport", transport_hint), r["data"], int(r["host_time_ns"])))
        for r in raw
    ]
    transport = raw[0].get("transport", transport_hint) if raw else transport_hint
    skin = make_skin(SkinConfig(type="replay", timeout=5.0, replay_transport=transport), source=source)  # type: ignore[arg-type]
    frames: list[SkinFrame] = []
    skin.connect()
    try:
        frames.extend(skin.frames(timeout=5.0))
    finally:
        skin.close()
    return frames


class ReplaySkin:
    """A :class:`~drivers.skin.base.Skin` that serves recorded frames to a replayed controller.

    Parameters
    ----------
    frames
        All decoded frames of the recording, in order.
    acquisitions
        The ``/skin/acquisition`` payloads, in order.
    identity
        The recorded skin identity.

    What it does not model: timing. ``wait_frames`` returns the recorded acquisition's frames whatever the
    clock says, and ``latest()`` is the last frame handed out.
    """

    def __init__(self, frames: Sequence[SkinFrame], acquisitions: Sequence[dict[str, Any]], identity: SkinIdentity) -> None:
        self._frames = list(frames)
        self._index = {(f.sequence, f.device_time_us): i for i, f in enumerate(self._frames)}
        self._acquisitions = list(acquisitions)
        self._position = 0
        self._identity = identity
        self._latest: SkinFrame | None = None
        self._listeners: list[FrameCallback] = []
        self._counters = SkinCounters()
        self._calibration: Any = None

    @property
    def remaining(self) -> int:
        return len(self._acquisitions) - self._position

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> ReplaySkin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def identify(self) -> SkinIdentity:
        return self._identity

    def set_calibration(self, calibration: Any) -> None:
        self._calibration = calibration

    def add_listener(self, callback: FrameCallback) -> None:
        self._listeners.append(callback)

    def latest(self) -> SkinFrame | None:
        return self._latest

    @property
    def counters(self) -> SkinCounters:
        return self._counters

    def frames(self, timeout: float | None = None) -> Iterator[SkinFrame]:
        yield from self._frames

    def wait_frames(self, n: int, timeout: float) -> list[SkinFrame]:
        if self._position >= len(self._acquisitions):
            raise ReplayMismatch("replay asked for skin frames after the last recorded acquisition")
        acquisition = self._acquisitions[self._position]
        keys = list(zip(acquisition["sequences"], acquisition["device_time_us"], strict=True))
        if len(keys) != n:
            raise ReplayMismatch(
                f"replay asked for {n} frames where the recording averaged {len(keys)} (acquisition {self._position})"
            )
        out = []
        for key in keys:
            index = self._index.get((int(key[0]), int(key[1])))
            if index is None:
                raise ReplayMismatch(f"frame {key[0]} of acquisition {self._position} is not in the recorded raw stream")
            out.append(self._frames[index])
        self._position += 1
        self._counters.frames += len(out)
        for frame in out:
            self._latest = frame
            for callback in self._listeners:
                callback(frame)
        return out
