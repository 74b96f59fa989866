"""The lifecycle every device backend shares: connect, close, and the context manager over them.

The arm, camera and skin bases (:class:`~drivers.arm.base.ArmBase`,
:class:`~drivers.camera.base.CameraBase`, :class:`~drivers.skin.stream.StreamingSkin`) derive
from :class:`Device`; a backend implements ``connect`` and ``close`` (both idempotent: a connected
device stays as it is, a closed one stays closed) and its family's own steps.
"""

from __future__ import annotations

import abc
from typing import TypeVar

_D = TypeVar("_D", bound="Device")


class Device(abc.ABC):
    """A device with a link to open and close; ``with device:`` connects it and always closes it."""

    def __enter__(self: _D) -> _D:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link and make the device ready; a connected device is left as it is."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop the device's work and close the link (idempotent)."""
