"""Typed errors of the device layer."""

from __future__ import annotations


class DeviceError(Exception):
    """Base of every error raised by :mod:`drivers`."""


class DeviceNotConnected(DeviceError):
    """An operation needs a connected device and there is none (never connected, closed, or lost)."""


class DeviceTimeout(DeviceError):
    """A device did not answer or stream within the configured timeout."""


class FrameError(DeviceError):
    """A frame or packet could not be decoded."""


class ConfigError(DeviceError):
    """A device configuration is invalid (unknown type, bad URL, out-of-range parameter)."""


class SafetyLimitExceeded(DeviceError):
    """A command would leave the configured safety envelope; it was not sent."""


class DeviceDisconnected(DeviceNotConnected):
    """A connected device's link was lost (port vanished, bus error, device silent); the driver is reconnecting."""


class EndOfStream(DeviceError):
    """A replayed recording has no more data."""


class MotionAborted(DeviceError):
    """A motion was interrupted by ``stop()``, a fault or a loss of the link; the arm holds where it is."""


class ArmFault(DeviceError):
    """The arm is in a fault state (stopped, link quality lost); call ``recover()`` before commanding it."""
