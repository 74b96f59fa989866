"""Typed errors of the exploration layer."""

from __future__ import annotations


class ExplorationError(Exception):
    """Base of every error raised by :mod:`exploration`."""


class ConfigError(ExplorationError):
    """A session configuration is invalid (unknown key, wrong type, out-of-range value)."""


class PlanError(ExplorationError):
    """A grid cannot be planned (empty box, step too small, a vertex outside the workspace)."""


class SessionFileError(ExplorationError):
    """A session file is missing, not an MCAP session, or lacks what a reader needs."""


class ReplayMismatch(ExplorationError):
    """A replayed session asked the devices for something the recording does not hold."""


class ExplorationAborted(ExplorationError):
    """A session stopped before its last vertex; the arm was retracted and the session file closed.

    Attributes
    ----------
    reason : str
        ``"force"``, ``"skin"``, ``"arm"``, ``"interrupted"`` (Ctrl-C), ``"terminated"`` (SIGTERM) or ``"error"``.
    vertex : int or None
        Index of the vertex being explored when the abort happened.
    completed : int
        Number of vertices completed (and recorded) before the abort.
    session : str or None
        Path of the session file, readable and resumable.
    retracted : bool
        Whether the retraction after the abort succeeded.
    """

    def __init__(
        self,
        message: str,
        *,
        reason: str,
        vertex: int | None,
        completed: int,
        session: str | None = None,
        retracted: bool = True,
    ) -> None:
        super().__init__(message)
        self.reason = reason
        self.vertex = vertex
        self.completed = completed
        self.session = session
        self.retracted = retracted


class Terminated(KeyboardInterrupt):
    """The process was asked to stop (SIGTERM, see :func:`exploration.termination.terminate_as_interrupt`).

    A :class:`KeyboardInterrupt`, so that a session handles it as it handles Ctrl-C: the arm
    retracted, the session file closed and resumable, the cloud of the completed vertices written.
    """
