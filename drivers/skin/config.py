"""Skin configuration and the ``make_skin`` factory (a dict registry with lazy imports)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from drivers.errors import ConfigError
from drivers.skin.codec import DEFAULT_BAUDRATE, DEFAULT_CAN_BITRATE

if TYPE_CHECKING:
    from drivers.skin.stream import StreamingSkin

SkinType = Literal["serial", "can", "replay"]
StreamContentName = Literal["counts", "forces", "counts+forces"]


@dataclass(frozen=True)
class SkinConfig:
    """How to reach a skin. Times in seconds, rates in hertz.

    ``type``: ``"serial"`` (``url``: a tty path, ``socket://host:port``, ``loop://``,
    ``hwgrep://VID:PID``, ``rfc2217://host:port``, ``spy://PORT?file=trace.txt``; ``baudrate`` in
    baud), ``"can"`` (python-can ``interface``/``channel``/``bitrate`` in bit/s; ``data_bitrate``
    opens the bus as CAN FD with that data-phase rate; ``can_context`` names a section of
    python-can's configuration files and ``CAN_*_<CONTEXT>`` variables that fills in what is not
    given here, see :mod:`drivers.skin.can_skin`),
    or ``"replay"`` (a recording at ``path``: ``.vtskin`` raw serial, or a python-can log
    such as ``.log``/``.blf``/``.asc``).
    """

    type: SkinType = "serial"
    # serial
    url: str | None = None
    baudrate: int = DEFAULT_BAUDRATE
    # CAN
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = DEFAULT_CAN_BITRATE  # None: python-can's configuration (the context's), else the interface's
    data_bitrate: int | None = None  # CAN FD data phase, bit/s; None: classic CAN
    can_context: str | None = None  # python-can configuration context (can.Bus(context=...))
    # streaming
    rate_hz: int | None = None  # None: the device's default (200 Hz serial, 100 Hz CAN)
    content: StreamContentName = "counts"
    timeout: float = 0.5  # link supervision: silence before an error, command answers
    handshake: bool = True  # connect() waits for the device to acknowledge start/rate commands
    backoff_initial: float = 0.05
    backoff_max: float = 1.0
    # replay
    path: str | None = None
    pace: bool = False  # replay at the recorded pace instead of as fast as possible
    speed: float = 1.0  # pace multiplier
    replay_transport: Literal["serial", "can"] | None = None  # for a source of chunks; a path's suffix decides otherwise

    def __post_init__(self) -> None:
        if self.rate_hz is not None and not 1 <= self.rate_hz <= 2000:
            raise ConfigError(f"rate_hz must be in 1..2000 Hz, got {self.rate_hz}")
        for name in ("timeout", "backoff_initial", "backoff_max", "speed"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not (isinstance(self.baudrate, int) and self.baudrate > 0):
            raise ConfigError(f"baudrate must be a positive integer (baud), got {self.baudrate!r}")
        for name in ("bitrate", "data_bitrate"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and value > 0):
                raise ConfigError(f"{name} must be a positive integer (bit/s), got {value!r}")
        if self.data_bitrate is not None and self.bitrate is not None and self.data_bitrate < self.bitrate:
            raise ConfigError(f"data_bitrate {self.data_bitrate} bit/s is below the arbitration bitrate {self.bitrate} bit/s")
        if self.content not in ("counts", "forces", "counts+forces"):
            raise ConfigError(f"content must be counts, forces or counts+forces, got {self.content!r}")


SkinFactory = Callable[..., "StreamingSkin"]

# type -> "module:function"; modules are imported on first use so that e.g. python-can loads only for CAN skins.
SKIN_REGISTRY: dict[str, str] = {
    "serial": "drivers.skin.serial_skin:make_serial_skin",
    "can": "drivers.skin.can_skin:make_can_skin",
    "replay": "drivers.skin.replay:make_replay_skin",
}


def make_skin(
    config: SkinConfig,
    *,
    source: Iterable[tuple[int, Any]] | None = None,
    clock: Any = None,
) -> StreamingSkin:
    """Build (not connect) the skin ``config`` describes.

    Parameters
    ----------
    source
        ``type="replay"`` only: ``(host_time_ns, raw chunk)`` pairs instead of ``path``
        (e.g. read back from a session file).
    clock
        ``type="replay"`` only: the clock pacing uses (``monotonic_ns()``, ``sleep(s)``).
    """
    entry = SKIN_REGISTRY.get(config.type)
    if entry is None:
        raise ConfigError(f"unknown skin type {config.type!r}; known: {', '.join(sorted(SKIN_REGISTRY))}")
    module_name, function_name = entry.split(":")
    factory: SkinFactory = getattr(importlib.import_module(module_name), function_name)
    return factory(config, source=source, clock=clock)
