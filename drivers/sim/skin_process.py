"""A simulated skin in a process of its own, as a real skin is a device of its own.

:class:`SimulatedSkin` runs as a thread of the host process by default. When the
host also runs the simulated arm faster than real time, that thread competes with
the arm's physics for the interpreter lock, and the hand-overs cost far more than
the device's own work: measured on the 100-vertex exploration benchmark, an
in-process skin at 150 Hz slowed the arm by 35-50 %, the same device in a child
process (the host's serial driver still reading it in-process) by 6-9 %.

:class:`SkinProcess` starts the same :class:`SimulatedSkin` firmware in a child
process on a pseudo-terminal; the host's real serial driver opens the pty as
before. Module forces cross the process boundary through :class:`ForceBoard`, a
memory-mapped file the simulated arm writes while it is in contact (every few
cycles and at the end of every command) and the device reads once per sample (a sequence lock makes every read one
consistent cycle). Fault injection (:meth:`SkinProcess.disconnect`,
:meth:`~SkinProcess.corrupt_next`, ...) and the device counters go over a pipe.
The child ends when the host closes it or dies.
"""

from __future__ import annotations

import mmap
import multiprocessing
import multiprocessing.connection
import os
import signal
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.errors import ConfigError, DeviceError
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_forces import ReportedForces, device_identity
from drivers.skin.base import N_MODULES

# Layout of the board (float64 slots): a sequence number (odd while a write is under way), the module
# forces in the base frame (N_MODULES x 3, N) and the rotation base <- skin (3 x 3).
_SEQUENCE = 0
_FORCES = slice(1, 1 + 3 * N_MODULES)
_ROTATION = slice(1 + 3 * N_MODULES, 10 + 3 * N_MODULES)
_SLOTS = 10 + 3 * N_MODULES
_READ_TIMEOUT_S = 1.0


class ForceBoard:
    """Module forces shared between processes: one writer (the simulated arm), any number of readers.

    Parameters
    ----------
    path : str or None
        The backing file; a new one (in ``/dev/shm`` when it exists) if None. The creating
        side removes it on :meth:`close`.
    """

    def __init__(self, path: str | None = None) -> None:
        self._owner = path is None
        if path is None:
            directory = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, path = tempfile.mkstemp(prefix="vtac-forces-", dir=directory)
            os.ftruncate(fd, _SLOTS * 8)
        else:
            fd = os.open(path, os.O_RDWR)
        self.path = path
        try:
            self._map = mmap.mmap(fd, _SLOTS * 8)
        finally:
            os.close(fd)
        self._slots = np.frombuffer(self._map, dtype=np.float64)
        self._forces = self._slots[_FORCES].reshape(N_MODULES, 3)
        self._rotation = self._slots[_ROTATION].reshape(3, 3)
        if self._owner:
            self._rotation[:] = np.eye(3)

    def write(self, forces_base: np.ndarray, rotation: np.ndarray | None = None) -> None:
        """Publish one cycle: forces ``(36, 3)`` N in the base frame, and the skin's rotation if it changed."""
        slots = self._slots
        slots[_SEQUENCE] += 1.0  # odd: a reader that sees this retries
        self._forces[:] = forces_base
        if rotation is not None:
            self._rotation[:] = rotation
        slots[_SEQUENCE] += 1.0

    def read(self) -> np.ndarray:
        """The latest published forces ``(36, 3)`` N in the skin frame (what the skin's modules carry)."""
        slots = self._slots
        deadline = None
        while True:
            before = slots[_SEQUENCE]
            if before % 2.0 == 0.0:
                forces = self._forces.copy()
                rotation = self._rotation.copy()
                if slots[_SEQUENCE] == before:
                    return forces @ rotation
            # The writer is mid-write; it may have lost its interpreter lock there for a few ms.
            now = time.monotonic()
            if deadline is None:
                deadline = now + _READ_TIMEOUT_S
            elif now > deadline:
                raise DeviceError(f"force board: no consistent read within {_READ_TIMEOUT_S} s (writer stuck mid-write?)")
            time.sleep(0.0001)

    __call__ = read  # a ForceSource

    def close(self) -> None:
        # Views into the map must go before the map can close.
        del self._forces, self._rotation, self._slots
        try:
            self._map.close()
        except BufferError:  # a caller still holds a view: the mapping goes with the process
            pass
        if self._owner and os.path.exists(self.path):
            os.unlink(self.path)


def end_with_parent(cleanup: Callable[[], None] | None = None, poll_s: float = 0.25) -> None:
    """In a forked child: run ``cleanup`` and exit as soon as the parent is gone (killed, even with SIGKILL).

    A pipe's end-of-file cannot say so: a forked child inherits the parent's end of its own
    pipe (and those of its siblings), which keeps them open. The parent's death re-parents
    the child, which a watch on ``getppid()`` sees within ``poll_s`` seconds.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        try:
            if cleanup is not None:
                cleanup()
        finally:
            os._exit(0)  # nobody is left to report to

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _device_main(connection: multiprocessing.connection.Connection, board_path: str | None, options: dict[str, Any]) -> None:
    """The child: a SimulatedSkin on a pty, serving the parent's requests until told to stop or orphaned."""
    # Ctrl-C (and a service manager's SIGTERM) reach the whole process group: the host decides what an
    # interrupt does (retract, then close); orphaned, the child ends by itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    board = ForceBoard(board_path) if board_path is not None else None
    device = SimulatedSkin(board, **options)

    def orphaned() -> None:
        device.close()  # removes the pty's directory
        if board_path is not None and os.path.exists(board_path):
            os.unlink(board_path)  # its owner died without removing it

    end_with_parent(orphaned)
    try:
        connection.send(("ok", device.start_pty()))
        while True:
            try:
                call, args = connection.recv()
            except (EOFError, OSError):  # the parent is gone
                break
            if call == "close":
                break
            try:
                result: Any = device.counters if call == "counters" else getattr(device, call)(*args)
                connection.send(("ok", result))
            except Exception as exc:  # report to the caller; the device keeps running
                connection.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        device.close()
        if board is not None:
            board.close()
        connection.close()


def _context() -> multiprocessing.context.BaseContext:
    # fork: the child starts in milliseconds with the device code already imported, and runs only the
    # device (its own threads, numpy, os calls), none of the host's threads' locks. forkserver and spawn
    # would re-import the host's __main__ in every child, which an unguarded user script cannot survive.
    if "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


class SkinProcess:
    """A :class:`~drivers.sim.skin.SimulatedSkin` on a pty, in a child process (see the module docstring).

    Offers what the serial driver and fault-injection code use of a simulated skin:
    :meth:`start_pty`, :meth:`close`, ``model``, ``serial_number``, ``counters``, and the
    fault injection calls.

    Parameters
    ----------
    board : ForceBoard or None
        Where module forces come from; None: the device's scripted load.
    **options
        :class:`~drivers.sim.skin.SimulatedSkin` keyword arguments (picklable values).
    """

    def __init__(self, board: ForceBoard | None = None, **options: Any) -> None:
        if board is not None and not isinstance(board, ForceBoard):
            raise ConfigError("a simulated skin in its own process reads forces from a ForceBoard, not a callable")
        self.board = board
        self.options = options
        # The device's identity and optics follow from its seed: the same on both sides of the pipe.
        self.serial_number, self.model = device_identity(int(options.get("seed", 0)), options.get("serial_number"))
        self.factory_calibration = ReportedForces.from_options(options).calibration  # the device's on-board conversion
        self._process: Any = None
        self._connection: multiprocessing.connection.Connection | None = None
        self._lock = threading.Lock()

    def start_pty(self) -> str:
        """Start the child and its device; returns the pty path to open."""
        if self._process is not None:
            raise DeviceError("simulated skin already running")
        context = _context()
        parent, child = context.Pipe()
        process = context.Process(  # type: ignore[attr-defined]
            target=_device_main,
            args=(child, None if self.board is None else self.board.path, self.options),
            name="simulated-skin",
            daemon=True,
        )
        process.start()
        child.close()
        self._process, self._connection = process, parent
        if not parent.poll(30.0):
            self.close()
            raise DeviceError("simulated skin process did not start within 30 s")
        path: str = self._answer()
        return path

    def _answer(self) -> Any:
        assert self._connection is not None
        try:
            status, result = self._connection.recv()
        except (EOFError, OSError) as exc:
            raise DeviceError(f"simulated skin process ended: {exc!r}") from exc
        if status != "ok":
            raise DeviceError(f"simulated skin: {result}")
        return result

    def _call(self, call: str, *args: Any) -> Any:
        with self._lock:
            if self._connection is None:
                raise DeviceError("simulated skin process is not running")
            self._connection.send((call, args))
            if not self._connection.poll(10.0):
                raise DeviceError(f"simulated skin process did not answer {call} within 10 s")
            return self._answer()

    # fault injection and inspection, forwarded to the device
    def corrupt_next(self, n: int = 1) -> None:
        self._call("corrupt_next", n)

    def drop_next(self, n: int = 1) -> None:
        self._call("drop_next", n)

    def disconnect(self, duration_s: float | None = None) -> None:
        self._call("disconnect", duration_s)

    def reconnect(self) -> None:
        self._call("reconnect")

    @property
    def counters(self) -> Any:
        return self._call("counters")

    def close(self) -> None:
        with self._lock:
            connection, process = self._connection, self._process
            self._connection = self._process = None
        if connection is not None:
            try:
                connection.send(("close", ()))
            except (OSError, ValueError):
                pass
            connection.close()
        if process is not None:
            process.join(timeout=5.0)
            if process.is_alive():
                process.kill()
                process.join(timeout=2.0)

    def __enter__(self) -> SkinProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
