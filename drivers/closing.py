"""Closing what a set-up opened, in order, whatever one close raises."""

from __future__ import annotations

import logging
from collections.abc import Callable

log = logging.getLogger(__name__)


def close_all(closers: list[Callable[[], None]]) -> None:
    """Call every closer in order; one that fails is logged (naming it) and the rest still run."""
    for close in closers:
        try:
            close()
        except Exception:  # closing the rest matters more than one failing close; say which failed
            log.exception("closing %s failed", getattr(close, "__qualname__", close))
