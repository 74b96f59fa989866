"""The simulated arm in a process of its own, behind the :class:`~drivers.arm.base.Arm` protocol.

A real LWR-IV's 1 kHz impedance loop runs on its own controller (the KRC), not in
the process that commands it. Unpaced, the simulated arm's loop is the busiest
code of a session, and sharing one interpreter with the host's skin reader thread
costs it the hand-overs of the interpreter lock at every frame the reader takes
in. :class:`SimArmProcess` runs a ready :class:`~drivers.sim.arm.SimArm` in a
child process (forked, so the arm, its world and its force board come along
without being pickled) and forwards every Arm call over a pipe: a handful of
calls per vertex, each carrying thousands of simulated cycles.

``stop()`` goes over a second pipe to a listener thread in the child, so it
interrupts a running press or move as :meth:`SimArm.stop` does in-process.
Replies carry the request's number: one abandoned by an interrupted caller is
discarded, never taken for the next call's answer. The child ends when the host
closes the arm or dies.
"""

from __future__ import annotations

import itertools
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from typing import Any

import numpy as np

from drivers.arm.base import ArmBase, ArmState, ImpedanceParams, PressResult, SafetyLimits, SkinMeasure, StopCondition
from drivers.errors import ArmError, ArmNotConnected, DeviceError
from drivers.sim.skin_process import end_with_parent

_CALLS = ("connect", "close", "state", "set_impedance", "move_to", "press", "settle", "recover")
# Between calls the child polls for the next one this long before it blocks. A session sends its calls a
# few milliseconds apart (it waits for skin frames between them): a child that slept through each gap woke
# each time on a CPU gone idle, with its caches taken by the skin and the host, and computed its next
# motion 25-35 % slower (the exploration benchmark: 7.5 s of arm CPU alone, 10 s with 8 ms gaps between calls).
SPIN_S = 0.05
_ANSWER_TIMEOUT_S = 600.0  # a press or move is bounded by its own (simulated) timeout; this bounds a hung child


def _wait_for_call(connection: multiprocessing.connection.Connection, spin_s: float = SPIN_S) -> None:
    """Return once a call is waiting: polling for up to ``spin_s`` s, then blocking."""
    deadline = time.monotonic() + spin_s
    while time.monotonic() < deadline:
        if connection.poll(0):
            return
        os.sched_yield()  # anybody else runnable on this CPU goes first
    connection.poll(None)


def _serve(arm: Any, connection: multiprocessing.connection.Connection, stops: multiprocessing.connection.Connection) -> None:
    """The child: run the parent's calls on ``arm`` until told to stop or orphaned."""
    # Ctrl-C (and a service manager's SIGTERM) reach the whole process group: the host decides what an
    # interrupt does (retract, then close); orphaned, the child ends by itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def listen_for_stop() -> None:
        while True:
            try:
                stops.recv()
                arm.stop()
                stops.send(True)  # the caller returns once the arm has stopped, not merely been told to
            except (EOFError, OSError):
                return

    threading.Thread(target=listen_for_stop, name="arm-stop", daemon=True).start()
    end_with_parent()
    while True:
        try:
            _wait_for_call(connection)
            number, call, args, kwargs = connection.recv()
        except (EOFError, OSError):  # the parent is gone
            break
        if call == "exit":
            break
        try:
            if call not in _CALLS:
                raise ArmError(f"simulated arm process: unknown call {call!r}")
            reply: tuple[Any, ...] = (number, "ok", getattr(arm, call)(*args, **kwargs))
        except Exception as exc:  # the caller gets the same exception type as in-process
            reply = (number, "error", exc)
        try:
            connection.send(reply)
        except (EOFError, OSError):
            break
    arm.close()


def _fork_context() -> multiprocessing.context.BaseContext:
    if "fork" not in multiprocessing.get_all_start_methods():
        raise ArmError("a simulated arm in its own process needs the fork start method (POSIX)")
    return multiprocessing.get_context("fork")


class SimArmProcess(ArmBase):
    """A :class:`~drivers.sim.arm.SimArm` run in a child process (see the module docstring).

    Parameters
    ----------
    arm : SimArm
        The arm to run, configured (world, force board) but not yet connected. Unpaced only:
        a press's ``skin`` measure (a callable) cannot cross processes, and an unpaced
        simulated arm evaluates its own pad model instead.
    """

    def __init__(self, arm: Any) -> None:
        if getattr(arm, "pacing", False):
            raise ArmError("a paced simulated arm runs in the host's process (its skin measure is a callable)")
        self.limits: SafetyLimits = arm.limits
        context = _fork_context()
        self._connection, child_end = context.Pipe()
        self._stops, child_stops = context.Pipe()
        self._process = context.Process(  # type: ignore[attr-defined]
            target=_serve, args=(arm, child_end, child_stops), name="simulated-arm", daemon=True
        )
        self._process.start()
        child_end.close()
        child_stops.close()
        self._numbers = itertools.count()
        self._lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._closed = False

    def _call(self, call: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            if self._closed:
                raise ArmNotConnected("simulated arm process is closed")
            number = next(self._numbers)
            try:
                self._connection.send((number, call, args, kwargs))
                while True:
                    if not self._connection.poll(_ANSWER_TIMEOUT_S):
                        raise ArmError(f"simulated arm process did not answer {call} within {_ANSWER_TIMEOUT_S:.0f} s")
                    answer, status, result = self._connection.recv()
                    if answer == number:
                        break  # earlier numbers: replies to calls whose callers were interrupted
            except (EOFError, OSError, BrokenPipeError) as exc:
                raise ArmError(f"simulated arm process ended: {exc!r}") from exc
        if status == "error":
            raise result
        return result

    # Arm protocol
    def connect(self) -> None:
        self._call("connect")

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._call("close")
        except DeviceError:
            pass
        with self._lock:
            self._closed = True
            try:
                self._connection.send((-1, "exit", (), {}))
            except (OSError, ValueError):
                pass
            self._connection.close()
            self._stops.close()
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=2.0)


    def state(self) -> ArmState:
        return self._call("state")  # type: ignore[no-any-return]

    def set_impedance(self, params: ImpedanceParams) -> None:
        self._call("set_impedance", params)

    def move_to(self, T_base_ee: np.ndarray, speed: float, timeout: float = 30.0) -> ArmState:
        return self._call("move_to", np.asarray(T_base_ee, dtype=np.float64), speed, timeout)  # type: ignore[no-any-return]

    def press(
        self,
        stop: StopCondition,
        speed: float = 0.01,
        direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
        skin: SkinMeasure | None = None,
    ) -> PressResult:
        # ``skin`` stays here: the unpaced simulated arm checks skin stop conditions on its own pad model.
        return self._call("press", stop, speed, tuple(direction))  # type: ignore[no-any-return]

    def settle(self, duration: float) -> ArmState:
        """Hold the setpoint for ``duration`` s of simulated time (:meth:`SimArm.settle`): an unpaced arm's
        clock advances only while commanded, so waiting on the wall clock would settle nothing."""
        return self._call("settle", float(duration))  # type: ignore[no-any-return]

    def stop(self) -> None:
        """Halt a running motion (``MotionAborted`` in its caller); the arm is faulted until :meth:`recover`."""
        if self._closed:
            return
        with self._stop_lock:
            try:
                self._stops.send(True)
                # The child's stop listener answers once the arm has stopped: a call sent after this one
                # cannot overtake the stop (the listener runs beside the thread serving calls).
                if not self._stops.poll(_ANSWER_TIMEOUT_S):
                    raise ArmError(f"simulated arm process did not stop within {_ANSWER_TIMEOUT_S:.0f} s")
                self._stops.recv()
            except (EOFError, OSError, ValueError) as exc:
                raise ArmError(f"simulated arm process ended: {exc!r}") from exc

    def recover(self) -> None:
        self._call("recover")

    @property
    def alive(self) -> bool:
        return bool(self._process.is_alive())
