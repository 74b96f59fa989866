"""SIGTERM handled as Ctrl-C is: a service manager, ``timeout`` or ``kill`` stops a session cleanly."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from exploration.errors import Terminated


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, the first SIGTERM raises :class:`~exploration.errors.Terminated` in the main thread.

    Later SIGTERMs are ignored until the block ends, so that the retraction and the writing of
    the session's outputs the first one started are not cut short. Outside the main thread
    (where Python cannot install signal handlers) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal raised
        if not raised:
            raised = True
            raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
