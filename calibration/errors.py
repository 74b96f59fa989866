"""Typed errors of the calibration layer."""

from __future__ import annotations


class CalibrationError(Exception):
    """Base of every error raised by :mod:`calibration`."""


class CalibrationFormatError(CalibrationError):
    """A calibration or recording file is malformed: not JSON/npz, wrong format tag, missing or mis-shaped fields."""


class UnsupportedVersionError(CalibrationFormatError):
    """A calibration or recording file has a format version this code does not read."""


class SerialMismatchError(CalibrationError):
    """A calibration file belongs to another skin than the one it is used with."""


class NotCalibratedError(CalibrationError):
    """An operation needs a part of the calibration (force models, tare) that the file does not have."""


class TareRejectedError(CalibrationError):
    """The frames offered for a tare show load (contact, a moving arm, a wrench above threshold)."""


class InsufficientDataError(CalibrationError):
    """A fit or estimate has too few usable samples (presses, loaded frames, responding modules)."""
