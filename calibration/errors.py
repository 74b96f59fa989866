"""Typed errors of the calibration layer."""

from __future__ import annotations


class CalibrationError(Exception):
    """Base of every error raised by :mod:`calibration`."""
