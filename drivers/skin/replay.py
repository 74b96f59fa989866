"""Replay: a recorded raw skin stream played back through the same decoders as the live drivers.

The replay skin is pulled by its consumer: ``frames()`` / ``wait_frames()`` read the
recording as fast as the consumer takes frames (``pace=False``) or at the recorded
pace (``pace=True``, ``speed`` times faster), sleeping on an injectable clock so tests
never sleep. :meth:`ReplaySkin.play` pushes a whole recording to the listeners instead.
Every frame gets the host time recorded with the chunk that completed it, so a
replay of a recording yields frames identical to the ones the live driver produced.

Given the recorded *acquisitions* (the ``(sequence, device_time_us)`` keys of the frames each
``wait_frames`` call of a live session returned), the replay serves a replayed session instead:
the k-th ``wait_frames`` call returns the frames of the k-th acquisition, found by their keys in
the decoded recording, whatever the clock says (:class:`~drivers.errors.SkinReplayMismatch` when
the recording does not hold them).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

from drivers.errors import ConfigError, SkinEndOfStream, SkinError, SkinReplayMismatch
from drivers.skin.base import SkinFrame, SkinIdentity
from drivers.skin.can_codec import CanCycleDecoder, decode_can_response
from drivers.skin.codec import SerialStreamDecoder, parse_identity
from drivers.skin.config import ReplaySkinConfig
from drivers.skin.frames import MessageType, Packet, SkinSample
from drivers.skin.record import can_message_from_bytes, read_raw_metadata, read_recording, transport_of
from drivers.skin.stream import StreamingSkin


class Clock(Protocol):
    def monotonic_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


class ReplaySkin(StreamingSkin):
    """A :class:`~drivers.skin.base.Skin` playing ``source``: ``(host_time_ns, chunk)`` pairs.

    ``chunk`` is ``bytes`` for ``transport="serial"``, a ``can.Message`` (or its
    :func:`~drivers.skin.record.can_message_to_bytes` form) for ``transport="can"``.
    The source is read once; one consumer pulls it. ``acquisitions``: the frame keys each
    ``wait_frames`` call returns, in order (a recorded session's, see the module's text).
    """

    def __init__(
        self,
        source: Iterable[tuple[int, Any]],
        transport: Literal["serial", "can"],
        *,
        pace: bool = False,
        speed: float = 1.0,
        clock: Clock | None = None,
        identity: SkinIdentity | None = None,
        timeout: float = 0.5,
        acquisitions: Sequence[Sequence[tuple[int, int]]] | None = None,
    ) -> None:
        if transport not in ("serial", "can"):
            raise ConfigError(f"unknown replay transport {transport!r}")
        if speed <= 0:
            raise ConfigError("replay speed must be positive")
        super().__init__(timeout)
        self.transport = transport
        self.pace = pace
        self.speed = speed
        self.clock: Clock = clock or SystemClock()
        self._source = source
        self._chunks: Iterator[tuple[int, Any]] | None = None
        self._serial = SerialStreamDecoder()
        self._can = CanCycleDecoder()
        self._identity = identity
        self._pull_lock = threading.Lock()
        self._first_recorded_ns: int | None = None
        self._start_clock_ns = 0
        self._exhausted = False
        self._carry: list[SkinFrame] = []
        self._acquisitions = None if acquisitions is None else [list(a) for a in acquisitions]
        self._served = 0  # acquisitions served
        self._recorded: list[SkinFrame] | None = None  # the decoded recording, when serving acquisitions
        self._index: dict[tuple[int, int], int] = {}

    def connect(self) -> None:
        if self._connected:
            return
        self._chunks = iter(self._source)
        self._connected = True

    def close(self) -> None:
        self._connected = False
        self._hub.wake()
        close = getattr(self._chunks, "close", None)
        if close is not None:
            close()

    def identify(self) -> SkinIdentity:
        """The identity stored with the recording, or answered by the device while it was recorded."""
        if self._identity is None:
            raise SkinError("this recording carries no skin identity")
        return self._identity

    @property
    def exhausted(self) -> bool:
        return self._exhausted

    @property
    def remaining(self) -> int:
        """Recorded acquisitions not served yet (0 without acquisitions)."""
        return 0 if self._acquisitions is None else len(self._acquisitions) - self._served

    # --------------------------------------------------------------------------------- pulling
    def frames(self, timeout: float | None = None) -> Iterator[SkinFrame]:
        """The recording's frames from where it stands; ends with the recording (``timeout`` is not needed: a
        recording never waits for a device, only, when paced, for its own clock)."""
        self._require_connected()
        if self._acquisitions is not None:
            return iter(self._decoded())
        return self._pull_frames()

    def _pull_frames(self) -> Iterator[SkinFrame]:
        while self._connected:
            batch = self._pull()
            if batch is None:
                return
            yield from batch

    def wait_frames(self, n: int, timeout: float) -> list[SkinFrame]:
        self._require_connected()
        if self._acquisitions is not None:
            return self._serve_acquisition(n)
        out: list[SkinFrame] = []
        while len(out) < n:
            batch = self._pull()
            if batch is None:
                raise SkinEndOfStream(f"recording ended after {len(out)} of {n} frames")
            out.extend(batch)
        extra = out[n:]
        if extra:
            # A chunk completed more frames than asked for: keep them for the next call.
            self._carry = extra
        return out[:n]

    def play(self) -> int:
        """Play the rest of the recording to the listeners; returns the number of frames."""
        self._require_connected()
        count = 0
        while (batch := self._pull()) is not None:
            count += len(batch)
        return count

    def _pull(self) -> list[SkinFrame] | None:
        """The frames of the next chunk(s) that complete at least one frame; ``None`` at the end."""
        with self._pull_lock:
            if self._carry:
                carry, self._carry = self._carry, []
                return carry
            assert self._chunks is not None
            while True:
                try:
                    host_time_ns, chunk = next(self._chunks)
                except StopIteration:
                    if not self._exhausted:
                        self._exhausted = True
                        self._post_end()
                    return None
                if self.pace:
                    self._wait_until(host_time_ns)
                self._emit_raw(host_time_ns, chunk)
                frames = [self._publish_frame(sample, host_time_ns) for sample in self._decode(chunk)]
                if frames:
                    return frames

    def _decoded(self) -> list[SkinFrame]:
        """Every frame of the recording, decoded once (not delivered: serving an acquisition delivers its frames)."""
        if self._recorded is None:
            assert self._chunks is not None
            frames = [self._to_frame(sample, t) for t, chunk in self._chunks for sample in self._decode(chunk)]
            self._recorded = frames
            self._index = {(f.sequence, f.device_time_us): i for i, f in enumerate(frames)}
            self._exhausted = True
        return self._recorded

    def _serve_acquisition(self, n: int) -> list[SkinFrame]:
        assert self._acquisitions is not None
        position = self._served
        if position >= len(self._acquisitions):
            raise SkinReplayMismatch("replay asked for skin frames after the last recorded acquisition")
        keys = self._acquisitions[position]
        if len(keys) != n:
            raise SkinReplayMismatch(
                f"replay asked for {n} frames where the recording averaged {len(keys)} (acquisition {position})"
            )
        frames = self._decoded()
        out = []
        for sequence, device_time_us in keys:
            index = self._index.get((int(sequence), int(device_time_us)))
            if index is None:
                raise SkinReplayMismatch(f"frame {sequence} of acquisition {position} is not in the recorded raw stream")
            out.append(frames[index])
        self._served += 1
        for frame in out:
            self._deliver(frame)
        return out

    def _publish_frame(self, sample: SkinSample, host_time_ns: int) -> SkinFrame:
        self._publish(sample, host_time_ns)
        latest = self._hub.latest
        assert latest is not None
        return latest

    def _wait_until(self, host_time_ns: int) -> None:
        if self._first_recorded_ns is None:
            self._first_recorded_ns = host_time_ns
            self._start_clock_ns = self.clock.monotonic_ns()
            return
        target = self._start_clock_ns + (host_time_ns - self._first_recorded_ns) / self.speed
        delay_s = (target - self.clock.monotonic_ns()) / 1e9
        if delay_s > 0:
            self.clock.sleep(delay_s)

    def _decode(self, chunk: Any) -> list[SkinSample]:
        samples: list[SkinSample] = []
        if self.transport == "serial":
            for message in self._serial.feed(chunk):
                if isinstance(message, SkinSample):
                    samples.append(message)
                else:
                    self._note_packet(message)
            counters = self._serial.counters
            self._counters.crc_errors = counters.crc_errors
            self._counters.resyncs = counters.resyncs
            self._counters.sequence_gaps = counters.sequence_gaps
            return samples
        message = chunk if not isinstance(chunk, (bytes, bytearray)) else can_message_from_bytes(bytes(chunk))
        result = self._can.feed(
            message.arbitration_id, message.data, is_extended_id=message.is_extended_id,
            is_error_frame=message.is_error_frame, is_remote_frame=message.is_remote_frame,
        )
        self._counters.sequence_gaps = self._can.counters.sequence_gaps
        self._counters.extra["error_frames"] = self._can.counters.error_frames
        if isinstance(result, SkinSample):
            samples.append(result)
        elif isinstance(result, Packet) and result.msg_type == MessageType.IDENTITY and self._identity is None:
            _, info = decode_can_response(result.payload)
            if not isinstance(info, tuple):
                self._identity = SkinIdentity(info.serial_number_text, info.firmware_text, info.n_modules)
        return samples

    def _note_packet(self, packet: Packet) -> None:
        if packet.msg_type == MessageType.IDENTITY and self._identity is None:
            info = parse_identity(packet.payload)
            self._identity = SkinIdentity(info.serial_number_text, info.firmware_text, info.n_modules)


def make_replay_skin(
    config: ReplaySkinConfig, *, source: Iterable[tuple[int, Any]] | None = None, clock: Clock | None = None
) -> ReplaySkin:
    """The replay skin of ``config``: its ``path``'s recording, or ``source`` (``(host_time_ns, chunk)`` pairs)."""
    identity = None
    if source is None:
        if not config.path:
            raise ConfigError("a replay skin needs a recording path (or a source of chunks)")
        path = Path(config.path)
        transport = transport_of(path)
        source = _lazy(path)
        if transport == "serial" and path.exists():
            meta = read_raw_metadata(path).get("identity")
            if meta:
                identity = SkinIdentity(meta["serial_number"], meta["firmware_version"], int(meta["n_modules"]))
    else:
        transport = config.transport or _transport_named_by(config.path)
    return ReplaySkin(source, transport,  # type: ignore[arg-type]
                      pace=config.pace, speed=config.speed, clock=clock, identity=identity, timeout=config.timeout)


def _transport_named_by(path: str | None) -> str:
    # A source without a file: the path may still name the transport, e.g. "session:can".
    if not path:
        return "serial"
    if path.endswith(":can") or path.endswith(":serial"):
        return path.rsplit(":", 1)[1]
    return transport_of(path)


def _lazy(path: Path) -> Iterator[tuple[int, Any]]:
    yield from read_recording(path)
