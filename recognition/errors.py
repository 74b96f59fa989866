"""Typed errors of the recognition layer."""

from __future__ import annotations


class RecognitionError(Exception):
    """Base of every error raised by :mod:`recognition`."""


class CloudError(RecognitionError):
    """A file is not a usable point cloud (unreadable, malformed, empty, unknown format)."""


class DatasetError(RecognitionError):
    """A dataset directory does not follow ``DIR/<label>/<file>.<ext>``."""
