"""Typed errors of the exploration layer."""

from __future__ import annotations


class ExplorationError(Exception):
    """Base of every error raised by :mod:`exploration`."""
