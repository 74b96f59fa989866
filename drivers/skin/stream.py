"""What every skin backend shares: the frame hub consumers read from, listeners, counters.

A backend's reader thread turns raw chunks into :class:`~drivers.skin.codec.SkinSample`
objects through a pure decoder and hands them to :meth:`StreamingSkin._publish`;
link problems go to :meth:`StreamingSkin._post_error`. Consumers (``frames()``,
``wait_frames()``) read one ordered stream of frames and errors, so an error reaches
every consumer in the place where it happened.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from drivers.device import Device
from drivers.errors import (
    DeviceError,
    SkinEndOfStream,
    SkinNotConnected,
    SkinTimeout,
)
from drivers.skin.base import (
    N_CHANNELS,
    N_MODULES,
    FrameCallback,
    RawListener,
    SkinCounters,
    SkinFrame,
    SkinIdentity,
)
from drivers.skin.frames import FORCE_LSB_N, SkinSample

log = logging.getLogger(__name__)


STATUS_NO_COUNTS = 0x8000  # host-side flag: the device streamed forces only, ``counts`` is zeros

_END = object()
_HUB_CAPACITY = 4096  # frames a slow consumer may lag behind before it skips ahead


class _FrameHub:
    """An ordered, bounded stream of frames and errors with many independent readers."""

    def __init__(self, capacity: int = _HUB_CAPACITY) -> None:
        self._items: deque[object] = deque(maxlen=capacity)
        self._next = 0  # index the next published item gets
        self._cond = threading.Condition()
        self.latest: SkinFrame | None = None
        self.skipped = 0

    @property
    def position(self) -> int:
        with self._cond:
            return self._next

    def put(self, item: object) -> None:
        with self._cond:
            self._items.append(item)
            self._next += 1
            if isinstance(item, SkinFrame):
                self.latest = item
            self._cond.notify_all()

    def get(self, cursor: int, deadline: float | None, closed: Callable[[], bool]) -> tuple[object, int]:
        """The item at ``cursor`` (or the oldest kept one) and the next cursor; ``DeviceTimeout`` after ``deadline``."""
        with self._cond:
            while self._next <= cursor:
                if closed():
                    raise SkinNotConnected("skin closed")
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise SkinTimeout("no skin frame within the timeout")
                self._cond.wait(remaining if remaining is None else min(remaining, 0.5))
            first = self._next - len(self._items)
            if cursor < first:
                self.skipped += first - cursor
                cursor = first
            return self._items[cursor - first], cursor + 1

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class StreamingSkin(Device):
    """Base of the serial, CAN and replay skins: everything of :class:`~drivers.skin.base.Skin` but the link.

    It holds (beside :class:`~drivers.device.Device`'s lifecycle) the consumers' half (frames,
    listeners, the raw-chunk hook, counters) and the steps a backend's threads call:
    :meth:`_emit_raw` for every raw chunk, :meth:`_publish` for every decoded sample,
    :meth:`_post_error` / :meth:`_post_fatal` / :meth:`_post_end` for what interrupts the stream,
    :meth:`_shut_down_link` to close. A backend implements :meth:`connect`, :meth:`close` and
    :meth:`identify`.
    """

    def __init__(self, timeout: float) -> None:
        self._timeout = timeout
        self._hub = _FrameHub()
        self._listeners: list[FrameCallback] = []
        self._raw_listeners: list[RawListener] = []
        self._counters = SkinCounters()
        self._connected = False
        self._lock = threading.Lock()
        # Held by the reader thread while it calls listeners: a removal waits on it, so that once
        # remove_*listener returns the callback is neither running nor called again (a session closes its
        # file right after). Reentrant: a listener may remove itself from the reader thread.
        self._dispatch = threading.RLock()
        self._fatal: DeviceError | None = None  # why a reader thread died; raised to every later consumer
        self._stop = threading.Event()  # set by close(): the backend's threads end

    # ------------------------------------------- identity (connect() opens the link and starts the stream;
    # close(), idempotent, also wakes the waiting consumers)
    @abc.abstractmethod
    def identify(self) -> SkinIdentity:
        """The skin's serial number, firmware and module count."""

    @property
    def connected(self) -> bool:
        return self._connected

    # ------------------------------------------------------------------------------- consumers
    def add_listener(self, callback: FrameCallback) -> None:
        """Call ``callback(frame)`` from the reader thread for every frame (keep it short; exceptions are counted)."""
        with self._lock:
            self._listeners = [*self._listeners, callback]

    def remove_listener(self, callback: FrameCallback) -> None:
        """Stop calling ``callback``; returns once a call to it in progress has ended."""
        with self._lock:
            self._listeners = [cb for cb in self._listeners if cb is not callback]
        with self._dispatch:
            pass

    def add_raw_listener(self, callback: RawListener) -> None:
        """Call ``callback(host_time_ns, chunk)`` for every raw chunk before decoding (bytes, or a ``can.Message``).

        This is the recording hook: feeding the same chunks to a replay skin yields the same frames.
        """
        with self._lock:
            self._raw_listeners = [*self._raw_listeners, callback]

    def remove_raw_listener(self, callback: RawListener) -> None:
        """Stop calling ``callback``; returns once a call to it in progress has ended."""
        with self._lock:
            self._raw_listeners = [cb for cb in self._raw_listeners if cb is not callback]
        with self._dispatch:
            pass

    def latest(self) -> SkinFrame | None:
        return self._hub.latest

    @property
    def counters(self) -> SkinCounters:
        if self._hub.skipped:
            self._counters.extra["consumer_skips"] = self._hub.skipped  # frames a slow consumer never saw
        return self._counters

    def frames(self, timeout: float | None = None) -> Iterator[SkinFrame]:
        """Frames decoded from now on; raises the link's typed error where it happened.

        Raises :class:`DeviceTimeout` when no frame arrives within ``timeout`` seconds
        (default: the configured timeout), :class:`~drivers.errors.DeviceDisconnected`
        when the link is lost. A replay ends the iteration at the end of its recording.
        """
        self._require_connected()
        timeout = self._timeout if timeout is None else timeout
        return self._iterate(self._hub.position, timeout)

    def _iterate(self, cursor: int, timeout: float) -> Iterator[SkinFrame]:
        while True:
            item, cursor = self._hub.get(cursor, time.monotonic() + timeout, self._closed)
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            assert isinstance(item, SkinFrame)
            yield item

    def wait_frames(self, n: int, timeout: float) -> list[SkinFrame]:
        """The next ``n`` frames decoded after the call, within ``timeout`` seconds in total."""
        self._require_connected()
        deadline = time.monotonic() + timeout
        cursor = self._hub.position
        out: list[SkinFrame] = []
        while len(out) < n:
            item, cursor = self._hub.get(cursor, deadline, self._closed)
            if item is _END:
                raise SkinEndOfStream(f"recording ended after {len(out)} of {n} frames")
            if isinstance(item, BaseException):
                raise item
            assert isinstance(item, SkinFrame)
            out.append(item)
        return out

    # -------------------------------------------------------------------------------- backends
    def _shut_down_link(
        self, worker: threading.Thread | None, stop_streaming: Callable[[], None] | None, close_link: Callable[[], None]
    ) -> None:
        """Close a live link: ask the device to stop streaming (``None``: the link is down), end the
        supervising thread, close the link, wake every waiting consumer."""
        if stop_streaming is not None:
            try:
                stop_streaming()
            except DeviceError:
                pass  # the link is already gone: nothing to stop
        self._connected = False
        self._stop.set()
        if worker is not None:
            worker.join(timeout=2.0)
        close_link()
        self._hub.wake()

    def _closed(self) -> bool:
        return not self._connected

    def _require_connected(self) -> None:
        if self._fatal is not None:
            raise self._fatal
        if not self._connected:
            raise SkinNotConnected("skin is not connected (call connect())")

    def _post_fatal(self, error: DeviceError) -> None:
        """A reader thread died: every waiting consumer gets ``error`` now, every later call too."""
        self._fatal = error
        self._hub.put(error)

    def _emit_raw(self, host_time_ns: int, chunk: Any) -> None:
        with self._dispatch:
            for callback in self._raw_listeners:
                try:
                    callback(host_time_ns, chunk)
                except Exception:  # a broken recorder must not stop the stream; it is counted and logged
                    self._count_extra("raw_listener_errors")
                    log.exception("skin raw listener failed")

    def _publish(self, sample: SkinSample, host_time_ns: int) -> None:
        self._deliver(self._to_frame(sample, host_time_ns))

    def _deliver(self, frame: SkinFrame) -> None:
        """Hand ``frame`` to the consumers and the listeners."""
        self._counters.frames += 1
        self._hub.put(frame)
        with self._dispatch:
            for callback in self._listeners:
                try:
                    callback(frame)
                except Exception:
                    self._count_extra("listener_errors")
                    log.exception("skin frame listener failed")

    def _to_frame(self, sample: SkinSample, host_time_ns: int) -> SkinFrame:
        status = sample.status
        counts = sample.counts
        if counts is None:
            counts = np.zeros((N_MODULES, N_CHANNELS), dtype=np.uint16)
            status |= STATUS_NO_COUNTS
        # The device's own forces only: counts to forces on the host is calibration.skin_forces' job.
        forces = None if sample.forces_mN is None else sample.forces_mN.astype(np.float64) * FORCE_LSB_N
        return SkinFrame(sample.sequence, sample.device_time_us, host_time_ns, counts, forces, status)

    def _post_error(self, error: DeviceError) -> None:
        self._hub.put(error)

    def _post_end(self) -> None:
        self._hub.put(_END)

    def _count_extra(self, name: str, n: int = 1) -> None:
        extra = self._counters.extra
        extra[name] = extra.get(name, 0) + n


class Backoff:
    """Exponential back-off between reconnection attempts (seconds)."""

    def __init__(self, initial: float, maximum: float) -> None:
        self.initial = initial
        self.maximum = maximum
        self.current = initial

    def next(self) -> float:
        delay = self.current
        self.current = min(self.current * 2.0, self.maximum)
        return delay

    def reset(self) -> None:
        self.current = self.initial
