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


# ------------------------------------------------------------------------------------ per family
# A family's errors derive from its base (SkinError, ArmError) and from the generic error they are an
# instance of, so ``except DeviceTimeout`` still catches a skin's timeout and ``except SkinError`` catches
# whatever the skin raised, whichever kind it is.


class SkinError(DeviceError):
    """Base of every error a skin driver raises."""


class SkinNotConnected(SkinError, DeviceNotConnected):
    """The skin is not connected (never connected, closed, or its port cannot be opened)."""


class SkinTimeout(SkinError, DeviceTimeout):
    """The skin did not answer or stream within its timeout."""


class SkinDisconnected(SkinNotConnected, DeviceDisconnected):
    """The skin's link was lost; the driver is reconnecting."""


class SkinEndOfStream(SkinError, EndOfStream):
    """A replayed skin recording has no more data."""


class SkinFrameError(SkinError, FrameError):
    """Skin bytes or a skin CAN frame that cannot be decoded."""


class SkinReplayMismatch(SkinError):
    """A replayed session asked the skin for frames its recording does not hold."""


class ArmError(DeviceError):
    """Base of every error an arm driver raises."""


class ArmNotConnected(ArmError, DeviceNotConnected):
    """The arm is not connected (never connected, or closed)."""


class ArmTimeout(ArmError, DeviceTimeout):
    """The arm did not answer, or a motion did not finish, within its timeout."""


class ArmFrameError(ArmError, FrameError):
    """An arm packet that cannot be decoded."""


class MotionAborted(ArmError):
    """A motion was interrupted by ``stop()``, a fault or a loss of the link; the arm holds where it is."""


class ArmFault(ArmError):
    """The arm is in a fault state (stopped, link quality lost); call ``recover()`` before commanding it."""
