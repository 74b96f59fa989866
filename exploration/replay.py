"""The replayed skin of a session file: its recorded raw stream through the skin driver's replay backend.

:func:`session_skin` hands the raw chunks of a session file (``/skin/raw``) and its recorded
acquisitions (``/skin/acquisition``) to the driver's :class:`~drivers.skin.replay.ReplaySkin`,
the same decoder and frame construction as the live serial or CAN driver. It answers the
controller's ``wait_frames`` calls with exactly the frames the live controller averaged: the k-th
call gets the frames of the k-th recorded acquisition, found by their sequence numbers and device
times. Forces are therefore recomputed from the raw stream; a different calibration or beta changes
the contacts, not the motions (those come from :class:`~exploration.armlog.ReplayArm`).

A raw chunk is stored as text: base64 of the serial bytes, or of a CAN message's byte form
(:func:`drivers.skin.record.can_message_to_bytes`, the one byte form of CAN messages).
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from typing import Any, Literal

from drivers.skin.base import SkinFrame, SkinIdentity
from drivers.skin.record import can_message_from_bytes, can_message_to_bytes
from drivers.skin.replay import ReplaySkin
from exploration.errors import SessionFileError


def encode_raw_chunk(chunk: Any) -> tuple[str, str]:
    """A raw chunk from the skin's raw-chunk hook as (transport, base64 text) for ``/skin/raw``.

    Serial chunks are bytes; a CAN chunk is a ``can.Message``, stored in its byte form
    (:func:`~drivers.skin.record.can_message_to_bytes`).
    """
    if isinstance(chunk, bytes | bytearray | memoryview):
        return "serial", base64.b64encode(bytes(chunk)).decode()
    return "can", base64.b64encode(can_message_to_bytes(chunk)).decode()


def decode_raw_chunk(transport: str, data: str, host_time_ns: int) -> Any:
    """Inverse of :func:`encode_raw_chunk`: bytes, or a ``can.Message`` (timestamp: host time in seconds)."""
    raw = base64.b64decode(data)
    if transport == "serial":
        return raw
    if transport == "can":
        return can_message_from_bytes(raw, host_time_ns)
    raise SessionFileError(f"unknown skin transport {transport!r} in the recording")


def _replay(
    raw: Sequence[dict[str, Any]],
    transport_hint: str,
    identity: SkinIdentity | None = None,
    acquisitions: Sequence[Sequence[tuple[int, int]]] | None = None,
) -> ReplaySkin:
    """The driver's replay skin on ``raw`` (``/skin/raw`` payloads), connected."""
    source = [
        (int(r["host_time_ns"]), decode_raw_chunk(r.get("transport", transport_hint), r["data"], int(r["host_time_ns"])))
        for r in raw
    ]
    transport: Literal["serial", "can"] = raw[0].get("transport", transport_hint) if raw else transport_hint  # type: ignore[assignment]
    skin = ReplaySkin(source, transport, timeout=5.0, identity=identity, acquisitions=acquisitions)
    skin.connect()
    return skin


def decode_recording(raw: Sequence[dict[str, Any]], transport_hint: str = "serial") -> list[SkinFrame]:
    """Every frame of a recorded raw stream, decoded by the skin driver's replay backend (no calibration)."""
    skin = _replay(raw, transport_hint)
    try:
        return list(skin.frames(timeout=5.0))
    finally:
        skin.close()


def session_skin(
    raw: Sequence[dict[str, Any]],
    acquisitions: Sequence[dict[str, Any]],
    identity: SkinIdentity,
    transport_hint: str = "serial",
) -> ReplaySkin:
    """A connected skin that serves a replayed controller the recorded acquisitions' frames.

    Parameters
    ----------
    raw
        The ``/skin/raw`` payloads, in order.
    acquisitions
        The ``/skin/acquisition`` payloads, in order.
    identity
        The recorded skin identity.

    What it does not model: timing. ``wait_frames`` returns the recorded acquisition's frames whatever the
    clock says, and ``latest()`` is the last frame handed out.
    """
    keys = [list(zip(a["sequences"], a["device_time_us"], strict=True)) for a in acquisitions]
    return _replay(raw, transport_hint, identity, keys)
