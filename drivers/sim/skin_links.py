"""The simulated skin's links to the host: the device end of a pseudo-terminal, and a pair of CAN buses.

The serial link buffers what a USB-serial stack would (the pty plus a queue, about
68 KB in all, see ``LINK_QUEUE_BYTES``); when a host does not read, the oldest queued
frames are dropped (``PtyLink.overflowed``), so a host that opens the port late
starts on a contiguous stream, after one partial frame.
"""

from __future__ import annotations

import os
import select
import shutil
import tempfile
import time
import tty
from collections import deque
from typing import Any

from drivers.skin.can_codec import CAN_COMMAND_ID
from drivers.skin.codec import SerialStreamDecoder

# Host-side buffering of a USB-serial adapter's stream in the kernel (64 KiB tty flip buffers + 4 KiB line
# discipline) minus what a pty itself holds (about 20 KiB): the simulated link queues this much more, so the
# pty tolerates the same host stalls as the real link before bytes are lost.
LINK_QUEUE_BYTES = 48 * 1024


class PtyLink:
    """The device end of a pseudo-terminal, published under a stable symlink."""

    def __init__(self) -> None:
        self._dir = tempfile.mkdtemp(prefix="vtac-skin-")
        self.path = os.path.join(self._dir, "tty")
        self.master: int | None = None
        self._slave: int | None = None
        self.decoder = SerialStreamDecoder()
        self._queue: deque[bytes] = deque()
        self._queued = 0
        self._head_partial = False  # the first queued entry is the rest of a frame already partly sent
        self.overflowed = 0  # frames dropped because the link's buffers were full

    def open(self) -> None:
        master, slave = os.openpty()
        # Raw mode before anybody opens the slave: no echo of the host's commands, no newline translation.
        tty.setraw(slave)
        os.set_blocking(master, False)
        temporary = self.path + ".new"
        if os.path.lexists(temporary):
            os.unlink(temporary)
        os.symlink(os.ttyname(slave), temporary)
        os.replace(temporary, self.path)
        self.master, self._slave = master, slave
        self.decoder.reset()
        self._queue.clear()
        self._queued = 0
        self._head_partial = False

    def close(self) -> None:
        if os.path.lexists(self.path):
            os.unlink(self.path)
        for fd in (self.master, self._slave):
            if fd is not None:
                os.close(fd)
        self.master = self._slave = None

    def remove(self) -> None:
        self.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def write(self, data: bytes) -> bool:
        """Send ``data`` (one frame) to the host, queueing what the pty does not take yet.

        When the queue is full the oldest queued whole frames are dropped (counted in
        ``overflowed``): the queue always holds the most recent stretch of the stream, so
        a host that opens the port late starts on a contiguous stream.
        """
        if self.master is None:
            return False
        self.flush()
        if not self._queue:
            try:
                written = os.write(self.master, data)
            except BlockingIOError:
                written = 0
            except OSError:
                return False
            if written == len(data):
                return True
            data = data[written:]
            self._head_partial = written > 0
        self._queue.append(data)
        self._queued += len(data)
        while self._queued > LINK_QUEUE_BYTES and len(self._queue) > 1:
            index = 1 if self._head_partial else 0
            self._queued -= len(self._queue[index])
            del self._queue[index]
            self.overflowed += 1
        return True

    def flush(self) -> None:
        """Move queued bytes into the pty as far as it takes them."""
        while self._queue and self.master is not None:
            head = self._queue[0]
            try:
                written = os.write(self.master, head)
            except (BlockingIOError, OSError):
                return
            self._queued -= written
            if written < len(head):
                self._queue[0] = head[written:]
                self._head_partial = self._head_partial or written > 0
                return
            self._queue.popleft()
            self._head_partial = False

    def wait_input(self, timeout: float) -> bytes:
        """Wait up to ``timeout`` s for host bytes, flushing queued output whenever the pty can take it."""
        if self.master is None:
            time.sleep(max(timeout, 0.0))
            return b""
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            remaining = max(deadline - time.monotonic(), 0.0)
            readable, writable, _ = select.select([self.master], [self.master] if self._queue else [], [], remaining)
            if writable:
                self.flush()
            if readable:
                try:
                    return os.read(self.master, 4096)
                except (BlockingIOError, OSError):
                    # EIO: nobody has the slave open besides us; nothing to read.
                    return b""
            if remaining <= 0 or not (readable or writable):
                return b""


class CanLink:
    """Separate TX and RX python-can buses on one channel."""

    def __init__(self, interface: str, channel: str, bitrate: int) -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.tx: Any = None
        self.rx: Any = None

    def open(self) -> None:
        import can

        self.tx = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        self.rx = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)

    def close(self) -> None:
        for bus in (self.tx, self.rx):
            if bus is not None:
                bus.shutdown()
        self.tx = self.rx = None

    def send(self, arbitration_id: int, data: bytes) -> bool:
        import can

        if self.tx is None:
            return False
        try:
            self.tx.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        except can.CanError:
            return False
        return True

    def send_error_frame(self) -> None:
        import can

        if self.tx is not None:
            self.tx.send(can.Message(is_error_frame=True, is_extended_id=False))

    def commands(self, timeout: float) -> list[bytes]:
        """Command frames addressed to the skin, waiting at most ``timeout`` s for the first frame."""
        if self.rx is None:
            time.sleep(max(timeout, 0.0))
            return []
        out = []
        message = self.rx.recv(max(timeout, 0.0))
        while message is not None:
            if message.arbitration_id == CAN_COMMAND_ID and not message.is_error_frame and not message.is_extended_id:
                out.append(bytes(message.data))
            message = self.rx.recv(0.0)
        return out
